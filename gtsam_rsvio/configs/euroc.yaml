# EuRoC MAV (ASL layout), cam0 global shutter (line delay 0). Calibration and IMU noise are read
# from the dataset's own mav0/cam0/sensor.yaml and mav0/imu0/sensor.yaml (V1_01: 752x480,
# intrinsics [458.654, 457.296, 367.215, 248.375] px, radial-tangential). Units are in the key names.
dataset:
  format: euroc
  camera: cam0
frontend:
  max_features: 150
  min_distance_px: 25.0
  clahe: true
  fb_threshold_px: 0.5
  klt_window_px: 21
  klt_pyramid_levels: 3
  border_px: 2.0
estimator:
  knot_spacing_s: auto           # the coarsest spacing that holds the IMU's motion (estimator/knot_spacing.py)
  window_frames: 11
  keyframe_parallax_px: 10.0
  visual_weight_norm: 460.0     # 1/sigma on the normalized plane (about 1 px at f = 458 px)
  visual_loss: cauchy
  line_delay_init_s: 0.0        # global shutter: the line delay is fixed at 0
  line_delay_bounds_s: [0.0, 0.0]
  time_offset_init_s: 0.0
