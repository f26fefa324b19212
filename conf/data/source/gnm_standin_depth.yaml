# The GNM-format stand-in topics (gnm_standin.yaml) plus the depth camera, for the FlowNav row: GNM data carry no
# depth; the stand-in exports the same registered depth camera the sim data give FlowNav (see mammoth.sim.gnm_export).
name: gnm_standin_depth
topics:
  rgb: /camera/rgb/image_raw     # JPEG (recorder.jpeg), copied unchanged into the trajectory folders' <i>.jpg
  thermal: null
  lidar: null
  imu: null
  odom: /odom
  depth: /camera/depth/image     # 32FC1 metres from the RGB camera: exported as depth/<i>.png (16-bit mm), FlowNav's prior
yaw_offset: 0.0
imu_vertical_axis: z
thermal:
  min_kelvin: 253.15
  max_kelvin: 323.15
  counts_per_kelvin: 100.0
depth_max_m: 20.0
max_speed_mps: null           # unused: the exporter gives the importer env.max_speed (conf/sim/default.yaml) itself
