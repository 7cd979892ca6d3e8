# Replay of a recorded episode through the control stack (DESIGN §1): only the station differs from
# sim.yaml. Station section: lapdrake.stations.replay_station.ReplayStationConfig (yaml_load_typed).
scenario:
  station:
    kind: replay
    episode_path: ""            # an in-vivo episode folder, or an ex-vivo session folder ...
    episode: ""                 # ... and the clip to play (empty: its first)
    latency_table: diagrams/latency_invivo.yaml
    video: true                 # false: black frames with the recorded stamps
    logger_buffer_s: 2.0
  # control: the stack shared with sim.yaml (&control_stack) goes here.
