"""HardwareCommandGate: the last system before the wire — what the two FR3s, the jaws and the
electrosurgical unit are told, and when the hardware diagram holds and disarms."""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import DiagramBuilder, LeafSystem, TriggerType

from lapdrake.contract import ARMS, ENERGY_COMMAND, ImmutableValue, NUM_JOINTS, jaw_command_port, position_command_port
from lapdrake.hardware.operator_input import OperatorState

# stream_healthy: which stream each entry is (the station's order).
STREAMS = ("left_status", "right_status", "left_logger", "right_logger", "endoscope")


@dataclasses.dataclass(frozen=True)
class GateReport(ImmutableValue):
    """hold_reason: "" when commands flow, else why the arms hold (the first of: ESTOP, TAKE_OVER,
    an unhealthy stream's name, NO_STATE); resuming: the held command is still ramping back to the
    control stack's; published / late_skipped: command messages sent / not sent because the diagram
    lagged the wall clock; send: this tick's messages go out; energised: the energy command."""

    time_s: float = 0.0
    hold_reason: str = "INITIALIZING"
    resuming: tuple = (False, False)
    armed: bool = False
    energised: bool = False
    published: int = 0
    late_skipped: int = 0
    send: bool = False
    holds: tuple = ()   # (time, reason) of every change of hold_reason, oldest first (last 64)


def jaw_message(utime: int, name: str, value: float):
    """The jaw (and energy) command message: drake's `lcmt_robot_state` with one named joint.

    lapdrake's own command to an instrument actuator, on its own channel: utime (wall clock, µs),
    num_joints 1, joint_name ["left_jaw"] / ["right_jaw"] / ["energy"], joint_position [value] —
    the jaw aperture 0 (closed) … 1 (open), or the energy command 0/1. pydrake cannot define a new LCM
    type from Python, and lcmt_robot_state is a documented drake message every LCM tool can decode.
    """
    from drake import lcmt_robot_state
    m = lcmt_robot_state()
    m.utime = int(utime)
    m.num_joints = 1
    m.joint_name = [name]
    m.joint_position = [float(value)]
    return m


class HardwareCommandGate(LeafSystem):
    """
    .. pydrake_system::

        name: HardwareCommandGate
        input_ports:
        - left_position_command
        - left_jaw_command
        - right_position_command
        - right_jaw_command
        - energy_command
        - left_robot_state
        - right_robot_state
        - stream_healthy
        - operator
        output_ports:
        - armed
        - hold
        - report

    Every `period_s` (the command rate) it decides whether commands may flow: not while the operator
    has pressed the e-stop (latched) or taken over, nor while any stream of `stream_healthy` (STREAMS;
    1 = healthy) is unhealthy, nor before an arm's measured state is known. While they may not, each arm
    holds the last command that went out (before any, its measured q: from the tick after it is first
    measured, when the control stack has initialised from it), the jaws hold, and energy is
    off. When they may again, the held command ramps to the control stack's along the straight line
    in joint space, the joint with the most to go at `resume_rate_rad_s` (the IK may have moved on while
    the arm held), so a hand-back never jumps. `armed` (the station's contract output) is the operator's key switch and nothing holding.

    A publish event at the same rate sends, per arm, the held command through pydrake's
    PandaCommandSender (position mode) and an LcmPublisherSystem with the C++ serializer, as
    drake-franka-driver reads it. Both sit in a small sub-diagram that this gate publishes on demand
    (Drake's LcmPublisherSystem publishes unconditionally, and nothing may go out before the arm's
    measured q is known); the sub-diagram's time is set to the wall clock at that moment, so
    PandaCommandSender's `utime` is the wall clock in µs, what the driver compares with its own
    (`--expire_sec`). If the diagram lags the wall clock by more than `max_lag_s` its command is for a
    moment already gone: it is not sent (counted as late_skipped) and the driver holds the last one.
    The jaw and energy commands go out on their channels as `jaw_message`s; `send_commands=False` (a
    dry run) sends nothing at all. Outputs depend on state only.
    """

    def __init__(self, lcm, clock, command_channels: dict, jaw_channels: dict, energy_channel: str,
                 period_s: float = 0.01, resume_rate_rad_s: float = 0.25, max_lag_s: float = 0.05,
                 send_commands: bool = True):
        super().__init__()
        self._send_commands = bool(send_commands)
        from drake import lcmt_panda_command
        from pydrake.manipulation import PandaCommandSender, PandaControlMode
        from pydrake.systems.lcm import LcmPublisherSystem

        self._lcm, self._clock = lcm, clock
        self._jaw_channels, self._energy_channel = dict(jaw_channels), energy_channel
        self._period_s, self._max_step = float(period_s), float(resume_rate_rad_s) * float(period_s)
        self._max_lag_s = float(max_lag_s)
        self._senders = {}
        for arm in ARMS:
            b = DiagramBuilder()
            sender = b.AddNamedSystem("panda_command_sender", PandaCommandSender(NUM_JOINTS, PandaControlMode.kPosition))
            publisher = b.AddNamedSystem("publisher", LcmPublisherSystem.Make(
                command_channels[arm], lcmt_panda_command, lcm, publish_triggers={TriggerType.kForced},
                use_cpp_serializer=True))
            b.Connect(sender.get_output_port(), publisher.get_input_port())
            b.ExportInput(sender.GetInputPort("position"), "position")
            diagram = b.Build()
            diagram.set_name(f"{arm}_panda_command")
            self._senders[arm] = (diagram, diagram.CreateDefaultContext())

        self._commands = {arm: self.DeclareVectorInputPort(position_command_port(arm), NUM_JOINTS) for arm in ARMS}
        self._jaws = {arm: self.DeclareVectorInputPort(jaw_command_port(arm), 1) for arm in ARMS}
        self._energy = self.DeclareVectorInputPort(ENERGY_COMMAND, 1)
        self._states = {arm: self.DeclareVectorInputPort(f"{arm}_robot_state", 2 * NUM_JOINTS) for arm in ARMS}
        self._healthy = self.DeclareVectorInputPort("stream_healthy", len(STREAMS))
        self._operator = self.DeclareAbstractInputPort("operator", AbstractValue.Make(OperatorState()))
        # Discrete state: per arm [initialized, resuming, held q (7), held jaw], then [energy, armed, hold].
        self._arm_state = {arm: self.DeclareDiscreteState(np.concatenate([[0.0, 0.0], np.zeros(NUM_JOINTS), [1.0]]))
                           for arm in ARMS}
        self._flags = self.DeclareDiscreteState(np.array([0.0, 0.0, 1.0]))
        self._report = self.DeclareAbstractState(AbstractValue.Make(GateReport()))
        flags = {self.discrete_state_ticket(self._flags)}
        self.DeclareVectorOutputPort("armed", 1, lambda c, o: o.SetAtIndex(0, c.get_discrete_state(self._flags).value()[1]),
                                     prerequisites_of_calc=flags)
        self.DeclareVectorOutputPort("hold", 1, lambda c, o: o.SetAtIndex(0, c.get_discrete_state(self._flags).value()[2]),
                                     prerequisites_of_calc=flags)
        self.DeclareAbstractOutputPort("report", lambda: AbstractValue.Make(GateReport()),
                                       lambda c, o: o.set_value(c.get_abstract_state(self._report).get_value()),
                                       prerequisites_of_calc={self.abstract_state_ticket(self._report)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)

    def _hold_reason(self, context, operator: OperatorState, known: dict) -> str:
        if operator.estop:
            return "ESTOP"
        if operator.take_over:
            return "TAKE_OVER"
        healthy = np.asarray(self._healthy.Eval(context), float)
        for name, ok in zip(STREAMS, healthy):
            if not ok > 0.5:
                return f"{name.upper()}_UNHEALTHY"
        if not all(known.values()):
            return "NO_STATE"
        return ""

    def _update(self, context, state):
        t = float(context.get_time())
        operator = self._operator.Eval(context)
        report: GateReport = context.get_abstract_state(self._report).get_value()
        arm_states, known = {}, {}
        for arm in ARMS:
            s = np.array(context.get_discrete_state(self._arm_state[arm]).value())
            x = np.asarray(self._states[arm].Eval(context), float)
            first = s[0] < 0.5 and np.all(np.isfinite(x[:NUM_JOINTS]))
            if first:  # the first held command: the measured q, and coming to the stack's ramps
                s[0], s[1], s[2:2 + NUM_JOINTS] = 1.0, 1.0, x[:NUM_JOINTS]
            # Not known on the tick it is first measured: the control stack initialises from that
            # measurement on this same tick, so its command read now is not yet of it (traced over the
            # wire: a first command 2.5 mrad off the arm's q, both arms 1-4 mm off their trocars).
            known[arm] = bool(s[0] > 0.5 and not first and np.all(np.isfinite(x[:NUM_JOINTS])))
            arm_states[arm] = s
        reason = self._hold_reason(context, operator, known)
        flow = reason == ""
        resuming = []
        for arm in ARMS:
            s = arm_states[arm]
            if flow:
                command = np.asarray(self._commands[arm].Eval(context), float)
                held = s[2:2 + NUM_JOINTS]
                if np.all(np.isfinite(command)):
                    step = command - held
                    if s[1] > 0.5 and np.max(np.abs(step)) > self._max_step:
                        # Along the straight joint-space line, every joint in proportion (joint by joint,
                        # the small moves ended first and the path left the trocar to first order; a
                        # chord between two configurations on the RCM leaves it only to second order).
                        s[2:2 + NUM_JOINTS] = held + step * (self._max_step / np.max(np.abs(step)))
                    else:
                        s[2:2 + NUM_JOINTS], s[1] = command, 0.0
                jaw = float(self._jaws[arm].Eval(context)[0])
                if np.isfinite(jaw):
                    s[-1] = float(np.clip(jaw, 0.0, 1.0))
            else:
                s[1] = 1.0  # whatever the stack commands meanwhile, coming back ramps
            resuming.append(bool(s[1] > 0.5))
            state.get_mutable_discrete_state(self._arm_state[arm]).SetFromVector(s)
        armed = bool(operator.armed and flow)
        energy = float(self._energy.Eval(context)[0])
        energised = bool(armed and np.isfinite(energy) and energy >= 0.5)
        state.get_mutable_discrete_state(self._flags).SetFromVector(
            [float(energised), float(armed), 0.0 if flow else 1.0])
        holds = report.holds
        if reason != report.hold_reason:
            holds = (holds + ((t, reason),))[-64:]
        # This tick's messages go out (the publish event right after this update) only if the diagram
        # keeps up with the wall clock; the driver holds the last command meanwhile.
        send = self._clock.now() - t <= self._max_lag_s
        sent = sum(1 for arm in ARMS if arm_states[arm][0] > 0.5) if send else 0
        state.get_mutable_abstract_state(self._report).set_value(dataclasses.replace(
            report, time_s=t, hold_reason=reason, resuming=tuple(resuming), armed=armed, energised=energised,
            holds=holds, send=send, published=report.published + sent,
            late_skipped=report.late_skipped + (0 if send else 1)))

    def _publish(self, context):
        report: GateReport = context.get_abstract_state(self._report).get_value()
        if not (report.send and self._send_commands):
            return
        wall_s = self._clock.wall_s()
        utime = int(round(wall_s * 1e6))
        for arm in ARMS:
            s = context.get_discrete_state(self._arm_state[arm]).value()
            if s[0] < 0.5:
                continue  # nothing goes out before the arm's measured q is known
            diagram, sub = self._senders[arm]
            sub.SetTime(wall_s)
            diagram.get_input_port().FixValue(sub, s[2:2 + NUM_JOINTS])
            diagram.ForcedPublish(sub)
            self._lcm.Publish(self._jaw_channels[arm], jaw_message(utime, f"{arm}_jaw", s[-1]).encode())
        energised = context.get_discrete_state(self._flags).value()[0]
        self._lcm.Publish(self._energy_channel, jaw_message(utime, "energy", energised).encode())
