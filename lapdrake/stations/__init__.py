"""The stations under the control stack: SimStation, ReplayStation (HardwareStation: its own issue).

`config` holds the scenario's `rig:` and the tagged `station:` union; `rig` resolves the rig into the
numbers and kinematics the control stack reads; `sim_station` and `replay_station` make the contract
ports of lapdrake.contract. `lapdrake.builder.make_station` picks one by the station's type.
"""
