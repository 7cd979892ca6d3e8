"""SimulatedFrankaDriver: one FR3 as drake-franka-driver presents it on LCM, for tests and dry runs."""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lapdrake.contract import ImmutableValue, NUM_JOINTS

# The paper's measured FR3 response to a position command (docs/design.md §5): pure delay + first-order lag.
FR3_DELAY_S = 0.085
FR3_LAG_S = 0.205


@dataclasses.dataclass(frozen=True)
class _DriverState(ImmutableValue):
    pending: tuple = ()          # (receive time, q command) accepted, not yet past the pure delay
    target: tuple = ()           # the command the arm is tracking (empty: hold the start)
    last_utime: int = 0
    accepted: int = 0
    expired: int = 0
    ages_s: tuple = ()           # wall-clock age of the last accepted commands (last 2000)


class SimulatedFrankaDriver(LeafSystem):
    """
    .. pydrake_system::

        name: SimulatedFrankaDriver
        output_ports:
        - position
        - driver_report

    The other side of the wire: `tap` (an LcmTap) holds the newest `lcmt_panda_command` on the arm's
    command channel. Every `period_s` a new message (a new `utime`)
    is accepted only if its `utime` lies within `expire_sec` of this side's wall clock, as
    drake-franka-driver does (`--expire_sec`, position mode); an expired one is dropped and the arm
    keeps tracking the last accepted command. The arm answers a command after a pure delay of
    `delay_s`, with a first-order lag `lag_s` (the paper's FR3: 85 ms + 205 ms), from `q0`. A publish
    event at the same rate sends `lcmt_panda_status` on `status_channel` with the wall-clock `utime`,
    the position, velocity, the command being tracked as `joint_position_desired`, and
    `joint_torque_external` in libfranka's sign. Fault injection for tests: `faults` is a list of
    (t_start_s, t_end_s, kind) in diagram time, kind "silent" (publishes nothing: the driver died),
    "nan" (NaN positions), "utime_jump" (utime 10 s ahead) or "displaced" (joint 1 reported 20 mrad off:
    the arm pushed off its trocar).
    """

    def __init__(self, lcm, tap, status_channel: str, q0, clock, period_s: float = 0.01,
                 expire_sec: float = 0.1, delay_s: float = FR3_DELAY_S, lag_s: float = FR3_LAG_S,
                 faults=()):
        super().__init__()
        self._lcm, self._tap, self._channel, self._clock = lcm, tap, status_channel, clock
        self._period_s, self._expire_s = float(period_s), float(expire_sec)
        self._delay_s, self._alpha = float(delay_s), 1.0 - np.exp(-float(period_s) / float(lag_s))
        self.faults = list(faults)
        self._x = self.DeclareDiscreteState(np.concatenate([np.asarray(q0, float), np.zeros(NUM_JOINTS)]))
        self._state = self.DeclareAbstractState(AbstractValue.Make(_DriverState()))
        self.DeclareStateOutputPort("position", self._x)
        self.DeclareStateOutputPort("driver_report", self._state)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)

    def _fault(self, t: float) -> str:
        return next((kind for t0, t1, kind in self.faults if t0 <= t < t1), "")

    def _update(self, context, state):
        t = float(context.get_time())
        s: _DriverState = context.get_abstract_state(self._state).get_value()
        newest = self._tap.newest()
        msg = newest[2] if newest is not None else None
        pending, target = list(s.pending), s.target
        accepted, expired, last, ages = s.accepted, s.expired, s.last_utime, s.ages_s
        if msg is not None and msg.utime != s.last_utime and msg.utime != 0:
            last = int(msg.utime)
            age = self._clock.wall_s() - msg.utime * 1e-6
            if abs(age) <= self._expire_s and msg.num_joint_position == NUM_JOINTS:
                pending.append((t, tuple(msg.joint_position)))
                accepted += 1
                ages = (ages + (age,))[-2000:]
            else:
                expired += 1
        while pending and pending[0][0] <= t - self._delay_s:
            target = pending.pop(0)[1]
        x = np.array(context.get_discrete_state(self._x).value())
        q = x[:NUM_JOINTS]
        if target:
            q_new = q + self._alpha * (np.asarray(target) - q)
            x = np.concatenate([q_new, (q_new - q) / self._period_s])
        state.get_mutable_discrete_state(self._x).SetFromVector(x)
        state.get_mutable_abstract_state(self._state).set_value(
            _DriverState(tuple(pending), target, last, accepted, expired, ages))

    def _publish(self, context):
        from drake import lcmt_panda_status
        t = float(context.get_time())
        fault = self._fault(t)
        if fault == "silent":
            return
        x = context.get_discrete_state(self._x).value()
        s = context.get_abstract_state(self._state).get_value()
        q, v = list(x[:NUM_JOINTS]), list(x[NUM_JOINTS:])
        if fault == "nan":
            q = [float("nan")] * NUM_JOINTS
        elif fault == "displaced":
            q = [q[0] + 0.02] + q[1:]  # the arm pushed off its trocar (joint 1 by 20 mrad)
        m = lcmt_panda_status()
        m.utime = int(round((self._clock.wall_s() + (10.0 if fault == "utime_jump" else 0.0)) * 1e6))
        m.num_joints = NUM_JOINTS
        m.joint_position = q
        m.joint_position_desired = list(s.target) if s.target else q
        m.joint_velocity = v
        m.joint_velocity_desired = [0.0] * NUM_JOINTS
        m.joint_acceleration_desired = [0.0] * NUM_JOINTS
        m.joint_torque = [0.0] * NUM_JOINTS
        m.joint_torque_desired = [0.0] * NUM_JOINTS
        m.joint_torque_external = [0.0] * NUM_JOINTS
        m.control_command_success_rate = 1.0
        m.robot_mode = 2  # libfranka kMove
        m.robot_utime = m.utime
        m.control_mode = 1  # kPosition
        self._lcm.Publish(self._channel, m.encode())
