# Topics the simulator records for the GNM-format stand-in corpus (mammoth.sim.gnm_export): what a GNM dataset
# keeps of a robot log, the camera and the odometry, nothing else (no LiDAR, thermal or IMU: GNM data carry none).
name: gnm_standin
topics:
  rgb: /camera/rgb/image_raw     # JPEG (recorder.jpeg), copied unchanged into the trajectory folders' <i>.jpg
  thermal: null
  lidar: null
  imu: null
  odom: /odom
  depth: null
yaw_offset: 0.0
imu_vertical_axis: z
thermal:
  min_kelvin: 253.15
  max_kelvin: 323.15
  counts_per_kelvin: 100.0
depth_max_m: 20.0
max_speed_mps: null           # unused: the exporter gives the importer env.max_speed (conf/sim/default.yaml) itself
