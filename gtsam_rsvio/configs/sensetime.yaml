# ZJU/SenseTime VISLAM benchmark (Xiaomi Mi 8, 640x480 rolling shutter at 30 Hz, IMU 400 Hz).
# Camera intrinsics and extrinsic are read from each sequence's camera/sensor.yaml (the
# dataset's own files); the published configuration lists fx 493.0167, fy 491.55953,
# cx 317.97856, cy 242.392 [px], no distortion. IMU noise below is that published configuration.
# Units are in the key names.
dataset:
  format: zju
imu:
  rate_hz: 400.0
  gyroscope_noise_density_rad_s_sqrthz: 0.0025
  gyroscope_random_walk_rad_s2_sqrthz: 8.0e-4
  accelerometer_noise_density_m_s2_sqrthz: 0.025
  accelerometer_random_walk_m_s3_sqrthz: 0.02
  gravity_m_s2: 9.81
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
  visual_weight_norm: 500.0     # 1/sigma on the normalized plane (about 1 px at f = 493 px)
  visual_loss: cauchy
  line_delay_init_s: 0.0        # no line delay is given; the paper calibrates about 30e-6 s/row
  line_delay_bounds_s: [0.0, 35.0e-6]
  time_offset_init_s: 0.0
