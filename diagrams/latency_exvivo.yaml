# Paper numbers for the exvivo logger (Sec. III-B), in the keys lapdrake identify --out writes.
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
