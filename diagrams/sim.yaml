# The simulated bimanual appendectomy: two FR3s holding a grasper (left) and a dissector (right)
# through trocars, a deformable appendix on its supporting tissue, an endoscope, the control stack.
# Loaded by lapdrake.scenario.load_scenario into typed dataclasses (unknown keys fail).
scenario:
  duration_s: 15.0
  seed: 0
  station:
    time_step_s: 0.002          # SAP; grasp-and-lift slips at 5 ms (DESIGN §7)
    contact_approximation: sap
    command_period_s: 0.01     # = control.rcm_ik.period_s: the FR3 driver ramps between commands
    logger_generation: invivo
    left:
      instrument: grasper
      base_xyz: [0.62, -0.42, 0.0]
      base_yaw_rad: 2.4
      trocar_xyz: [0.13, -0.035, 0.12]
      initial_depression_rad: 0.75
      initial_depth_m: 0.09
    right:
      instrument: dissector
      base_xyz: [0.42, 0.62, 0.0]
      base_yaw_rad: -2.2
      trocar_xyz: [0.06, 0.075, 0.14]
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
    camera:
      enabled: true
      rate_hz: 30.0
      capture_latency_ms: 55.0
  control: &control_stack
    driver: scripted
    phase_source: oracle
    rcm_ik:
      period_s: 0.01
      max_tip_speed_m_s: 0.15
    governor:
      period_s: 0.01           # at the IK rate, so commands are not re-sampled to a coarser staircase
      abort_rcm_error_m: 0.005
    interlock:
      period_s: 0.1
      activation_threshold: 0.5
    trocar_violation_m: 0.010
