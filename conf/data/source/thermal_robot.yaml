# In-house robot with an LWIR camera (paper: Copernicus, ROS2 Humble). Adjust topics to your robot.
name: thermal_robot
topics:
  rgb: /camera/color/image_raw
  thermal: /thermal/image_raw    # mono16 radiometric LWIR (FLIR Boson TLinear: counts = centi-Kelvin)
  lidar: /livox/lidar
  imu: /livox/imu
  odom: /odometry/filtered
  depth: null
yaw_offset: 0.0
imu_vertical_axis: z            # null = detect from gravity per bag; a value gravity contradicts is refused
# mono16 counts -> K = counts / counts_per_kelvin; then min_kelvin..max_kelvin -> 0..255 (clipped).
# -20 C .. +50 C covers night and sunlit terrain; mono8 thermal images are passed through unchanged.
thermal:
  min_kelvin: 253.15
  max_kelvin: 323.15
  counts_per_kelvin: 100.0
depth_max_m: 20.0
lidar_extrinsic: null          # LiDAR -> base {translation: [x,y,z], rotation_rpy: [r,p,y]}; a bag's /tf_static wins; null = x-forward
max_speed_mps: null            # null = measured from the labels; set your robot's top speed (m/s) to fix it
