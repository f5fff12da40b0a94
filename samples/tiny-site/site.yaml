# inspect site dataset, see docs/formats.md
schema_version: 1
name: smooth-slope-tiny-seed0
units: metre
frames:
  vehicle: x forward, y left, z up; origin on the swing axis at ground level
  cameras: 'OpenCV: x right, y down, z forward'
  lidars: z = spin axis
crs: null
T_site_vehicle:
- - 1.0
  - 0.0
  - 0.0
  - 0.0
- - 0.0
  - 1.0
  - 0.0
  - 0.0
- - 0.0
  - 0.0
  - 1.0
  - 0.0
- - 0.0
  - 0.0
  - 0.0
  - 1.0
sensors:
- left
- right
- lidar_boom
- lidar_cabin
roi_vehicle_m:
  xmin: 3.5
  xmax: 9.5
  ymin: -6.5
  ymax: 6.5
survey:
  frames: survey/frames.csv
  lidar: survey/lidar/scans.csv
design: design/design.xml
simulated:
  generator: inspect 0.1.0
  scene: smooth-slope
  preset: tiny
  seed: 0
  frames: 12
  image_scale: 0.25
  terrain_cell_m: 0.05
  texture_cell_m: 0.012
  swing_range_deg:
  - -30.0
  - 30.0
  sweep_duration_s: 60.0
  boom_deg: 20.0
  stick_deg: 10.0
  bucket_deg: -100.0
  swing_sigma_deg: 2.0
  boom_sigma_deg: 0.1
  vibration_deg: 0.05
  lidar_beams: 16
  lidar_azimuth: 512
  lidar_scans: 6
  dust_fraction: 0.01
  blur_fraction: 0.0
  noise_dn: 2.0
  calibration: true
