# sim.yaml's appendectomy on a scene that varies toward what differs between animals (issue 21): the
# appendix's position and yaw, the trocars' placement and the instruments' start vary by far more than
# sim.yaml's ±3 mm / ±0.12 rad, so that a policy must look to find the appendix (the ranges and the
# reason for each: docs/scene_randomisation.md). Everything else is sim.yaml's but `randomization:` and the
# scripted surgeon's `cut_aim: look` (it re-aims the cut at the site it sees: the plan's model misses by ~3 mm here).
# Loaded by lapdrake.scenario.load_scenario into typed dataclasses (unknown keys fail).
scenario:
  duration_s: 15.0
  seed: 0
  station: !SimStation
    time_step_s: 0.002          # SAP; 5 ms slips the grasp in 4 of 10 seeds, 2.5 ms misses cuts (benchmarks/results/plant_time_step_study.json)
    contact_approximation: sap  # similar: ~1.8x faster, but the jaw and arm PD track worse and the grasp slips (issue 10)
    command_period_s: 0.01     # = control.rcm_ik.period_s: the FR3 driver ramps between commands
    left:
      initial_depression_rad: 0.75
      initial_depth_m: 0.09
    right:
      initial_depression_rad: 0.95
      initial_depth_m: 0.09
    appendix:
      base_xyz: [-0.025, 0.0, 0.0042]
      radius_m: 0.004
      length_m: 0.05
      rings: 1
      sectors: 8
      layers: 8
      youngs_modulus_pa: 20000.0
      poissons_ratio: 0.45
    randomization:              # ± half-ranges, each uniform (docs/scene_randomisation.md)
      appendix_xy_m: 0.010      # the appendix base: ±10 mm in x and y (sim.yaml ±3 mm)
      appendix_yaw_rad: 0.35    # its yaw: ±20° (sim.yaml ±7°)
      youngs_modulus_range_pa: [12000.0, 30000.0]
      trocar_xy_m: 0.010        # each trocar on the abdominal wall: ±10 mm in x, y
      trocar_z_m: 0.005         # ... and ±5 mm in height (insufflation, wall thickness)
      start_roll_rad: 0.30      # each instrument's start roll about its shaft: ±17°
      start_depression_rad: 0.08  # its start depression: ±4.6°
      start_depth_m: 0.008      # its start insertion depth: ±8 mm
    camera:
      enabled: true
      rate_hz: 30.0
      capture_latency_ms: 55.0
    operator:                   # the interlock's key switch and dead-man, fixed in simulation
      armed: true
      operator_enable: true
    latency_faithful:           # see what the hardware will (stations.config.LatencyFaithfulConfig)
      enabled: false            # true: FR3 command response and policy inference time, in simulated time
      arm_delay_ms: 85.0        # the FR3's measured response (paper): pure delay
      arm_lag_ms: 205.0         # ... and first-order lag
      inference_device: cpu     # whose measured step latency to draw (diagrams/policy_latency.yaml)
  control:
    surgeon:
      cut_aim: look             # the dissector's last approach re-aimed at the seen cut site (docs/scene_randomisation.md)
