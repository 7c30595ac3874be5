# Simulator settings (gtsam-rsvio simulate ... --config configs/sim.yaml --preset NAME).
# Top-level keys are presets; each holds fields of gtsam_rsvio.simulation.SimConfig (sections
# imu, camera, features, images, effects). Units are in the key names; omitted fields keep the
# dataclass defaults. Effects are all 0 (off) here: inject them with --effect NAME=VALUE.
default:            # TUM-RSVI-like timing on a 640x480 camera
  duration_s: 60.0
  gravity_m_s2: 9.81
  imu:
    rate_hz: 200.0
    gyroscope_noise_density: 1.6968e-4      # rad/s/sqrt(Hz)  (EuRoC ADIS16448 datasheet)
    gyroscope_random_walk: 1.9393e-5        # rad/s^2/sqrt(Hz)
    accelerometer_noise_density: 2.0e-3     # m/s^2/sqrt(Hz)
    accelerometer_random_walk: 3.0e-3       # m/s^3/sqrt(Hz)
    bias_gyro_init_rad_s: [0.0020, -0.0030, 0.0015]
    bias_acc_init_m_s2: [0.040, -0.060, 0.050]
  camera:
    rate_hz: 20.0
    width_px: 640
    height_px: 480
    intrinsics_px: [458.654, 457.296, 319.5, 239.5]
    distortion_model: radial-tangential
    distortion_coefficients: [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05]   # k1 k2 p1 p2, dimensionless
    line_delay_us: 29.47                    # TUM-RSVI cam1: 29.4737 us per row
  features:
    target_per_frame: 150                   # features per frame (count)
    min_distance_px: 25.0
    pixel_noise_px: 0.5
    max_track_length_frames: 60
  images:
    texel_m: 0.005
    image_noise_grey: 1.5                   # std dev in 8-bit grey levels
whu:                # WHU-RSVI's design: IMU 90 Hz, RS camera 30 Hz, line delay 69.44 us
  duration_s: 60.0
  imu:
    rate_hz: 90.0
  camera:
    rate_hz: 30.0
    line_delay_us: 69.44
