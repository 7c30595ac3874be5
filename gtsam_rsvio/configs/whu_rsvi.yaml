# WHU-RSVI (Cao, Ling, Xiao, IEEE Access 2020): synthetic, RS camera 30 Hz, IMU (paper: 90 Hz),
# line delay ground truth 69.44e-6 s/row. Its file layout and calibration are NOT known to this
# project: the layout section is a guess to edit once the files are at hand, and the calibration
# must come from layout.calibration_file (a Kalibr camchain) or an added camera section (same keys
# as configs/tum_rsvi.yaml).
# Units are in the key names; layout columns are 0-based field indices.
dataset:
  format: whu
layout:
  delimiter: ","                # a character ("," or "\t"), or "whitespace"
  imu_file: imu.csv
  imu_time_unit: s              # ns | us | ms | s
  imu_time_col: 0
  imu_gyro_cols: [1, 2, 3]      # rad/s
  imu_acc_cols: [4, 5, 6]       # m/s^2
  image_list_file: images.csv
  image_dir: images
  image_time_unit: s
  image_time_col: 0
  image_name_col: 1
  image_n_fields: 2
  groundtruth_file: groundtruth.csv
  groundtruth_time_unit: s
  groundtruth_time_col: 0
  groundtruth_pos_cols: [1, 2, 3]     # m
  groundtruth_quat_cols: [4, 5, 6, 7]
  groundtruth_quat_order: xyzw
  calibration_file: ""          # a Kalibr camchain in the sequence folder ("" = none; then add a camera section)
  calibration_camera: cam0      # its entry (T_cam_imu or T_imu_cam, intrinsics, line_delay [s/row], timeshift_cam_imu [s])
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
  visual_weight_norm: 800.0
  visual_loss: cauchy
  line_delay_init_s: 0.0
  line_delay_bounds_s: [0.0, 100.0e-6]   # must contain the 69.44e-6 ground truth
  time_offset_init_s: 0.0
