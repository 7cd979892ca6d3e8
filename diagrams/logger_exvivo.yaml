# Ex-vivo instrument-state logger (paper Sec. III-A): Seeed XIAO nRF52840, BNO085, VL53L0X, WSH137 on the
# handle, read over USB-C by the recording host at 60 Hz. Only hardware and firmware quantities live here;
# the channel latencies come out of running them (lapdrake identify --logger exvivo).
generation: exvivo
shaft_length_m: 0.36          # ℓ, board to tip; depth d = ℓ − r.
clock:
  offset_s: 1843.217          # board clock started ~30 min before the recording.
  drift_ppm: 32.0             # nRF52840 crystal against the host clock.
link:
  kind: usb
  rate_hz: 60.0               # main loop: sample every channel, print one log line.
  frame_s: 0.001              # full-speed USB: the host polls the CDC endpoint every 1 ms frame.
  min_delay_s: 0.0015         # host USB stack + tty to the recorder's read().
  jitter_mean_s: 0.0015       # host scheduling; one-sided.
  jitter_shape: 1.5
  loss_probability: 0.0005    # lines lost to a full tty buffer.
  retransmit_probability: 0.0
tof:
  model: VL53L0X
  timing_budget_s: 0.033      # default ranging timing budget.
  ranging_period_s: 0.034     # back-to-back continuous mode: budget + ~1 ms overhead.
  read_time_s: 0.0005         # I²C result read.
  filter: ema                 # firmware: dist += 0.1 * (range - dist) on every new range.
  ema_alpha: 0.1
  moving_average_samples: 1
  noise_std_m: 0.0015
  quantum_m: 0.001            # the sensor reports whole millimetres.
  range_offset_m: 0.004       # uncalibrated part-to-part offset (calibrated out downstream).
  range_scale: 1.0
imu:
  report_period_s: 0.020      # rotation vector (with magnetometer) enabled at 50 Hz.
  fusion_delay_s: 0.012       # SH-2 hub: fusion + report assembly.
  read_time_s: 0.001          # SHTP read over I²C when the loop polls.
  mount_roll_rad: 3.141592653589793   # board mounted upside down on the shaft (documented quirk).
  attitude_noise_std_rad: 0.0015
  gyro_noise_std_rad_s: 0.005
  accel_noise_std_m_s2: 0.05
  heading_drift_rad_s: 0.0005
  quaternion_quantum: 6.103515625e-05  # Q14.
hall:
  sensitivity_v_per_gauss: 0.0044     # WSH137-XPAN1.
  supply_v: 3.3
  adc_bits: 12
  sample_rate_hz: 200.0       # ADC timer.
  window_samples: 30          # firmware smooths the jaw over the last 150 ms (30 ADC samples).
  gap_closed_m: 0.004
  travel_m: 0.008
  field_closed_gauss: 330.0
  noise_std_v: 0.002
endoscope:
  frame_rate_hz: 30.0
  exposure_s: 0.0167          # shutter 1/60 s.
  buffered_frames: 1          # the USB capture card hands over the previous complete frame.
  transfer_s: 0.0
  jitter_mean_s: 0.0005
  image_noise_std: 0.01
