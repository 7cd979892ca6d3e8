"""The stations under the control stack: SimStation, ReplayStation and HardwareStation.

`config` holds the scenario's `rig:` and the tagged `station:` union; `rig` resolves the rig into the
numbers and kinematics the control stack reads; `scene_draw` draws a seed's scene once for every part that
needs it; `sim_station`, `replay_station` and `hardware_station` make the contract ports of
lapdrake.contract. `lapdrake.builder.make_station` picks one by the station's type.
"""
