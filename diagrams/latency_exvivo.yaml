# Paper numbers for the exvivo logger (Sec. III-B), in the keys lapdrake identify --out writes.
# Depth calibration: depth = depth_gain · (ℓ − range) + depth_offset_m, as measured by
# `lapdrake identify --logger exvivo --seed 0` (FR3 truth) for diagrams/logger_exvivo.yaml, whose ToF
# reports ranges with a +4 mm offset.
attitude:
  L_ms: 25.0
  T_ms: 0.0
depth:
  L_ms: 24.0
  T_ms: 325.0
jaw:
  L_ms: 79.0
  T_ms: 0.0
endoscope_ms: 42.0
depth_gain: 1.0023
depth_offset_m: 0.00385
