# An EXAMPLE firmware description (not a product): what a lab's simpler logger might send, to show what
# a description can say that lapdrake's own does not use — no magic, version or CRC, an 8-bit counter,
# a 24-bit board clock in 32768 Hz RTC ticks (wraps every 512 s), a float quaternion, gyro in 1/16 °/s,
# accel in mg, ToF in mm, no jaw aperture (the decoder reports NaN), no flags (`none` marks "no sample").
# The decoder's fuzz test runs on it as on every shipped description (tests/test_hardware_firmware.py).
logger_firmware:
  name: example-compact
  service_uuid: 0000fff0-0000-1000-8000-00805f9b34fb
  characteristic_uuid: 0000fff1-0000-1000-8000-00805f9b34fb
  byte_order: little
  sequence_bits: 8
  clock_bits: 24
  clock_unit_s: 3.0517578125e-05   # 1/32768 s
  crc: none
  fields:
    - {name: seq, type: u8}
    - {name: board_time, type: u32}
    - {name: qw, type: f32}
    - {name: qx, type: f32}
    - {name: qy, type: f32}
    - {name: qz, type: f32}
    - {name: gx, type: i16, scale: 0.001090830782496456}   # 1/16 °/s in rad/s
    - {name: gy, type: i16, scale: 0.001090830782496456}
    - {name: gz, type: i16, scale: 0.001090830782496456}
    - {name: ax, type: i16, scale: 0.00980665}             # mg in m/s²
    - {name: ay, type: i16, scale: 0.00980665}
    - {name: az, type: i16, scale: 0.00980665}
    - {name: range, type: u16, scale: 0.001, none: 0xFFFF}  # mm
    - {name: hall_adc, type: u16, none: 0xFFFF}
