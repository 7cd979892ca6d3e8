# The hardware diagram (docs/design.md §1, §8): two FR3s through drake-franka-driver over LCM, the instrument
# loggers over BLE, the endoscope through OpenCV capture, the console's keys. Only the station differs
# from sim.yaml and replay.yaml; the rig and the control stack come from rig_and_control.yaml.
# `lapdrake hardware --scenario diagrams/hardware.yaml --simulated-driver` runs it in one process
# against simulated FR3 drivers and simulated BLE loggers (memq://); real robots need
# real_hardware: true here *and* --real-hardware on the command line. Against `lapdrake sim-driver` in a
# second process: lcm_url a UDP URL (inside a private network namespace), clock: sim_driver,
# logger_transport: sim_driver, capture_device the stream URL it prints (README, "The simulated rig").
scenario:
  duration_s: 10.0
  station: !HardwareStation
    lcm_url: "memq://"          # "" = LCM's UDP multicast: only inside a private network namespace;
                                # udpm://... stays on this host (ttl=0 added); ttl > 0 needs lcm_open
    lcm_open: false             # true lets multicast leave the host (warned): anyone reached can command
    left:                       # one drake-franka-driver per arm (its flags: --lcm_command_channel, ...)
      command_channel: PANDA_COMMAND_LEFT
      status_channel: PANDA_STATUS_LEFT
      jaw_channel: LAPDRAKE_JAW_COMMAND_LEFT
      logger_address: ""        # the left instrument logger's BLE address (or logger_name)
      logger_name: lapdrake-left
    right:
      command_channel: PANDA_COMMAND_RIGHT
      status_channel: PANDA_STATUS_RIGHT
      jaw_channel: LAPDRAKE_JAW_COMMAND_RIGHT
      logger_address: ""
      logger_name: lapdrake-right
    energy_channel: LAPDRAKE_ENERGY_COMMAND
    command_period_s: 0.01      # 100 Hz, the RCM IK's rate
    status_period_s: 0.01       # each arm's newest status sampled at 100 Hz
    expire_sec: 0.1             # = the drivers' --expire_sec
    status_stale_after_s: 0.05  # the driver publishes at 1 kHz: 50 ms is 50 lost messages
    logger_stale_after_s: 0.15  # BLE at 100–200 Hz
    camera_stale_after_s: 0.25
    recover_after_s: 0.5
    logger_transport: simulated # bleak on the rig
    capture_device: ""          # "0", /dev/video0, a file or a stream URL; "" = no camera (black frames)
    operator_input: terminal    # the console's keyboard / foot switch
    real_hardware: false
    clock: wall                 # sim_driver: follow `lapdrake sim-driver`'s published clock (never on the rig)
  control:
    driver: none                # policy (with control.policy_checkpoint) on the rig
    phase_source: manual        # the surgeon sets the phase by keypress (n)
    policy_synchronous: false   # inference on a worker thread: the diagram keeps the wall clock
