# What every scenario shares, written once: the rig (arms, trocars, instruments, loggers) and the
# control stack (docs/design.md §1). lapdrake.scenario.load_scenario starts every scenario file from this one;
# a scenario file gives its `station:` (!SimStation, !ReplayStation or !HardwareStation) and may
# override any key below under its own `rig:` or `control:`.
shared:
  rig:
    logger_generation: invivo
    # imu_mount_roll_rad: (default) the generation's mount, diagrams/logger_<generation>.yaml
    left:
      instrument: grasper
      base_xyz: [0.62, -0.42, 0.0]
      base_yaw_rad: 2.4
      trocar_xyz: [0.13, -0.035, 0.12]
      # shaft_length_m: (default) the instrument model's board-to-tip length
    right:
      instrument: dissector
      base_xyz: [0.42, 0.62, 0.0]
      base_yaw_rad: -2.2
      trocar_xyz: [0.06, 0.075, 0.14]
  control:
    driver: scripted            # scripted (SimStation only) | policy | none
    phase_source: oracle
    rcm_ik:
      period_s: 0.01
      max_tip_speed_m_s: 0.15
      max_joint_accel_rad_s2: 10.0  # the FR3's published limit: a target step no longer lurches the joints (RcmIkParams)
    governor:
      period_s: 0.01           # at the IK rate, so commands are not re-sampled to a coarser staircase
      abort_rcm_error_m: 0.005
    interlock:
      period_s: 0.1
      activation_threshold: 0.5
    trocar_violation_m: 0.010
