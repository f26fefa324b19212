# Preprocessing defaults: the values of mammoth.data.preprocess.PreprocessConfig, merged onto that dataclass
# as a structured schema (unknown keys / wrong types refused; tests/data/test_preprocess_schema.py keeps them
# equal). `mammoth-data preprocess --config my.yaml` overrides any subset. Not a datamodule: used by mammoth-data.
rate_hz: 4.0                 # dataset sample rate (NoMaD/paper)
image_tolerance_s: 0.1       # nearest camera frame must be this close to the sample time, else unavailable
lidar_tolerance_s: 0.1
odom_tolerance_s: 0.1        # for the ego velocity
image_size: 96               # paper: 96x96 RGB and thermal
point_range_x: [0.0, 25.6]   # PointPillars range (paper)
point_range_y: [-17.92, 17.92]
point_range_z: null
use_header_stamps: true
reorder_slack_s: 0.5         # how late an out-of-order message may still compete for its sample
decode_threads: 2            # helper threads decoding frames while the bag is read (0 = inline)
low_availability_warning: 0.5  # warn when a present camera/LiDAR topic fills fewer samples than this share
min_lidar_crop_share: 0.25   # warn when the LiDAR crop (after the sensor-to-base transform) keeps less of the points
heading_disagree_share: 0.5  # refuse a bag whose heading is >45 deg off its motion on more of its moving steps (null = off)
heading_min_speed: 0.3       # m/s; slower steps say nothing about the heading
depth_model: null            # RGB->depth model file (torch.export .pt2 or TorchScript) for the FlowNav prior
split_seed: 0
val_fraction: 0.2
split_block_s: 10.0          # the split draws contiguous 10 s blocks
min_split_blocks: 20         # ... shorter ones when a dataset has fewer than 20 such blocks
labels:
  source: odometry           # odometry: the driven future (paper) | plan: the driver's intended path (topic map `plan`)
  num_waypoints: 8
  waypoint_spacing: 1        # frames between waypoints
  max_backward_speed: 0.1    # m/s; faster reversing splits the run (reversing frames are not anchors)
  max_speed: 15.0            # m/s; a faster step is an odometry jump and splits the run
  max_odom_gap_s: 0.5
  cost_window_s: 1.0         # IMU window centred on the time the robot passes a waypoint
  cost_band_hz: [1.0, 30.0]  # Welch PSD band of vertical acceleration (top capped at Nyquist)
  cost_segment_s: 0.32       # Welch segment (64 samples at 200 Hz); a duration, so costs agree across IMU rates
  cost_min_nperseg: 6        # slower IMUs: segments of this many samples, window grown to hold two
  gravity_tolerance: 0.2     # the IMU up axis must read |g| within 20% (mean specific force), else refused
  cost_min_coverage: 0.8
  cost_percentiles: [5.0, 95.0]   # log10 band power at these percentiles -> cost 0 and 1 (per platform)
