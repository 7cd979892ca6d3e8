"""CommandInterpolator: a first-order hold of joint position commands, as a robot driver does."""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem


class CommandInterpolator(LeafSystem):
    """Turns position commands arriving every `period_s` into a smooth desired state (q, q̇).

    .. pydrake_system::

        name: CommandInterpolator
        input_ports:
        - position
        output_ports:
        - state

    At each period the newest command becomes the ramp's end point and the previous one its start;
    between updates `state` = [q_prev + s·(q_new − q_prev), (q_new − q_prev)/period_s] with s the elapsed
    fraction of the period. Differentiating a zero-order-hold staircase instead (what a discrete
    derivative does at the plant step) produces velocity spikes that saturate the joint torques and
    break the RCM; a ramp delays every joint by the same one period, which keeps the configuration on
    the RCM-consistent path.
    """

    def __init__(self, num_joints: int, period_s: float, initial_position=None):
        """initial_position: where the ramp starts (the Context's default state), e.g. the arm's
        initial configuration, so that the first plant step sees no jump; default zeros."""
        super().__init__()
        self._n = num_joints
        self._period = period_s
        self.DeclareVectorInputPort("position", num_joints)
        # Discrete state: [q_prev, q_new, t_new].
        q0 = np.zeros(num_joints) if initial_position is None else np.asarray(initial_position, float)
        self._state = self.DeclareDiscreteState(np.concatenate([q0, q0, [0.0]]))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("state", 2 * num_joints, self._calc,
                                     prerequisites_of_calc={self.time_ticket(), self.xd_ticket()})

    def set_initial_position(self, context, q) -> None:
        q = np.asarray(q, float)
        context.SetDiscreteState(self._state, np.concatenate([q, q, [0.0]]))

    def _update(self, context, discrete_state):
        x = context.get_discrete_state(self._state).value()
        q_cmd = self.get_input_port().Eval(context)
        q_new = x[self._n:2 * self._n]
        if not np.all(np.isfinite(q_cmd)):
            q_cmd = q_new  # A non-finite command holds the last one.
        discrete_state.get_mutable_vector(self._state).SetFromVector(
            np.concatenate([q_new, q_cmd, [context.get_time()]]))

    def _calc(self, context, output: BasicVector):
        x = context.get_discrete_state(self._state).value()
        q_prev, q_new, t_new = x[:self._n], x[self._n:2 * self._n], x[-1]
        s = np.clip((context.get_time() - t_new) / self._period, 0.0, 1.0)
        output.SetFromVector(np.concatenate([q_prev + s * (q_new - q_prev), (q_new - q_prev) / self._period]))
