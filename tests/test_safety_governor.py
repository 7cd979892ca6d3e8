"""SafetyGovernor: RCM abort, joint limits, hand-over conditioning, NaN and stale holds."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from lapdrake.systems.control.safety_governor import (
    GovernorMode, GovernorReason, GovernorStatus, SafetyGovernor, SafetyGovernorParams)

# FR3 position limits (FACTS.md, current tables).
Q_MIN = np.array([-2.9007, -1.8361, -2.9007, -3.0770, -2.8763, 0.4398, -3.0508])
Q_MAX = np.array([2.9007, 1.8361, 2.9007, -0.1169, 2.8763, 4.6216, 3.0508])
Q_HOME = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
PARAMS = SafetyGovernorParams()
GOVERNOR = SafetyGovernor(PARAMS, Q_MIN, Q_MAX)


class Rig:
    """A governor, its context and the inputs of one tick, stepped with the forced update event."""

    def __init__(self, governor=GOVERNOR, q=Q_HOME):
        self.governor = governor
        self.context = governor.CreateDefaultContext()
        self.inputs = dict(position_command_in=np.array(q), rcm_error=[0.0],
                           robot_state=np.concatenate([q, np.zeros(7)]), engage=[1.0],
                           input_age_s=[0.0])
        self.t = 0.0

    def tick(self, **changes):
        self.inputs.update(changes)
        for name, value in self.inputs.items():
            self.governor.GetInputPort(name).FixValue(self.context, np.asarray(value, float))
        self.context.SetTime(self.t)
        self.governor.ExecuteForcedEvents(self.context)
        self.t += PARAMS.period_s
        return self.status

    @property
    def status(self) -> GovernorStatus:
        return self.governor.GetOutputPort("status").Eval(self.context)

    @property
    def command(self) -> np.ndarray:
        return self.governor.GetOutputPort("position_command").Eval(self.context)

    @property
    def inhibit(self) -> float:
        return self.governor.GetOutputPort("energy_inhibit").Eval(self.context)[0]


def _moved(dq=0.01):
    return Q_HOME + dq


def test_governor_passes_commands_when_ok():
    rig = Rig()
    assert rig.tick().mode == GovernorMode.OK
    assert rig.tick(position_command_in=_moved()).mode == GovernorMode.OK
    np.testing.assert_array_equal(rig.command, _moved())
    assert rig.inhibit == 0.0


def test_governor_aborts_above_5mm_rcm_error_and_stays_aborted():
    rig = Rig()
    assert rig.tick(rcm_error=[0.0049]).mode == GovernorMode.OK
    rig.tick(position_command_in=_moved(0.01))
    status = rig.tick(rcm_error=[0.0051], position_command_in=_moved(0.02))
    assert (status.mode, status.reason) == (GovernorMode.ABORT, GovernorReason.RCM_ERROR)
    np.testing.assert_array_equal(rig.command, _moved(0.01))  # The last command accepted while OK.
    for _ in range(5):  # Latched: the error clearing does not recover.
        assert rig.tick(rcm_error=[0.0], position_command_in=_moved(0.03)).mode == GovernorMode.ABORT
    np.testing.assert_array_equal(rig.command, _moved(0.01))
    assert rig.inhibit == 1.0
    assert rig.status.since_s == pytest.approx(2 * PARAMS.period_s)


def test_governor_rcm_abort_threshold_is_configurable():
    rig = Rig(SafetyGovernor(SafetyGovernorParams(abort_rcm_error_m=0.010), Q_MIN, Q_MAX))
    assert rig.tick(rcm_error=[0.0099]).mode == GovernorMode.OK
    assert rig.tick(rcm_error=[0.0101]).reason == GovernorReason.RCM_ERROR


def test_governor_ignores_rcm_error_before_engaged():
    rig = Rig()
    status = rig.tick(engage=[0.0], rcm_error=[0.02])
    assert (status.mode, status.reason) == (GovernorMode.HOLD, GovernorReason.NOT_ENGAGED)
    assert rig.inhibit == 1.0
    assert rig.tick(engage=[1.0], rcm_error=[0.0]).mode == GovernorMode.OK


def test_governor_stops_near_joint_limit_and_allows_backing_away():
    q_near = Q_HOME.copy()
    q_near[3] = Q_MAX[3] - 0.1  # Joint 4 max is −0.1169 rad.
    rig = Rig(q=q_near)
    assert rig.tick().mode == GovernorMode.OK
    toward = q_near.copy()
    toward[3] = Q_MAX[3] - 0.03  # Into the 0.05 rad margin.
    status = rig.tick(position_command_in=toward)
    assert (status.mode, status.reason) == (GovernorMode.HOLD, GovernorReason.JOINT_LIMIT)
    np.testing.assert_array_equal(rig.command, q_near)
    # The arm overshoots into the margin: further toward the limit stays held, backing away is fine.
    measured = q_near.copy()
    measured[3] = Q_MAX[3] - 0.02
    rig.inputs["robot_state"] = np.concatenate([measured, np.zeros(7)])
    assert rig.tick(position_command_in=toward + np.eye(7)[3] * 0.01).mode == GovernorMode.HOLD
    assert rig.tick(position_command_in=toward).mode == GovernorMode.OK
    np.testing.assert_array_equal(rig.command, toward)


def test_governor_aborts_beyond_joint_limit():
    rig = Rig()
    rig.tick()
    beyond = Q_HOME.copy()
    beyond[5] = Q_MIN[5] - 0.001
    status = rig.tick(robot_state=np.concatenate([beyond, np.zeros(7)]))
    assert (status.mode, status.reason) == (GovernorMode.ABORT, GovernorReason.JOINT_LIMIT_EXCEEDED)
    assert rig.tick(robot_state=np.concatenate([Q_HOME, np.zeros(7)])).mode == GovernorMode.ABORT


class CountingConditioning:
    def __init__(self, value):
        self.value, self.calls = value, 0

    def __call__(self, q):
        assert q.shape == (7,)
        self.calls += 1
        return self.value


def test_governor_refuses_hand_over_when_poorly_conditioned():
    conditioning = CountingConditioning(0.019)
    rig = Rig(SafetyGovernor(PARAMS, Q_MIN, Q_MAX, conditioning))
    assert rig.tick(engage=[0.0]).reason == GovernorReason.NOT_ENGAGED
    assert conditioning.calls == 0  # Checked at hand-over only.
    status = rig.tick(engage=[1.0])
    assert (status.mode, status.reason) == (GovernorMode.ABORT, GovernorReason.POOR_CONDITIONING)
    np.testing.assert_array_equal(rig.command, Q_HOME)
    assert rig.inhibit == 1.0
    conditioning.value = 1.0
    assert rig.tick(engage=[0.0]).mode == GovernorMode.ABORT  # Latched.
    assert rig.tick(engage=[1.0]).mode == GovernorMode.ABORT


def test_governor_checks_conditioning_once_per_hand_over():
    conditioning = CountingConditioning(0.021)
    rig = Rig(SafetyGovernor(PARAMS, Q_MIN, Q_MAX, conditioning))
    for _ in range(3):
        assert rig.tick().mode == GovernorMode.OK
    assert conditioning.calls == 1
    rig.tick(engage=[0.0])
    conditioning.value = 0.0
    assert rig.tick(engage=[1.0]).reason == GovernorReason.POOR_CONDITIONING
    assert conditioning.calls == 2


def test_governor_non_finite_conditioning_refuses_hand_over():
    rig = Rig(SafetyGovernor(PARAMS, Q_MIN, Q_MAX, lambda q: float("nan")))
    assert rig.tick().reason == GovernorReason.POOR_CONDITIONING


@pytest.mark.parametrize("port, index", [("position_command_in", 2), ("rcm_error", 0),
                                         ("robot_state", 3), ("robot_state", 10), ("engage", 0),
                                         ("input_age_s", 0)])
def test_governor_holds_on_nan(port, index):
    rig = Rig()
    rig.tick(position_command_in=_moved())
    good = np.array(rig.inputs[port], float)
    bad = (_moved(0.02) if port == "position_command_in" else good).copy()
    bad[index] = np.nan
    # A new command arrives in the same tick (or is itself the NaN input): it must not pass.
    status = rig.tick(**{"position_command_in": _moved(0.02), port: bad})
    assert (status.mode, status.reason) == (GovernorMode.HOLD, GovernorReason.NAN)
    np.testing.assert_array_equal(rig.command, _moved())
    assert rig.inhibit == 1.0
    assert rig.tick(**{port: good, "position_command_in": _moved(0.03)}).mode == GovernorMode.OK
    # (For port == "position_command_in" the second key wins: the recovered command.)
    np.testing.assert_array_equal(rig.command, _moved(0.03))


def test_governor_holds_on_stale_input_and_recovers():
    rig = Rig()
    rig.tick(position_command_in=_moved(), input_age_s=[0.249])
    assert rig.status.mode == GovernorMode.OK
    status = rig.tick(position_command_in=_moved(0.02), input_age_s=[0.25])
    assert (status.mode, status.reason) == (GovernorMode.HOLD, GovernorReason.STALE)
    np.testing.assert_array_equal(rig.command, _moved())
    assert rig.inhibit == 1.0
    assert rig.tick(input_age_s=[0.3]).since_s == status.since_s
    status = rig.tick(input_age_s=[0.01])
    assert status.mode == GovernorMode.OK
    np.testing.assert_array_equal(rig.command, _moved(0.02))
    assert rig.inhibit == 0.0


def test_governor_initialises_from_measured_q_and_runs_at_100hz():
    governor = SafetyGovernor(PARAMS, Q_MIN, Q_MAX)
    simulator = Simulator(governor)
    context = simulator.get_mutable_context()
    q_measured = Q_HOME + 0.1
    governor.GetInputPort("position_command_in").FixValue(context, np.full(7, np.nan))
    governor.GetInputPort("rcm_error").FixValue(context, [0.0])
    governor.GetInputPort("robot_state").FixValue(context, np.concatenate([q_measured, np.zeros(7)]))
    governor.GetInputPort("engage").FixValue(context, [1.0])
    governor.GetInputPort("input_age_s").FixValue(context, [0.0])
    simulator.Initialize()
    np.testing.assert_array_equal(governor.GetOutputPort("position_command").Eval(context), q_measured)
    simulator.AdvanceTo(0.055)
    status = governor.GetOutputPort("status").Eval(context)
    assert (status.mode, status.reason) == (GovernorMode.HOLD, GovernorReason.NAN)
    assert status.time_s == pytest.approx(0.05)  # Ticks every 10 ms.
    np.testing.assert_array_equal(governor.GetOutputPort("position_command").Eval(context), q_measured)
    assert not any(governor.HasDirectFeedthrough(i, o) for i in range(5) for o in range(3))


def test_params_load_from_scenario_yaml():
    from pydrake.common.yaml import yaml_load_typed

    params = yaml_load_typed(schema=SafetyGovernorParams, data="abort_rcm_error_m: 0.01\n")
    assert (params.abort_rcm_error_m, params.stale_after_s) == (0.01, 0.25)
