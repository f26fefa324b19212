# Runtime settings of the navigation stack (mammoth.navigation): Navigator, sensor health, topological
# memory, drawing, replay and the ROS 2 node. Load with mammoth.navigation.config.load_navigation_config
# (dotlist overrides such as "health.max_age_s.rgb=0.3" are accepted everywhere a config is read).

num_samples: 8                 # candidate trajectories per step (paper: 8)
cache: true                    # rolling per-frame token caches (each observation encoded once, reused K-1 steps)
image_size: 96                 # encoders' input side; frames are resized with cv2.INTER_AREA in the runtime

# What happens to the context of a modality whose newest frame is unhealthy.
# true: mask all K frames of it for that step (what modality dropout trains); false: only the bad frame.
mask_history_on_fault: true

health:
  # A modality's newest observation older than this (s) at step time is stale -> masked.
  max_age_s: {rgb: 0.5, thermal: 0.5, lidar: 0.5, velocity: 0.5, depth: 0.5}
  # Identical data for this many consecutive observations -> frozen driver -> masked (0 disables).
  # Velocity is exempt by default: a standing robot legitimately reports 0.0 m/s for many steps.
  frozen_count: {rgb: 5, thermal: 5, lidar: 5, velocity: 0, depth: 5}
  min_lidar_points: 1          # fewer points than this after cropping counts as missing

# 16-bit thermal counts -> uint8 exactly as the data pipeline does (mammoth.data.preprocess.thermal_to_u8):
# K = counts / counts_per_kelvin, then [min_kelvin, max_kelvin] -> [0, 255]. Same values as conf/data/source/*.yaml.
thermal:
  min_kelvin: 253.15
  max_kelvin: 323.15
  counts_per_kelvin: 100.0

# Depth prior (FlowNav): metres 0..depth_max_m -> 0..255, as conf/data/source/*.yaml depth_max_m.
depth_max_m: 20.0

safe_stop:
  cost: 1.0                    # predicted cost reported for every waypoint of a safe stop (max = untraversable)

topomap:
  radius: 4                    # nodes either side of the last position searched when localising (NoMaD: 4)
  close_threshold: 3.0         # predicted distance (samples) below which a node counts as reached (NoMaD: 3)
  spacing_s: 1.0               # one node per this many seconds when building a map from a recorded run
  localiser: argmin            # argmin: NoMaD's node of smallest predicted distance, afresh every step |
                               # filter: a Bayes filter over the nodes (topomap.NodeFilter, report/cpu/localiser/)
  filter:                      # localiser=filter; per control step (0.5 s; the expert covers ~0.21 nodes of 2 m)
    stay: 0.70                 # motion prior: stay on the node / one node forward / one node back (sum 1)
    forward: 0.25
    back: 0.05
    uniform: 0.01              # share of the belief spread over all nodes each step (lets evidence move the mode)
    temperature: 3.0           # likelihood exp(-distance / temperature); 3 = close_threshold, the "reached" scale

# Inference levers (see benchmarks/bench_policy.py for their measured effect).
inference:
  backend: eager               # eager | traced (frozen TorchScript components, mammoth.navigation.export) |
                               # onnx (ONNX Runtime, CPU, fp32) | export (torch.export programs): both in
                               # mammoth.navigation.onnx_backend, built from the policy when the Navigator starts
                               # (an export of tens of seconds; mammoth-export writes a folder to load instead)
  threads: null                # torch intra-op threads; null keeps torch's default
  encoder_threads: 2           # encode a step's new frames + goal concurrently on this many threads (0/1: in turn);
                               # onnx: the encoder sessions then run single-threaded
  onnx_threads: 1              # onnx backend: intra-op threads of the fuse/sample/distance sessions (encoder sessions:
                               # 1 under encoder threads). 2 was slower here (74-85 vs 65-72 ms a step on 2 cores):
                               # ONNX Runtime's pool threads spin after a run and take the cores from the encoders
  channels_last: true          # traced backend: convolutional encoders in channels-last (oneDNN's layout)
  dense_head: true             # eager backend: sample with the head's exact dense-map form (DenseSampler, ~3x faster
                               # at horizon 8); the traced backend always does. false = the training-time U-Net
  mixed_bf16: false            # traced backend: LiDAR BEV backbone + MoE expert weights in bf16 (AMX), the rest fp32;
                               # not exact: accuracy vs fp32 in benchmarks/results/policy.json and a test bound

# Pinhole camera used to draw trajectories on the image (replay / viz). Vehicle frame: x forward, y left, z up.
camera:
  width: 640                   # image size the intrinsics refer to; images of another size are scaled
  height: 480
  fx: 320.0
  fy: 320.0
  cx: 320.0
  cy: 240.0
  position: [0.0, 0.0, 1.0]    # camera centre in the vehicle frame (m)
  pitch_deg: 10.0              # downward tilt of the optical axis
  yaw_deg: 0.0

replay:
  source: sim                  # topic map (conf/data/source) naming the bag's topics
  modalities: null             # null = every modality the policy uses; else a subset, e.g. [rgb, lidar]
  rate_hz: 4.0                 # policy steps per second of bag time (the dataset rate)
  realtime: false              # true: pace steps to the wall clock; false: as fast as possible
  output: replay.mp4           # .mp4 (H.264 through imageio-ffmpeg) or .png (image strip)
  fps: null                    # MP4 frames per second; null = rate_hz (real time)
  progress: null               # bar of bag seconds: null = only on a terminal, true, false
  strip_columns: 4
  max_steps: null
  seed: 0
  rerun: false                 # also write a Rerun .rrd recording when rerun-sdk is importable

ros2:
  topics:
    rgb: /camera/color/image_raw
    thermal: /thermal/image_raw
    lidar: /livox/lidar
    odom: /odometry/filtered   # ego velocity = norm of the twist
    goal: /mammoth/goal_image  # optional goal image (sensor_msgs/Image); exploration without it
  path_topic: /mammoth/path
  frame_id: base_link
  rate_hz: 2.0                 # paper: 2 Hz on the robot
