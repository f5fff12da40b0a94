# inspect rig, see docs/formats.md
schema_version: 1
name: nominal
notes: ''
cameras:
  left:
    camera_model: pinhole
    intrinsics: [900.0, 900.0, 639.5, 359.5]
    distortion_model: radtan
    distortion_coeffs: [-0.1, 0.04, 0.0, 0.0, 0.0]
    resolution: [1280, 720]
  right:
    camera_model: pinhole
    intrinsics: [900.0, 900.0, 639.5, 359.5]
    distortion_model: radtan
    distortion_coeffs: [-0.1, 0.04, 0.0, 0.0, 0.0]
    resolution: [1280, 720]
lidars:
  lidar_boom:
    beams: 64
    vertical_fov_deg: [-22.5, 22.5]
    azimuth_samples: 1024
    rate_hz: 10.0
    range_sigma_m: 0.03
    range_offset_m: 0.0
    max_range_m: 60.0
  lidar_cabin:
    beams: 64
    vertical_fov_deg: [-22.5, 22.5]
    azimuth_samples: 1024
    rate_hz: 10.0
    range_sigma_m: 0.03
    range_offset_m: 0.0
    max_range_m: 60.0
transforms:
  T_boom_left:
    matrix:
    - [0.0, -0.9659258262890683, 0.25881904510252074, 3.0]
    - [-1.0, -0.0, 0.0, 0.125]
    - [0.0, -0.25881904510252074, -0.9659258262890683, -0.35]
    - [0.0, 0.0, 0.0, 1.0]
    source: nominal
  T_right_left:
    matrix:
    - [1.0, 0.0, 0.0, -0.25]
    - [0.0, 1.0, 0.0, 0.0]
    - [0.0, 0.0, 1.0, 0.0]
    - [0.0, 0.0, 0.0, 1.0]
    source: nominal
  T_boom_lidar_boom:
    matrix:
    - [1.0, 0.0, 0.0, 2.4]
    - [0.0, 0.0, -1.0, 0.0]
    - [0.0, 1.0, 0.0, -0.75]
    - [0.0, 0.0, 0.0, 1.0]
    source: nominal
  T_cabin_lidar_cabin:
    matrix:
    - [0.984807753012208, 0.0, 0.17364817766693033, 0.4]
    - [0.0, 1.0, 0.0, 1.4]
    - [-0.17364817766693033, 0.0, 0.984807753012208, 2.9]
    - [0.0, 0.0, 0.0, 1.0]
    source: nominal
boom_joint:
  axis_point_cabin_m: [0.6, 0.0, 2.1]
  axis_direction_cabin: [0.0, -1.0, 0.0]
  imu_offset_deg: 0.0
  source: nominal
arm:
  boom_length_m: 5.7
  stick_length_m: 2.9
  bucket_length_m: 1.4
  swing_offset_deg: 0.0
  body_boxes:
  - frame: cabin
    center_m: [-1.2, -0.1, 1.7]
    half_extent_m: [1.8, 1.2, 1.3]
  - frame: boom
    center_m: [2.85, 0.0, 0.0]
    half_extent_m: [2.95, 0.45, 0.45]
  - frame: stick
    center_m: [1.45, 0.0, 0.0]
    half_extent_m: [1.55, 0.3, 0.3]
  - frame: bucket
    center_m: [0.7, 0.0, 0.0]
    half_extent_m: [0.8, 0.65, 0.5]
