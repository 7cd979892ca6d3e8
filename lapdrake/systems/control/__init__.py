"""The control stack's systems: the same on every station (docs/design.md §1). They read the
station contract only, and import nothing from `systems.sim` or `systems.hardware`
(tests/test_layering.py). `rcm_kinematics` is the FR3 + instrument kinematics the RCM IK solves.
"""
