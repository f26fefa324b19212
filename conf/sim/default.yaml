# Simulator defaults (mammoth.sim). Every tunable of the simulator lives here; biome files in
# conf/sim/biome/ override the `world` section. Units: metres, seconds, radians unless noted.

physics:
  timestep: 0.005            # 200 Hz physics; IMU samples are taken on physics steps
  integrator: implicitfast
  gravity: -9.81
  solver_iterations: 30
  friction: [1.0, 0.02, 0.002]    # sliding, torsional, rolling for the ground

world:
  biome: cluttered_forest
  half_extent: 18.0          # world spans [-L, L]^2
  resolution: 0.15           # heightfield cell size
  base_height: 1.0           # hfield base thickness (collision body below z=0)
  relief:
    amplitude: 0.35          # gentle relief (m, peak-ish)
    wavelengths: [12.0, 6.0, 3.0]
    weights: [1.0, 0.45, 0.2]
  micro_relief: 0.006        # std of fine ground noise everywhere (m)
  trail:
    enabled: false
    width: 1.8
    control_points: 6
    lateral_wander: 4.0      # std of the trail's lateral wander (m)
    margin: 2.5              # distance of the trail's ends from the world border
    smooth_sigma: 0.6        # metres: the trail surface is a smoothed copy of the ground
    departure_margin: 0.35   # centre beyond half width + this = left the trail
  rough:
    count: 4
    radius: [1.4, 2.4]
    amplitude: 0.05          # std of the bumps (m)
    correlation: 0.18        # bump size (m)
    near_trail_offset: 1.6   # in trail worlds, rough patches hug the trail edge
    threshold: 0.5           # roughness map value above which the ground counts as rough
  ditch:
    count: 1
    length: [4.0, 8.0]
    width: 0.9
    depth: 0.3
    threshold: 0.12          # depth below the local ground that counts as ditch
  obstacles:
    trunks: {density: 0.035, radius: [0.1, 0.26], height: [4.0, 8.0], canopy: true, canopy_radius: [1.3, 5.0],
             canopy_min_height: 2.5}
    rocks: {density: 0.006, radius: [0.18, 0.45]}
    logs: {density: 0.003, radius: [0.1, 0.18], length: [1.5, 3.0]}
    bushes: {density: 0.006, radius: [0.35, 0.6]}
    min_gap: 1.1             # free space between obstacle footprints (robot must fit)
    keepout_start: 2.5       # no obstacles this close to the start pose
    trail_clearance: 0.6     # obstacles keep this far from the trail edge
    border: 1.0
  ground_texture: 512        # texture pixels per side
  leaf_litter: 0.15          # share of ground covered by leaf litter (visual + thermal)

splits:
  train: {seed_start: 0, seed_end: 99999, biomes: [cluttered_forest, leafy_no_trail, clear_trail]}
  test: {seed_start: 1000000, seed_end: 1099999, biomes: [cluttered_forest, leafy_no_trail, clear_trail]}
  # closed-loop model selection (which ranking, which checkpoint, which recipe): `mammoth-eval split=val`
  # chooses on these worlds, so the test worlds only ever measure what was chosen
  val: {seed_start: 3000000, seed_end: 3099999, biomes: [cluttered_forest, leafy_no_trail, clear_trail]}
  # worlds of the GNM-format stand-in corpus (mammoth.sim.gnm_export), which pretrains the NoMaD/FlowNav rows:
  # neither the robot data (train) nor the evaluation (test) drives them
  gnm: {seed_start: 2000000, seed_end: 2099999, biomes: [cluttered_forest, leafy_no_trail, clear_trail]}

materials:   # rgb (0..1), temperature in kelvin (thermal), lidar reflectivity (0..1)
  grass: {rgb: [0.30, 0.42, 0.18], temperature: 291.0, reflectivity: 0.35}
  trail: {rgb: [0.50, 0.40, 0.28], temperature: 295.5, reflectivity: 0.25}
  leaves: {rgb: [0.45, 0.30, 0.14], temperature: 289.5, reflectivity: 0.3}
  gravel: {rgb: [0.48, 0.46, 0.42], temperature: 297.0, reflectivity: 0.45}
  mud: {rgb: [0.25, 0.20, 0.15], temperature: 286.0, reflectivity: 0.1}
  trunk: {rgb: [0.33, 0.24, 0.16], temperature: 289.0, reflectivity: 0.5}
  canopy: {rgb: [0.20, 0.36, 0.14], temperature: 287.0, reflectivity: 0.4}
  rock: {rgb: [0.52, 0.52, 0.50], temperature: 299.0, reflectivity: 0.6}
  log: {rgb: [0.38, 0.28, 0.18], temperature: 290.0, reflectivity: 0.45}
  bush: {rgb: [0.18, 0.38, 0.12], temperature: 288.0, reflectivity: 0.4}
  vehicle: {rgb: [0.8, 0.5, 0.1], temperature: 305.0, reflectivity: 0.8}
  sky: {rgb: [0.62, 0.74, 0.88], temperature: 255.0, reflectivity: 0.0}
  texture_noise: 0.08        # per-pixel colour jitter of the ground texture
  thermal_noise: 0.8         # K, spatial temperature variation of the ground

vehicle:
  chassis: {length: 0.62, width: 0.42, height: 0.16, mass: 25.0, clearance: 0.1}
  wheel: {radius: 0.13, width: 0.09, mass: 1.2, friction: [1.0, 0.01, 0.001]}
  wheel_solref: [0.015, 1.0]   # tyre compliance (time constant, damping ratio)
  wheelbase: 0.42
  track: 0.52
  actuator: {kv: 6.0, max_torque: 12.0, max_wheel_speed: 20.0}
  start_height: 0.25         # drop height above the terrain at reset
controller:
  speed: 1.0                 # cruise speed; with slow-downs in turns the average is ~0.8 m/s (paper)
  max_yaw_rate: 1.2
  lookahead: 0.9
  slow_heading_error: 1.5    # slow down above this heading error to the lookahead point
  yaw_rate_kp: 0.8           # feedback on measured yaw rate (skid steer slips)
  yaw_rate_ki: 1.5
  speed_kp: 0.5
  slip_gain: 2.0             # skid-steer turning needs more differential speed than kinematics

sensors:
  rgb: {enabled: true, rate: 10.0, width: 160, height: 120, fovy: 60.0, pos: [0.28, 0.0, 0.32]}
  thermal: {enabled: true, rate: 10.0, width: 160, height: 120, fovy: 50.0, pos: [0.28, 0.0, 0.36],
            noise_k: 0.05, blur_sigma: 0.7, scale: 100.0}  # mono16 = kelvin * scale (centikelvin)
  depth: {enabled: false, rate: 10.0, max_range: 30.0}     # rendered from the RGB camera
  lidar: {enabled: true, rate: 10.0, points_per_scan: 24000, max_points: 48000,
          fov_h: 70.4, fov_v: 77.2, max_range: 40.0, min_range: 0.1, pos: [0.22, 0.0, 0.42],
          range_noise: 0.02, rosette_freq: 97.0, prism_ratio: -1.113, scan_period: 0.1,
          march_step: 0.12, intensity_scale: 255.0}
  imu: {enabled: true, rate: 200.0, accel_noise: 0.02, gyro_noise: 0.002, pos: [0.0, 0.0, 0.05]}
  odom: {enabled: true, rate: 50.0}
  contact_debounce: 1.0      # a new collision event needs this long without obstacle contact

lighting:
  day: {sun_dir: [0.35, 0.25, -1.0], diffuse: 0.75, ambient: 0.35, specular: 0.05, castshadow: false,
        headlight: 0.15}
  night: {sun_dir: [0.35, 0.25, -1.0], diffuse: 0.01, ambient: 0.02, specular: 0.0, castshadow: false,
          headlight: 0.0, vehicle_headlight: true, headlight_diffuse: 1.0, headlight_cutoff: 40.0,
          headlight_attenuation: [1.0, 0.02, 0.02],
          read_noise: 3.0, shot_noise: 0.6, gain: 2.0}
  shadowsize: 1024
  numslices: 14             # primitive tessellation: CPU rendering cost is mostly vertices
  numstacks: 7
  offsamples: 0              # MSAA off: halves the CPU (llvmpipe) render time

expert:
  grid_res: 0.2
  inflation: 0.55            # obstacle inflation (robot half diagonal ~0.46 m + corner-cutting margin)
  clearance_cost: 4.0
  clearance_scale: 0.6
  rough_cost: 12.0
  ditch_cost: 40.0
  offtrail_cost: 6.0
  slope_cost: 4.0
  noise_cost: 0.6            # smooth random cost field for variety between runs
  noise_scale: 2.0
  goal_distance: [10.0, 26.0]
  # How no-trail worlds pick goals when none are given: `random` = a random reachable point at
  # goal_distance (detours the sensors cannot explain); `ahead` = a free point ahead_distance along the
  # heading, moved on half-way there (drive through free space, turn for what is ahead: exploration data
  # whose labels the sensors can explain; see Expert.ahead_goal)
  goal_mode: random
  ahead_distance: 8.0
  ahead_turn_step_deg: 15.0
  ahead_side: random         # ahead mode, goal blocked: turn to a random side, or `clearance` = the side whose ray runs free the longer
  ahead_reaim: false         # ahead mode: re-aim the goal along the new heading when a DART burst ends (Expert.perturbed)
  goal_radius: 1.0
  replan_period: 2.0
  speed_jitter: 0.1          # relative speed noise
  waypoint_spacing: 0.4
  shortcut: false            # straighten grid paths where a straight segment costs no more (Planner.shortcut)
  # `planner` = Dijkstra on the privileged maps (above); `reactive` = without a goal, steer by free rays inside
  # the LiDAR's field of view and range only (Expert.reactive_heading): a driver whose every turn the scan shows
  driver: planner
  # border: whether the world's edge (invisible to every sensor) counts as blocked; with true, 18-20% of its
  # decisions in no-trail worlds had the edge, not an obstacle, block the straight ray. false: it drives out
  # and is put back (an out-of-bounds intervention), as the recording driver of expert_goals=reactive does
  reactive: {range: 6.0, step_deg: 5.0, turn_cost: 1.0, side_bonus: 0.5, stop_range: 1.0, border: false,
             side: last}      # preferred turning side: last (the side it turned last) | left | right (Expert.reactive_heading)

metrics:
  rate: 20.0                 # terrain / intervention checks per second
  recovery_settle: 0.5       # settle time after a reset, excluded from autonomous time
  stuck_time: 4.0            # commanded to move but slower than stuck_speed for this long
  stuck_speed: 0.05
  flip_cos: 0.35             # chassis up-vector z below this = flipped (about 70 deg tilt)
  rough_exit_distance: 1.0   # must leave rough ground this far before a new entry counts
  alt_radius: 3.0            # a safer alternative counts as available if smooth free ground lies within this
  safe_pose_clearance: 0.9   # reset poses must be this far (centre to obstacle surface) from obstacles
  relocate_distance: 3.0     # after a collision the operator puts the robot at least this far from the contact
                             # point (from its own position after stuck / flipped / out of bounds)
  relocate_headings: 32      # candidate headings at the new pose; the longest free ray not facing the obstacle wins
  relocate_ray: 8.0          # free-ray length (m) that counts as fully free when choosing the heading
  repeat_window: 10.0        # resets within this many autonomous seconds at the same spot move further away
  collision_site_radius: 1.5 # collisions within this many metres (single linkage) are one distinct site
  goal_radius: 1.0

env:
  control_period: 0.5        # policy rate (paper: 2 Hz)
  action: waypoint           # waypoint | velocity
  n_waypoints: 8
  waypoint_spacing_max: 1.0
  max_speed: 1.2
  max_yaw_rate: 1.5
  episode_seconds: 120.0
  reset_on_collision: true
  imu_window: 100            # IMU samples per observation (0.5 s at 200 Hz)
  route_spacing: 2.0         # goal image spacing along expert routes (topological maps)
  route_max_seconds: 60.0    # the nav task's automatic expert route is at most this long
  lidar_points: 6000         # fixed observation size; rays without a return are zeros
  reward: {progress: 1.0, success: 10.0, speed: 1.0, collision: -5.0, ub: -1.0}

recorder:
  jpeg: false                # raw images by default (mono16 thermal always raw)
  compression: null          # ROS1 chunk compression: null | lz4 | bz2
  lidar_layout: xyzi         # xyzi | livox_xyzrtl
  control_rate: 10.0         # expert decisions per second
  perturbation:              # DART-style recovery data: bursts of noise added to the executed expert command.
    enabled: false           # Labels stay the expert's own driving: the pipeline drops anchors whose label
    gap_s: [3.0, 7.0]        # window overlaps a burst (topic `perturbation`). Clean driving between bursts (s)
    duration_s: [0.6, 1.4]   # burst length (s); the offset is held constant during a burst
    yaw_rate_std: 0.8        # rad/s: turns the robot well off its path (up to ~60 deg heading error)
    speed_std: 0.1           # m/s
  plan:                      # the expert's intended path at every decision (Expert.intended_path) on the topic
    enabled: false           # map's `plan` topic (nav_msgs/Path), the label of preprocess labels.source=plan
    horizon_s: 3.0           # >= the label horizon (8 waypoints at 4 Hz = 2 s)
    dt: 0.1                  # rollout step (s); the pipeline interpolates the waypoint times

embedded:
  minutes: 2.0
  worlds: 3
  biomes: [cluttered_forest, leafy_no_trail, clear_trail]
  night_share: 0.34
  format: ros1
  lidar_points: 4000
  rgb: {width: 128, height: 96}
  thermal: {width: 128, height: 96}
