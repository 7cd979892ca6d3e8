# Replay of a recorded episode through the control stack (docs/design.md §1): only the station differs from
# sim.yaml; the rig and the control stack come from rig_and_control.yaml. `lapdrake replay PATH`
# fills episode_path; `--policy CKPT` sets control.driver: policy (open loop on the recorded,
# compensated observations). The recording's generation, shaft lengths and IMU mount override the rig's.
scenario:
  station: !ReplayStation
    episode_path: ""            # an in-vivo episode folder, an ex-vivo session folder, or an .mcap ...
    episode: ""                 # ... and the clip to play (empty: its first)
    video: true                 # false: black frames with the recorded stamps
    logger_buffer_s: 2.0
  control:
    driver: none                # no policy: the compensated observations only
    phase_source: oracle        # from the recording's phase labels
