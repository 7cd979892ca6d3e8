"""HardwareCommandGate alone on a memq:// bus: what goes out, and when the arms hold."""

import numpy as np
from drake import lcmt_panda_command, lcmt_robot_state
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator

from lapdrake.contract import ARMS
from lapdrake.hardware.clock import HostClock
from lapdrake.hardware.operator_input import OperatorState
from lapdrake.systems.hardware.hardware_command_gate import STREAMS, HardwareCommandGate

PERIOD_S = 0.01
RATE = 0.25  # resume_rate_rad_s


class Bench:
    """The gate with fixed inputs; `wall_lag_s` puts the wall clock that far ahead of the diagram."""

    def __init__(self, wall_lag_s=0.0):
        self.lcm = DrakeLcm("memq://")
        self.wall_lag_s = wall_lag_s
        self.clock = HostClock(epoch_s=1.8e9, wall=lambda: 1.8e9 + self.context.get_time() + self.wall_lag_s)
        self.gate = HardwareCommandGate(self.lcm, self.clock, {a: f"CMD_{a}" for a in ARMS},
                                        {a: f"JAW_{a}" for a in ARMS}, "ENERGY", period_s=PERIOD_S,
                                        resume_rate_rad_s=RATE, max_lag_s=0.05)
        self.context = self.gate.CreateDefaultContext()
        self.sim = Simulator(self.gate, self.context)
        self.sent = {a: [] for a in ARMS}
        self.energy = []
        for a in ARMS:
            self.lcm.Subscribe(f"CMD_{a}", lambda d, a=a: self.sent[a].append(lcmt_panda_command.decode(d)))
        self.lcm.Subscribe("ENERGY", lambda d: self.energy.append(lcmt_robot_state.decode(d)))
        self.set(q=np.zeros(7), command=np.zeros(7), healthy=np.ones(len(STREAMS)),
                 operator=OperatorState(operator_enable=True, armed=True), energy=0.0)

    def set(self, q=None, command=None, healthy=None, operator=None, energy=None):
        g, c = self.gate, self.context
        for a in ARMS:
            if q is not None:
                g.GetInputPort(f"{a}_robot_state").FixValue(c, np.concatenate([q, np.zeros(7)]))
            if command is not None:
                g.GetInputPort(f"{a}_position_command").FixValue(c, command)
            g.GetInputPort(f"{a}_jaw_command").FixValue(c, [0.5])
        if healthy is not None:
            g.GetInputPort("stream_healthy").FixValue(c, healthy)
        if operator is not None:
            g.GetInputPort("operator").FixValue(c, operator)
        if energy is not None:
            g.GetInputPort("energy_command").FixValue(c, [energy])

    def advance(self, t):
        self.sim.AdvanceTo(t)
        self.lcm.HandleSubscriptions(0)
        return self.gate.GetOutputPort("report").Eval(self.context)


def test_nothing_is_sent_before_the_measured_q_is_known_then_it_is_held():
    b = Bench()
    b.set(q=np.full(7, np.nan))
    report = b.advance(0.1)
    assert b.sent["left"] == [] and report.hold_reason == "NO_STATE"
    b.set(q=np.full(7, 0.3), command=np.full(7, np.nan))
    b.advance(0.2)
    assert b.sent["left"] and np.allclose(b.sent["left"][-1].joint_position, 0.3)
    assert b.sent["left"][-1].control_mode_expected == 1  # position mode


def test_a_command_carries_the_wall_clock_as_utime():
    b = Bench()
    b.set(command=np.full(7, 0.1))
    b.advance(0.5)
    m = b.sent["right"][-1]
    assert abs(m.utime * 1e-6 - (1.8e9 + 0.5)) < PERIOD_S + 1e-6
    np.testing.assert_allclose(m.joint_position, 0.1)


def test_a_diagram_lagging_the_wall_clock_sends_nothing():
    b = Bench(wall_lag_s=0.2)
    b.set(command=np.full(7, 0.1))
    report = b.advance(0.3)
    assert b.sent["left"] == [] and report.published == 0 and report.late_skipped >= 29


def test_take_over_holds_and_disarms_and_the_hand_back_ramps():
    b = Bench()
    b.set(command=np.zeros(7), energy=1.0)
    b.advance(0.2)
    assert b.energy[-1].joint_position[0] == 1.0
    b.set(operator=OperatorState(operator_enable=True, armed=True, take_over=True), command=np.full(7, 0.2))
    report = b.advance(0.5)
    assert report.hold_reason == "TAKE_OVER" and not report.armed and b.energy[-1].joint_position[0] == 0.0
    assert np.allclose(b.sent["left"][-1].joint_position, 0.0)  # held while the stack moved on
    b.set(operator=OperatorState(operator_enable=True, armed=True))
    n = len(b.sent["left"])
    b.advance(1.5)
    q = np.array([m.joint_position[0] for m in b.sent["left"][n - 1:]])
    assert np.max(np.diff(q)) <= RATE * PERIOD_S + 1e-9        # no jump on hand-back
    assert abs(q[-1] - 0.2) < 1e-9                               # caught up: 0.2 rad at 0.25 rad/s


def test_the_hand_back_ramps_along_the_straight_line_in_joint_space():
    # Joint by joint, the small moves would end first and the path leave the RCM to first order.
    b = Bench()
    b.set(command=np.zeros(7))
    b.advance(0.2)
    target = np.array([0.2, 0.05, -0.1, 0.0, 0.02, 0.15, -0.2])
    b.set(operator=OperatorState(operator_enable=True, armed=True, take_over=True), command=target)
    b.advance(0.3)
    b.set(operator=OperatorState(operator_enable=True, armed=True))
    n = len(b.sent["left"])
    b.advance(1.5)
    q = np.array([m.joint_position for m in b.sent["left"][n:]])
    s = q @ target / (target @ target)                           # where along the line each command is
    assert np.allclose(q, np.outer(s, target), atol=1e-9)        # on the line, every joint in proportion
    assert np.all(np.diff(s) >= -1e-12) and 0.0 < s[0] < 0.2 and abs(s[-1] - 1.0) < 1e-9
    assert np.max(np.abs(np.diff(q, axis=0))) <= RATE * PERIOD_S + 1e-9


def test_an_unhealthy_stream_holds_and_the_e_stop_latches():
    b = Bench()
    healthy = np.ones(len(STREAMS))
    healthy[STREAMS.index("right_logger")] = 0.0
    b.set(healthy=healthy, command=np.full(7, 0.1), energy=1.0)
    report = b.advance(0.2)
    assert report.hold_reason == "RIGHT_LOGGER_UNHEALTHY" and b.energy[-1].joint_position[0] == 0.0
    assert b.gate.GetOutputPort("armed").Eval(b.context)[0] == 0.0
    b.set(healthy=np.ones(len(STREAMS)), operator=OperatorState(operator_enable=True, armed=True, estop=True))
    assert b.advance(0.4).hold_reason == "ESTOP"
