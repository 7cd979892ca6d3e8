"""Systems only a simulation has: the plant's sensor and driver models, the scripted surgeon, scoring
(StageMonitor) and drawing the deformable appendix; and the simulated rig's side of the wire
(`lapdrake sim-driver`).
"""
