# lapdrake's own in-vivo logger firmware (nRF52840 + BNO085 + VL53L1X + WSH137 Hall): what one BLE
# notification carries, as the station's decoder reads it (lapdrake.logger.firmware_description;
# the layout's table is in lapdrake/logger/ble_packet.py). The default of `station.logger_firmware`.
# A lab with other firmware copies this file, describes what its firmware sends, and names the copy in
# its hardware scenario (`station.logger_firmware: path/to/ours.yaml`): no code changes.
logger_firmware:
  name: lapdrake-logger-v1
  service_uuid: 6e400001-b5a3-f393-e0a9-e50e24dcca9e         # the logger's GATT service
  characteristic_uuid: 6e400003-b5a3-f393-e0a9-e50e24dcca9e  # its notify characteristic
  byte_order: little
  sequence_bits: 16          # main-loop counter mod 2^16
  clock_bits: 32             # board clock mod 2^32 ticks (wraps every 71.6 min)
  clock_unit_s: 1.0e-6       # one tick = 1 µs
  crc: crc16_ccitt_false     # over every byte before the last field
  fields:                    # in order, packed; SI value = raw × scale
    - {name: magic, type: u8, value: 0xA5}
    - {name: version, type: u8, value: 1}
    - {name: seq, type: u16}
    - {name: board_time, type: u32}
    - {name: qw, type: i16, scale: 6.103515625e-05}   # Q14 (the BNO085 rotation vector)
    - {name: qx, type: i16, scale: 6.103515625e-05}
    - {name: qy, type: i16, scale: 6.103515625e-05}
    - {name: qz, type: i16, scale: 6.103515625e-05}
    - {name: gx, type: i16, scale: 0.001953125}       # Q9 rad/s, board frame
    - {name: gy, type: i16, scale: 0.001953125}
    - {name: gz, type: i16, scale: 0.001953125}
    - {name: ax, type: i16, scale: 0.00390625}        # Q8 m/s², board frame
    - {name: ay, type: i16, scale: 0.00390625}
    - {name: az, type: i16, scale: 0.00390625}
    - {name: range, type: u16, scale: 1.0e-4, none: 0xFFFF, valid_bit: 0}   # ToF, 0.1 mm
    - {name: hall_adc, type: u16, scale: 1.0, none: 0xFFFF, valid_bit: 1}   # window mean, counts
    - {name: jaw_aperture, type: u16, scale: 1.5259254737998596e-05, none: 0xFFFF, valid_bit: 1}  # 1/65534
    - {name: flags, type: u16}
    - {name: reserved, type: u16}
    - {name: crc, type: u16}
