# TartanDrive 2.0 (Yamaha Viking ATV). Topic names as recorded in the public bags.
name: tartandrive2
topics:                        # modality -> topic; null when the platform lacks it
  rgb: /multisense/left/image_rect_color   # raw sensor_msgs/Image, 1024x544
  thermal: null                            # TartanDrive 2.0 has no LWIR camera
  lidar: /livox/lidar                      # front Livox
  imu: /multisense/imu/imu_data
  odom: /odometry/filtered_odom            # GPS/INS; also gives the ego velocity (twist norm)
  depth: null
yaw_offset: 1.5707963267948966   # the GPS/INS frame is rotated: GNM adds pi/2 to the odometry yaw
imu_vertical_axis: z             # x,y,z,-x,-y,-z: the IMU axis that points up; null = detect from gravity; a value gravity contradicts is refused
thermal:                         # unused here (no thermal); kept so every map has the same schema
  min_kelvin: 253.15
  max_kelvin: 323.15
  counts_per_kelvin: 100.0
depth_max_m: 20.0
lidar_extrinsic: null          # LiDAR -> base {translation: [x,y,z], rotation_rpy: [r,p,y]}; a bag's /tf_static wins; null = x-forward
max_speed_mps: null            # null = measured from the labels (the ATV drives at 5-8 m/s and more); set the Viking's top speed to fix it
