# Topics the MuJoCo simulator records (mammoth.sim), thermal-robot-like.
name: sim
topics:
  rgb: /camera/rgb/image_raw
  thermal: /thermal/image_raw    # mono16, counts_per_kelvin below
  lidar: /livox/lidar
  imu: /imu/data
  odom: /odom
  depth: /camera/depth/image     # 32FC1 metres from the RGB camera (registered to it), 0 = no return
yaw_offset: 0.0
imu_vertical_axis: z
thermal:
  min_kelvin: 253.15
  max_kelvin: 323.15
  counts_per_kelvin: 100.0
depth_max_m: 20.0
