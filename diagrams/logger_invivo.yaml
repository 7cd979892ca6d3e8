# In-vivo instrument-state logger (paper Sec. III-A): same board and sensors in an enclosure, VL53L1X with a
# five-sample moving average, a 1000 mAh cell and BLE notifications at 50–200 Hz. Only hardware and
# firmware quantities live here; the latencies come out of running them (lapdrake identify --logger invivo).
generation: invivo
shaft_length_m: 0.36
clock:
  offset_s: 512.904
  drift_ppm: -18.0
link:
  kind: ble
  rate_hz: 100.0              # one notification per main-loop iteration (50–200 Hz in the field).
  frame_s: 0.0075             # BLE connection interval: notifications leave at connection events.
  min_delay_s: 0.0012         # air time + host Bluetooth stack to the bleak callback.
  jitter_mean_s: 0.002
  jitter_shape: 1.2
  loss_probability: 0.005
  retransmit_probability: 0.03  # CRC failure: resent at the next connection event.
tof:
  model: VL53L1X
  timing_budget_s: 0.020
  ranging_period_s: 0.020     # inter-measurement period = timing budget (50 Hz).
  read_time_s: 0.0005
  filter: moving_average      # mean of the last five ranges: 2 ranging periods = 40 ms of delay.
  ema_alpha: 1.0
  moving_average_samples: 5
  noise_std_m: 0.001
  quantum_m: 0.001
  range_offset_m: -0.003
  range_scale: 1.0
imu:
  report_period_s: 0.005      # rotation vector at 200 Hz, read on the hub's interrupt.
  fusion_delay_s: 0.002
  read_time_s: 0.0005
  mount_roll_rad: 0.0
  attitude_noise_std_rad: 0.001
  gyro_noise_std_rad_s: 0.005
  accel_noise_std_m_s2: 0.05
  heading_drift_rad_s: 0.001  # operating-room magnetic disturbance.
  quaternion_quantum: 6.103515625e-05
hall:
  sensitivity_v_per_gauss: 0.0044
  supply_v: 3.3
  adc_bits: 12
  sample_rate_hz: 200.0
  window_samples: 16          # 80 ms jaw smoothing.
  gap_closed_m: 0.004
  travel_m: 0.008
  field_closed_gauss: 330.0
  noise_std_v: 0.002
endoscope:
  frame_rate_hz: 25.0         # PAL laparoscopy tower.
  exposure_s: 0.020
  buffered_frames: 1
  transfer_s: 0.005           # HDMI-to-USB grabber.
  jitter_mean_s: 0.0005
  image_noise_std: 0.01
