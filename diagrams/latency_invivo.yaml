# Paper numbers for the invivo logger (Sec. III-B), in the keys lapdrake identify --out writes.
# Depth calibration: depth = depth_gain · (ℓ − range) + depth_offset_m, as measured by
# `lapdrake identify --logger invivo --seed 0` (FR3 truth) for diagrams/logger_invivo.yaml, whose ToF
# reports ranges with a −3 mm offset.
attitude:
  L_ms: 6.0
  T_ms: 0.0
depth:
  L_ms: 20.0
  T_ms: 40.0
jaw:
  L_ms: 43.0
  T_ms: 0.0
endoscope_ms: 55.0
depth_gain: 1.0001
depth_offset_m: -0.003
