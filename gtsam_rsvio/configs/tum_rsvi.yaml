# TUM-RSVI (Schubert et al., IROS 2019): cam1 is the rolling-shutter camera.
# Sources: ../shared/data/tum-rsvi-calibration/ (Ctrl-VIO config/ct_odometry_tumrs.yaml,
# config/tumrs/cam_tumrs.yaml, imu_tumrs.yaml at commit eb95020a) and ../shared/notes/datasets.md.
# Units are in the key names (_px pixels, _s seconds, _hz hertz, _m_s2 m/s^2, ...).
dataset:
  format: tum-rsvi              # EuRoC export dataset-seqN/mav0; use format: rosbag for dataset-seqN.bag
  camera: cam1
  image_topic: /cam1/image_raw
  imu_topic: /imu0
camera:
  model: equidistant            # Kannala-Brandt k1..k4 (Ctrl-VIO's k2..k5 are these)
  resolution_px: [1280, 1024]
  intrinsics_px: [739.1654756101043, 739.1438452683457, 625.826167006398, 517.3370973594253]
  distortion: [0.019327620961435945, 0.006784242994724914, -0.008658628531456217, 0.0051893686731546585]
  # camera -> IMU (Ctrl-VIO CameraExtrinsics Rot, Trans [m])
  T_B_C: [-0.00276873, -0.999936,  -0.0110011,  0.00699407,
          -0.999987,    0.00281495, -0.00418819, -0.0570823,
           0.00421888,  0.0109894,  -0.999931,  -0.0422772,
           0.0,         0.0,         0.0,         1.0]
  rate_hz: 20.0
  line_delay_s: null            # estimated (dataset value about 29.4737e-6 s/row, 30.18 ms/frame)
  time_offset_s: 0.0
imu:
  rate_hz: 200.0                # BMI160
  gyroscope_noise_density_rad_s_sqrthz: 4.0e-3       # as the original configuration uses it
  gyroscope_random_walk_rad_s2_sqrthz: 2.0e-5
  accelerometer_noise_density_m_s2_sqrthz: 8.0e-2
  accelerometer_random_walk_m_s3_sqrthz: 4.0e-4
  gravity_m_s2: 9.80766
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
  visual_weight_norm: 800.0     # 1/sigma on the normalized plane (about 0.93 px at f = 739 px)
  visual_loss: cauchy
  line_delay_init_s: 0.0
  line_delay_bounds_s: [0.0, 35.0e-6]
  time_offset_init_s: 0.0
