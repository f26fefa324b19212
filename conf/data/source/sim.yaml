# Topics the MuJoCo simulator records (mammoth.sim), thermal-robot-like.
name: sim
topics:
  rgb: /camera/rgb/image_raw
  thermal: /thermal/image_raw    # mono16, counts_per_kelvin below
  lidar: /livox/lidar
  imu: /imu/data
  odom: /odom
  depth: /camera/depth/image     # 32FC1 metres from the RGB camera (registered to it), 0 = no return
  perturbation: /expert/perturbation  # TwistStamped: DART noise added to the expert's command (perturbed recordings)
  plan: /expert/plan                  # nav_msgs/Path: the expert's intended path (recorder.plan.enabled recordings)
yaw_offset: 0.0
imu_vertical_axis: z            # the simulator writes gravity on +z (checked against the data like any map)
thermal:
  min_kelvin: 253.15
  max_kelvin: 323.15
  counts_per_kelvin: 100.0
depth_max_m: 20.0
max_speed_mps: 1.2            # = conf/sim/default.yaml env.max_speed (expert cruise 1.0 m/s + 10% jitter); 0.3 m per 4 Hz step
