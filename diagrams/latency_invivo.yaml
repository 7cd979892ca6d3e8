# Paper numbers for the invivo logger (Sec. III-B), in the keys lapdrake identify --out writes.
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
