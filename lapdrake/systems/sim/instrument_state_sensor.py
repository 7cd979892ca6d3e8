"""InstrumentStateSensor: the true instrument state a logger would measure, from the plant."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from lapdrake.geometry import trocar_from_tip_pose


class InstrumentStateSensor(LeafSystem):
    """True trocar coordinates and jaw aperture of one instrument (the logger model's input).

    .. pydrake_system::

        name: InstrumentStateSensor
        input_ports:
        - body_poses
        - instrument_state
        output_ports:
        - state

    `state` is [roll, depression, heading, depth_m, jaw_aperture]: the tip frame's trocar coordinates about
    p_WT (geometry module conventions) and the jaw aperture 0..1 from the two jaw joint positions. The
    tip pose comes from the plant's `body_poses` and the fixed body-to-tip offset X_BE.
    """

    def __init__(self, tip_body_index, X_BE, p_WT, max_half_opening_m: float):
        super().__init__()
        self._tip_body_index = tip_body_index
        self._X_BE = X_BE
        self._p_WT = np.asarray(p_WT, float)
        self._max_half = max_half_opening_m
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareVectorInputPort("instrument_state", 4)  # jaw q (2), v (2)
        self.DeclareVectorOutputPort("state", 5, self._calc)

    def tip_pose(self, context):
        X_WB = self.get_input_port(0).Eval(context)[int(self._tip_body_index)]
        return X_WB @ self._X_BE

    def _calc(self, context, output: BasicVector):
        c = trocar_from_tip_pose(self._p_WT, self.tip_pose(context))
        jaw_q = self.get_input_port(1).Eval(context)[:2]
        aperture = float(np.clip(np.mean(jaw_q) / self._max_half, 0.0, 1.0))
        output.SetFromVector([c.roll, c.depression, c.heading, c.depth, aperture])
