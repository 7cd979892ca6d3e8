"""PandaStatusMonitor: is one FR3's status stream alive and sane? The station's robot_state gate."""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from lapdrake.contract import ImmutableValue, NUM_JOINTS


class StreamFault:
    NONE = "NONE"
    NO_STATUS = "NO_STATUS"          # nothing received yet
    STALE = "STALE"                  # silent past stale_after_s
    NAN = "NAN"                      # a non-finite position or velocity, or the wrong joint count
    UTIME_JUMP = "UTIME_JUMP"        # utime moved unlike the host clock (a jump, or backwards)
    RECOVERING = "RECOVERING"        # sane again, for less than recover_after_s


@dataclasses.dataclass(frozen=True)
class MonitorState(ImmutableValue):
    last_utime: int = 0
    last_seen_s: float = -np.inf     # diagram time at which the newest message was first seen
    last_seen_wall_s: float = -np.inf  # the host's wall clock then
    min_age_s: float = np.inf        # lower envelope of (host wall clock at sight − utime)
    fault: str = StreamFault.NO_STATUS
    fault_s: float = -np.inf         # diagram time of the last faulty observation
    messages: int = 0
    faults: tuple = ()               # (time, fault) of every transition into a fault, oldest first
    ages_s: tuple = ()               # host wall clock at sight − utime of the last 500 new messages


class PandaStatusMonitor(LeafSystem):
    """Watches one arm's `lcmt_panda_status` stream and passes its measured state only while it is sane.

    .. pydrake_system::

        name: PandaStatusMonitor
        input_ports:
        - position_measured
        - velocity_measured
        - torque_external
        output_ports:
        - robot_state
        - healthy
        - torque_external
        - report

    `tap` (lapdrake.hardware.lcm_tap.LcmTap) holds the newest `lcmt_panda_status` on the arm's status
    channel; the three vectors are PandaStatusReceiver's outputs of the same messages. Every `period_s` it looks
    at the newest message: a new `utime` is a new message, first seen now. Faults: none received
    (NO_STATUS); no new message for `stale_after_s` (STALE: the driver or the link died); a non-finite
    position/velocity or a joint count ≠ 7 (NAN); a utime that went backwards, or that makes the message
    younger (host wall clock `wall` at sight − utime) than the lower envelope of all earlier ages by more
    than `utime_tolerance_s` (UTIME_JUMP; delivery delay only adds age, so a late observation or a
    diagram lagging real time is no jump). After a fault the stream counts as healthy only after `recover_after_s` without one
    (RECOVERING). `robot_state` is [q, v] of the newest message while healthy and NaN otherwise (the
    contract's "unknown": the governor holds, energy is inhibited); `healthy` is 1/0; `torque_external`
    is in Drake's sign convention (drake-franka-driver sends libfranka's, its negative); `report` is the
    MonitorState. Outputs depend on state only.
    """

    def __init__(self, tap, period_s: float = 0.01, stale_after_s: float = 0.05, recover_after_s: float = 0.5,
                 utime_tolerance_s: float = 0.05, wall=None):
        super().__init__()
        import time
        self._wall = wall or time.time
        self._tap = tap
        self._p = dict(stale=float(stale_after_s), recover=float(recover_after_s), tol=float(utime_tolerance_s))
        self._q = self.DeclareVectorInputPort("position_measured", NUM_JOINTS)
        self._v = self.DeclareVectorInputPort("velocity_measured", NUM_JOINTS)
        self._tau = self.DeclareVectorInputPort("torque_external", NUM_JOINTS)
        self._state = self.DeclareAbstractState(AbstractValue.Make(MonitorState()))
        self._x = self.DeclareDiscreteState(np.full(3 * NUM_JOINTS, np.nan))  # q, v, τ_ext (Drake sign)
        self._healthy = self.DeclareDiscreteState(1)
        tickets = {self.abstract_state_ticket(self._state)}
        x_ticket = {self.discrete_state_ticket(self._x), self.discrete_state_ticket(self._healthy)}
        self.DeclareVectorOutputPort("robot_state", 2 * NUM_JOINTS, self._calc_state, prerequisites_of_calc=x_ticket)
        self.DeclareStateOutputPort("healthy", self._healthy)
        self.DeclareVectorOutputPort("torque_external", NUM_JOINTS, self._calc_torque, prerequisites_of_calc=x_ticket)
        self.DeclareAbstractOutputPort("report", lambda: AbstractValue.Make(MonitorState()), self._calc_report,
                                       prerequisites_of_calc=tickets)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    def _update(self, context, state):
        p = self._p
        t = float(context.get_time())
        s: MonitorState = context.get_abstract_state(self._state).get_value()
        newest = self._tap.newest()
        msg = newest[2] if newest is not None else None
        fault = StreamFault.NONE
        last_utime, last_seen, last_wall, messages = s.last_utime, s.last_seen_s, s.last_seen_wall_s, s.messages
        min_age, ages = s.min_age_s, s.ages_s
        x = np.array(context.get_discrete_state(self._x).value())
        if msg is not None and msg.utime != s.last_utime and msg.utime != 0:
            q = np.asarray(self._q.Eval(context), float)
            v = np.asarray(self._v.Eval(context), float)
            if msg.num_joints != NUM_JOINTS or not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
                fault = StreamFault.NAN
            wall = self._wall()
            age = wall - msg.utime * 1e-6
            # Delivery delay only ever adds to a message's age: its lower envelope (allowed to rise by
            # 100 µs per second for clock drift) is the clocks' offset, and a utime that makes a message
            # younger than that by more than the tolerance jumped forward.
            min_age = min(min_age + 1e-4 * max(wall - last_wall, 0.0) if np.isfinite(last_wall) else age, age)
            if fault == StreamFault.NONE and s.last_utime:
                if msg.utime <= s.last_utime or age < s.min_age_s - p["tol"]:
                    fault = StreamFault.UTIME_JUMP
                    min_age = age  # a new time base: sane again if it stays consistent
            last_utime, last_seen, last_wall, messages = int(msg.utime), t, wall, messages + 1
            ages = (ages + (age,))[-500:]
            if fault == StreamFault.NONE:
                x = np.concatenate([q, v, -np.asarray(self._tau.Eval(context), float)])
        if fault == StreamFault.NONE:
            if messages == 0:
                fault = StreamFault.NO_STATUS
            elif t - last_seen > p["stale"]:
                fault = StreamFault.STALE
        fault_s = t if fault not in (StreamFault.NONE, StreamFault.NO_STATUS) else s.fault_s
        if fault == StreamFault.NONE and t - fault_s < p["recover"]:
            fault = StreamFault.RECOVERING
        healthy = fault == StreamFault.NONE
        faults = s.faults
        if fault not in (StreamFault.NONE, StreamFault.RECOVERING, s.fault):
            faults = (faults + ((t, fault),))[-32:]
        state.get_mutable_abstract_state(self._state).set_value(
            MonitorState(last_utime, last_seen, last_wall, min_age, fault, fault_s, messages, faults, ages))
        state.get_mutable_discrete_state(self._x).SetFromVector(x)
        state.get_mutable_discrete_state(self._healthy).SetFromVector([1.0 if healthy else 0.0])

    def _calc_state(self, context, output: BasicVector):
        healthy = context.get_discrete_state(self._healthy).value()[0] > 0.5
        x = context.get_discrete_state(self._x).value()[:2 * NUM_JOINTS]
        output.SetFromVector(x if healthy else np.full(2 * NUM_JOINTS, np.nan))

    def _calc_torque(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._x).value()[2 * NUM_JOINTS:])

    def _calc_report(self, context, output):
        output.set_value(context.get_abstract_state(self._state).get_value())
