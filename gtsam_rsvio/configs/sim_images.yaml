# The simulator's rendered image sequences (gtsam-rsvio simulate PROFILE --mode images), run
# through the front end: `gtsam-rsvio run DIR --config sim_images`. Calibration, line delay and
# IMU noise come from the sequence's own files (mav0/*/sensor.yaml, camchain.yaml); this file
# sets the front end for the simulator's fast profiles (15-75 px of image motion per frame at
# 20 Hz). Each departure from the paper's front end (configs/tum_rsvi.yaml) is measured by
# benchmarks/frontend_sim.py on fast-1, 20 s (see its docstring). Units are in the key names.
dataset:
  format: euroc
  camera: cam0
frontend:
  max_features: 150
  min_distance_px: 25.0
  clahe: true
  fb_threshold_px: 0.5
  klt_window_px: 11              # paper 21: large windows straddle wall edges under fast RS motion
  klt_pyramid_levels: 4          # paper 3: capture range for 15-75 px per frame
  anchor_refresh_frames: 10      # re-track from the anchor frame against frame-to-frame drift
  anchor_window_px: 7
  border_px: 2.0
  detection_margin_px: 80.0      # new corners only 80 px inside the edge (paper: 2 px) ...
  detection_horizon_frames: 2.0  # ... plus 2 frames of the last median image motion on each side
estimator:
  knot_spacing_s: auto           # the coarsest spacing that holds the IMU's motion (estimator/knot_spacing.py)
  window_frames: 11
  keyframe_parallax_px: 10.0
  visual_weight_norm: 460.0      # 1/sigma on the normalized plane (about 1 px at f = 458 px)
  visual_loss: cauchy
  line_delay_init_s: 0.0
  line_delay_bounds_s: [0.0, 100.0e-6]
  time_offset_init_s: 0.0
