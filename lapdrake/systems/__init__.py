"""lapdrake's Drake systems, one per file, their ports in each docstring (docs/design.md §10).

`control/` is the control stack, the same on every station; `sim/` what only a simulation has;
`hardware/` what only the rig has. Recording (`mcap_recorder`) and drawing (`status_display`,
`measured_state_pose`) serve every station and stay here.
"""
