"""MeasuredArmPositions: both arms' measured joint positions as one plant position vector, for drawing."""

import numpy as np
from pydrake.systems.framework import LeafSystem

from lapdrake.contract import ARMS, NUM_JOINTS, robot_state_port


class MeasuredArmPositions(LeafSystem):
    """
    .. pydrake_system::

        name: MeasuredArmPositions
        input_ports:
        - left_robot_state
        - right_robot_state
        output_ports:
        - position

    Every `period_s` (30 Hz: a drawing rate) it writes each arm's measured q (first 7 of
    `{arm}_robot_state`) into the plant position vector `position` at that arm's indices
    (`indices[arm]`, 7 each; the other positions, e.g. jaw joints, stay at `q_default`). A non-finite
    measurement (a silent or insane status stream) keeps the last drawn pose, so the view freezes
    rather than breaks. Output from state only.
    """

    def __init__(self, indices: dict, q_default, period_s: float = 1.0 / 30.0):
        super().__init__()
        self._indices = {arm: np.asarray(indices[arm], int) for arm in ARMS}
        self._inputs = {arm: self.DeclareVectorInputPort(robot_state_port(arm), 2 * NUM_JOINTS) for arm in ARMS}
        self._q = self.DeclareDiscreteState(np.asarray(q_default, float))
        self.DeclareStateOutputPort("position", self._q)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)

    def _update(self, context, discrete_state):
        q = np.array(context.get_discrete_state(self._q).value())
        for arm in ARMS:
            x = np.asarray(self._inputs[arm].Eval(context), float)[:NUM_JOINTS]
            if np.all(np.isfinite(x)):
                q[self._indices[arm]] = x
        discrete_state.get_mutable_vector(self._q).SetFromVector(q)

