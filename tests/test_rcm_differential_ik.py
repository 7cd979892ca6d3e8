"""RcmKinematics, the build-time trocar IK and the RcmDifferentialIK QP controller.

The closed-loop tests use a perfect robot (measured state = command, through a tiny LeafSystem), so
every RCM error seen is the controller's own kinematic error.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource, VectorLogSink

from lapdrake import geometry
from lapdrake.systems.control.rcm_kinematics import (RcmKinematics, UnreachableTrocarError,
                                             solve_initial_configuration)
from lapdrake.geometry import TrocarCoordinates
from lapdrake.systems.control.rcm_differential_ik import RcmDifferentialIK, RcmIkParams

# The station's left arm: base facing the workspace, trocar near the world origin.
X_WB_LEFT = RigidTransform(RollPitchYaw(0.0, 0.0, 2.4), [0.62, -0.42, 0.0])
P_WT_LEFT = np.array([0.13, -0.035, 0.12])
START = TrocarCoordinates(roll=0.0, depression=0.75,
                          heading=float(np.arctan2(-P_WT_LEFT[1], -P_WT_LEFT[0])), depth=0.10)
PERIOD_S = 0.005
# Requirement on the kinematic RCM error under fast motion (the hardware abort is 5 mm, docs/design.md §6).
RCM_BOUND_M = 1e-4


@functools.lru_cache(maxsize=None)
def _setup():
    kin = RcmKinematics.build("left", X_WB_LEFT, "grasper", P_WT_LEFT)
    q0 = solve_initial_configuration(kin, START, None, "left")
    return kin, q0


class PerfectRobot(LeafSystem):
    """robot_state = [q_cmd, 0]: a robot that tracks the position command exactly, instantly."""

    def __init__(self):
        LeafSystem.__init__(self)
        self.DeclareVectorInputPort("position_command", 7)
        self.DeclareVectorOutputPort("robot_state", 14, self._calc)

    def _calc(self, context, output: BasicVector):
        output.SetFromVector(np.concatenate([self.get_input_port().Eval(context), np.zeros(7)]))


class TrocarScript(LeafSystem):
    """trocar_target(t) from min-jerk segments between trocar-coordinate waypoints."""

    def __init__(self, waypoints, durations):
        LeafSystem.__init__(self)
        self._w = [np.asarray(w.as_array()) for w in waypoints]
        self._t = np.concatenate([[0.0], np.cumsum(durations)])
        self.DeclareVectorOutputPort("trocar_target", 4, self._calc)

    def value(self, t: float) -> np.ndarray:
        i = int(np.clip(np.searchsorted(self._t, t, side="right") - 1, 0, len(self._w) - 2))
        s = np.clip((t - self._t[i]) / (self._t[i + 1] - self._t[i]), 0.0, 1.0)
        blend = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        return self._w[i] + blend * (self._w[i + 1] - self._w[i])

    def _calc(self, context, output: BasicVector):
        output.SetFromVector(self.value(context.get_time()))

    @property
    def end_time_s(self) -> float:
        return float(self._t[-1])


def _run(targets_system, duration_s: float, params: RcmIkParams | None = None, port="trocar_target",
         X_WE_other: RigidTransform | None = None):
    kin, q0 = _setup()
    builder = DiagramBuilder()
    ik = builder.AddSystem(RcmDifferentialIK(kin, params or RcmIkParams(period_s=PERIOD_S)))
    robot = builder.AddSystem(PerfectRobot())
    source = builder.AddSystem(targets_system)
    builder.Connect(ik.GetOutputPort("position_command"), robot.get_input_port())
    builder.Connect(robot.get_output_port(), ik.GetInputPort("robot_state"))
    builder.Connect(source.get_output_port(), ik.GetInputPort(port))
    if X_WE_other is not None:  # the other instrument, standing still
        other = builder.AddSystem(ConstantValueSource(AbstractValue.Make(X_WE_other)))
        builder.Connect(other.get_output_port(), ik.GetInputPort("other_tip_pose"))
    logs = {}
    for name in ("position_command", "rcm_error", "trocar_state"):
        sink = builder.AddSystem(VectorLogSink(ik.GetOutputPort(name).size(), PERIOD_S))
        builder.Connect(ik.GetOutputPort(name), sink.get_input_port())
        logs[name] = sink
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    ik.set_initial_command(ik.GetMyMutableContextFromRoot(context), q0)
    simulator.AdvanceTo(duration_s)
    data = {name: sink.FindLog(context) for name, sink in logs.items()}
    ik_context = ik.GetMyContextFromRoot(context)
    return kin, ik, ik_context, data


def _tip_positions(kin, q_log) -> np.ndarray:
    return np.array([kin.tip_pose(q).translation() for q in q_log.T])


def test_initial_configuration_puts_shaft_through_trocar():
    kin, q0 = _setup()
    assert kin.rcm_error(q0) <= 1e-5
    X_WE = kin.tip_pose(q0)
    np.testing.assert_allclose(X_WE.translation(),
                               geometry.tip_pose_from_trocar(P_WT_LEFT, START).translation(), atol=1e-5)
    coords = kin.trocar_coordinates(q0)
    np.testing.assert_allclose(coords.as_array(), START.as_array(), atol=1e-4)
    assert np.all(q0 >= kin.q_min + 0.05 - 1e-9) and np.all(q0 <= kin.q_max - 0.05 + 1e-9)
    assert 0.0 < kin.inverse_condition(q0) <= 1.0


def test_unreachable_trocar_error_names_the_arm():
    far = RcmKinematics.build("left", X_WB_LEFT, "grasper", P_WT_LEFT + np.array([3.0, 0.0, 0.0]))
    with pytest.raises(UnreachableTrocarError, match="left arm") as info:
        solve_initial_configuration(far, START, None, "left", restarts=3)
    assert isinstance(info.value, ValueError)


def test_jacobians_match_finite_differences():
    kin, q0 = _setup()
    q = q0 + np.array([0.05, -0.04, 0.03, 0.02, -0.05, 0.04, 0.3])  # Off the trocar: e_W ≠ 0.
    snap = kin.snapshot(q)
    J_roll, Jv_WE, J_rcm = snap.J_roll.copy(), snap.Jv_WE.copy(), snap.J_rcm.copy()
    R_perp, e0 = snap.R_perp.copy(), snap.e_W.copy()
    eps = 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = eps
        a, b = kin.snapshot(q + dq), kin.snapshot(q - dq)
        droll = geometry.wrap_angle(a.coords.roll - b.coords.roll) / (2 * eps)
        assert abs(droll - J_roll[0, i]) < 1e-6
        np.testing.assert_allclose((a.X_WE.translation() - b.X_WE.translation()) / (2 * eps), Jv_WE[:, i],
                                   atol=1e-6)
        # The RCM rows are the rate of the trocar offset ⟂ to the shaft: R_perp ė = −J_rcm v.
        de = (a.e_W - b.e_W) / (2 * eps)
        np.testing.assert_allclose(R_perp @ de, -J_rcm[:, i], atol=1e-3 * np.linalg.norm(e0) + 1e-6)


def test_fast_trocar_motion_keeps_rcm_within_0p1_mm_and_reaches_target():
    s = START
    waypoints = [
        s,
        TrocarCoordinates(0.8, s.depression, s.heading, s.depth + 0.04),  # insert 40 mm, roll
        TrocarCoordinates(0.8, s.depression - 0.25, s.heading + 0.25, s.depth + 0.04),
        TrocarCoordinates(-0.6, s.depression + 0.15, s.heading - 0.2, s.depth - 0.02),
        TrocarCoordinates(-0.6, s.depression + 0.15, s.heading + 0.25, s.depth + 0.01),
        TrocarCoordinates(0.3, s.depression, s.heading, s.depth),
    ]
    script = TrocarScript(waypoints, [0.68, 0.77, 1.45, 0.68, 0.45])  # Peaks 107–110 mm/s.
    settle_s = 0.6
    kin, ik, ik_context, data = _run(script, script.end_time_s + settle_s)
    q = data["position_command"].data()
    t = data["position_command"].sample_times()
    p_WE = _tip_positions(kin, q)
    speed = np.linalg.norm(np.diff(p_WE, axis=0), axis=1) / np.diff(t)
    # The motion really is fast: commanded tip speeds of ~110 mm/s.
    assert speed.max() >= 0.10
    rcm = np.array([kin.rcm_error(qi) for qi in q.T])
    assert rcm.max() <= RCM_BOUND_M, f"max RCM error {rcm.max() * 1e3:.4f} mm"
    np.testing.assert_allclose(data["rcm_error"].data()[0], rcm, atol=1e-12)  # Output = measured.
    assert np.all(q >= kin.q_min[:, None]) and np.all(q <= kin.q_max[:, None])
    final = geometry.tip_pose_from_trocar(P_WT_LEFT, waypoints[-1])
    assert np.linalg.norm(p_WE[-1] - final.translation()) <= 0.5e-3
    assert abs(geometry.wrap_angle(data["trocar_state"].data()[0, -1] - waypoints[-1].roll)) <= 5e-3
    assert ik.qp_failure_count(ik_context) == 0


def test_target_outside_workspace_respects_limits_and_holds_rcm():
    s = START
    # Heading turned toward the arm's own base: the flange would have to pass beyond the base.
    waypoints = [s, TrocarCoordinates(2.5, 0.1, s.heading - 2.8, 0.25)]
    script = TrocarScript(waypoints, [1.5])
    kin, ik, ik_context, data = _run(script, 2.5)
    q = data["position_command"].data()
    margin = ik.params.joint_margin_rad
    assert np.all(q >= kin.q_min[:, None] + margin - 1e-9) and np.all(q <= kin.q_max[:, None] - margin + 1e-9)
    assert np.all(np.isfinite(q))
    rcm = np.array([kin.rcm_error(qi) for qi in q.T])
    assert rcm.max() <= RCM_BOUND_M, f"max RCM error {rcm.max() * 1e3:.4f} mm"
    # The target was really out of reach (the tip did not get there).
    final = geometry.tip_pose_from_trocar(P_WT_LEFT, waypoints[-1]).translation()
    assert np.linalg.norm(kin.tip_pose(q[:, -1]).translation() - final) > 0.02


class ConstantPose(LeafSystem):
    def __init__(self, X_WE: RigidTransform):
        LeafSystem.__init__(self)
        self.DeclareAbstractOutputPort("X_WE", lambda: AbstractValue.Make(RigidTransform()),
                                       lambda context, out: out.set_value(X_WE))


def test_tip_pose_target_tracks_position_and_roll():
    target = TrocarCoordinates(0.5, START.depression - 0.1, START.heading + 0.1, START.depth + 0.02)
    X_WE = geometry.tip_pose_from_trocar(P_WT_LEFT, target)
    kin, ik, ik_context, data = _run(ConstantPose(X_WE), 1.0, port="tip_pose_target")
    q_end = data["position_command"].data()[:, -1]
    assert np.linalg.norm(kin.tip_pose(q_end).translation() - X_WE.translation()) <= 0.5e-3
    assert abs(geometry.wrap_angle(kin.trocar_coordinates(q_end).roll - target.roll)) <= 5e-3
    assert kin.rcm_error(q_end) <= RCM_BOUND_M


def test_depth_target_is_clamped_to_the_shaft():
    far_in = TrocarCoordinates(START.roll, START.depression, START.heading, 0.30)
    script = TrocarScript([START, far_in], [1.0])
    params = RcmIkParams(period_s=PERIOD_S, max_depth_m=0.14)
    kin, ik, ik_context, data = _run(script, 2.0, params)
    depth = data["trocar_state"].data()[3]
    assert depth.max() <= 0.14 + 1e-6
    assert depth[-1] >= 0.14 - 1e-3


def test_period_slower_than_100_hz_is_rejected():
    kin, _ = _setup()
    with pytest.raises(ValueError, match="100 Hz"):
        RcmDifferentialIK(kin, RcmIkParams(period_s=0.02))


def test_initialises_from_first_measured_state():
    kin, q0 = _setup()
    ik = RcmDifferentialIK(kin, RcmIkParams(period_s=PERIOD_S))
    context = ik.CreateDefaultContext()
    ik.GetInputPort("robot_state").FixValue(context, np.concatenate([q0, np.zeros(7)]))
    simulator = Simulator(ik, context)
    simulator.AdvanceTo(0.05)  # Initialisation event, then held tip with no target connected.
    q_cmd = ik.GetOutputPort("position_command").Eval(context)
    np.testing.assert_allclose(kin.tip_pose(q_cmd).translation(), kin.tip_pose(q0).translation(), atol=1e-6)
    assert ik.GetOutputPort("rcm_error").Eval(context)[0] <= 1e-5


def test_command_is_blended_to_a_displaced_arm():
    kin, q0 = _setup()
    params = RcmIkParams(period_s=PERIOD_S, slowdown_tolerance_rad=0.02, resync_tolerance_rad=0.05)
    ik = RcmDifferentialIK(kin, params)
    context = ik.CreateDefaultContext()
    ik.set_initial_command(context, q0)
    q_pushed = q0 + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.4])  # Pushed far about the shaft.
    ik.GetInputPort("robot_state").FixValue(context, np.concatenate([q_pushed, np.zeros(7)]))
    ik.GetInputPort("trocar_target").FixValue(context, START.as_array())
    simulator = Simulator(ik, context)
    simulator.AdvanceTo(0.05)
    q_cmd = ik.GetOutputPort("position_command").Eval(context)
    # Never more than the leash (plus one step of joint motion) from where the arm really is.
    v_step = ik.params.velocity_limit_fraction * kin.v_max.max() * PERIOD_S
    assert np.max(np.abs(q_cmd - q_pushed)) <= 0.05 + v_step
    assert ik.resync_count(context) > 0
    assert kin.rcm_error(q_cmd) <= RCM_BOUND_M


class LaggingRobot(LeafSystem):
    """The FR3's measured command response (FACTS): 85 ms pure delay then a 205 ms first-order lag."""

    def __init__(self, q0, period_s=PERIOD_S, delay_s=0.085, lag_s=0.205):
        LeafSystem.__init__(self)
        self._n = int(round(delay_s / period_s))
        self._alpha = period_s / lag_s
        self.DeclareVectorInputPort("position_command", 7)
        self._buffer = self.DeclareDiscreteState(np.tile(q0, self._n))
        self._q = self.DeclareDiscreteState(np.asarray(q0, float))
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "robot_state", 14, lambda context, out: out.SetFromVector(np.concatenate(
                [context.get_discrete_state(self._q).get_value(), np.zeros(7)])),
            prerequisites_of_calc={self.xd_ticket()})

    def _update(self, context, state):
        buffer = context.get_discrete_state(self._buffer).get_value().reshape(self._n, 7)
        q = context.get_discrete_state(self._q).get_value()
        state.get_mutable_vector(self._q).set_value(q + self._alpha * (buffer[0] - q))
        buffer = np.vstack([buffer[1:], self.get_input_port().Eval(context)])
        state.get_mutable_vector(self._buffer).set_value(buffer.ravel())


def test_lagging_arm_slows_the_command_which_stays_on_the_rcm():
    kin, q0 = _setup()
    s = START
    waypoints = [s, TrocarCoordinates(0.8, s.depression - 0.2, s.heading + 0.2, s.depth + 0.04)]
    builder = DiagramBuilder()
    ik = builder.AddSystem(RcmDifferentialIK(kin, RcmIkParams(period_s=PERIOD_S)))
    robot = builder.AddSystem(LaggingRobot(q0))
    source = builder.AddSystem(TrocarScript(waypoints, [0.6]))  # ~150 mm/s asked.
    builder.Connect(ik.GetOutputPort("position_command"), robot.get_input_port())
    builder.Connect(robot.get_output_port(), ik.GetInputPort("robot_state"))
    builder.Connect(source.get_output_port(), ik.GetInputPort("trocar_target"))
    command = builder.AddSystem(VectorLogSink(7, PERIOD_S))
    builder.Connect(ik.GetOutputPort("position_command"), command.get_input_port())
    measured_rcm = builder.AddSystem(VectorLogSink(1, PERIOD_S))
    builder.Connect(ik.GetOutputPort("rcm_error"), measured_rcm.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    ik_context = ik.GetMyMutableContextFromRoot(context)
    ik.set_initial_command(ik_context, q0)
    simulator.AdvanceTo(2.0)
    q_cmd = command.FindLog(context).data()
    assert max(kin.rcm_error(q) for q in q_cmd.T) <= RCM_BOUND_M
    # The arm's joint-space lag cuts corners off the RCM; slowing the command keeps that well under the
    # 5 mm hardware abort (docs/design.md §6).
    assert measured_rcm.FindLog(context).data().max() <= 2.5e-3
    assert ik.resync_count(ik_context) == 0
    final = geometry.tip_pose_from_trocar(P_WT_LEFT, waypoints[-1]).translation()
    assert np.linalg.norm(kin.tip_pose(q_cmd[:, -1]).translation() - final) <= 1e-3


class SteppedTargets(LeafSystem):
    """A new trocar target every 100 ms (the action rate), jumping up to 1 rad roll and ~15 mm tip."""

    def __init__(self):
        LeafSystem.__init__(self)
        self.DeclareVectorOutputPort("trocar_target", 4, self._calc)

    def _calc(self, context, output: BasicVector):
        k = int(context.get_time() / 0.1)
        jump = np.random.default_rng(k).uniform(-1, 1, 4) * [1.0, 0.15, 0.15, 0.03]
        output.SetFromVector(START.as_array() + (jump if k % 2 else 0.0))


def test_stepped_targets_keep_rcm_within_0p1_mm():
    kin, ik, ik_context, data = _run(SteppedTargets(), 2.0)
    assert data["rcm_error"].data().max() <= RCM_BOUND_M
    assert ik.qp_failure_count(ik_context) == 0


def test_acceleration_bound_smooths_stepped_targets_and_still_reaches_them():
    def tip_accelerations(params):
        kin, ik, ik_context, data = _run(SteppedTargets(), 1.0, params)
        p = _tip_positions(kin, data["position_command"].data())
        a = np.linalg.norm(np.diff(p, 2, axis=0), axis=1) / PERIOD_S ** 2
        return a, data, ik, ik_context, kin

    free, *_ = tip_accelerations(RcmIkParams(period_s=PERIOD_S))
    bound = 1.0
    bounded, data, ik, ik_context, kin = tip_accelerations(
        RcmIkParams(period_s=PERIOD_S, max_tip_accel_m_s2=bound, max_roll_accel_rad_s2=20.0))
    assert free.max() > 20 * bound  # the staircase asks for a lurch at every step
    # The bound is on the desired velocity; the QP's damping, posture and roll rows (1 rad roll steps here)
    # make the achieved tip velocity differ from it a little.
    assert np.percentile(bounded, 90) <= 1.1 * bound and bounded.max() <= 2.0 * bound
    assert data["rcm_error"].data().max() <= RCM_BOUND_M and ik.qp_failure_count(ik_context) == 0
    # A held target is still reached: a 12 mm jump at 1 m/s² takes ~0.25 s (bang-bang: 2·sqrt(d/a)).
    _assert_reaches_a_held_jump(RcmIkParams(period_s=PERIOD_S, max_tip_accel_m_s2=bound))


def _assert_reaches_a_held_jump(params):
    """A target jumping 0.1 rad in depression and heading and then held is reached within 1 s, on the RCM."""
    jump = TrocarCoordinates(START.roll, START.depression + 0.1, START.heading + 0.1, START.depth)
    kin, ik, ik_context, data = _run(TrocarScript([START, jump, jump], [0.005, 1.0]), 1.0, params)
    tip = _tip_positions(kin, data["position_command"].data())
    goal = geometry.tip_pose_from_trocar(kin.p_WT, jump).translation()
    assert np.linalg.norm(tip[0] - goal) > 0.01 and np.linalg.norm(tip[-1] - goal) < 1e-3
    assert data["rcm_error"].data().max() <= RCM_BOUND_M


def test_joint_acceleration_bound_holds_every_joint_and_still_reaches_the_target():
    bound = 10.0  # the FR3's published joint acceleration limit, rad/s²

    def joint_accelerations(params):
        kin, ik, ik_context, data = _run(SteppedTargets(), 1.0, params)
        q = data["position_command"].data()
        return np.abs(np.diff(q, 2, axis=1)) / PERIOD_S ** 2, data, ik, ik_context

    free, *_ = joint_accelerations(RcmIkParams(period_s=PERIOD_S))
    bounded, data, ik, ik_context = joint_accelerations(RcmIkParams(period_s=PERIOD_S, max_joint_accel_rad_s2=bound))
    assert free.max() > 5 * bound  # the staircase asks the joints for a lurch at every step
    assert bounded.max() <= bound * (1 + 1e-6) + 1e-9
    assert data["rcm_error"].data().max() <= RCM_BOUND_M and ik.qp_failure_count(ik_context) == 0
    _assert_reaches_a_held_jump(RcmIkParams(period_s=PERIOD_S, max_joint_accel_rad_s2=bound))


def test_instrument_clearance_stops_short_of_the_other_instrument_and_never_pushes():
    kin, q0 = _setup()
    goal = TrocarCoordinates(START.roll, START.depression + 0.3, START.heading + 0.3, START.depth)
    # The other instrument (through another trocar: its axis across ours) lies where our tip goes.
    X_goal = geometry.tip_pose_from_trocar(kin.p_WT, goal)
    R_other = X_goal.rotation() @ RotationMatrix(RollPitchYaw(np.pi / 2, 0.0, 0.0))
    X_other = RigidTransform(R_other, X_goal.translation() + 0.02 * R_other.col(2))
    clearance = 0.01
    params = RcmIkParams(period_s=PERIOD_S, instrument_clearance_m=clearance)
    ik_free = RcmDifferentialIK(kin, params)

    def axis_distances(data, ik, X_other_pose=None):
        other = ik.instrument_axis(X_other if X_other_pose is None else X_other_pose)
        return np.array([np.linalg.norm(np.subtract(*geometry.closest_points_of_segments(
            *ik.instrument_axis(kin.tip_pose(q)), *other))) for q in data["position_command"].data().T])

    def script():
        return TrocarScript([START, goal, goal], [0.005, 1.5])

    _, _, _, unguarded = _run(script(), 1.5, RcmIkParams(period_s=PERIOD_S))
    assert axis_distances(unguarded, ik_free)[-1] < 1e-3  # without the row it drives into the other
    _, ik, ik_context, data = _run(script(), 1.5, params, X_WE_other=X_other)
    d = axis_distances(data, ik)
    assert d[0] > 2 * clearance and d.min() >= 0.98 * clearance and d[-1] < 1.2 * clearance
    assert data["rcm_error"].data().max() <= RCM_BOUND_M and ik.qp_failure_count(ik_context) == 0
    # Inside the clearance already, holding its own target: the arm is not pushed away.
    X_start = geometry.tip_pose_from_trocar(kin.p_WT, START)
    X_near = RigidTransform(R_other, X_start.translation() + 0.005 * X_start.rotation().col(0))
    _, ik, ik_context, data = _run(TrocarScript([START, START], [1.0]), 0.5, params, X_WE_other=X_near)
    d = axis_distances(data, ik, X_near)
    assert 0.0 < d[0] < clearance  # the row is active, and the tip holds (it is not pushed away)
    tips = _tip_positions(kin, data["position_command"].data())
    assert np.linalg.norm(tips - tips[0], axis=1).max() < 1e-5 and abs(d[-1] - d[0]) < 1e-5


def test_closest_points_of_segments_match_a_dense_sampling():
    rng = np.random.default_rng(3)
    u = np.linspace(0.0, 1.0, 801)
    for _ in range(50):
        a0, a1, b0, b1 = rng.normal(size=(4, 3))
        p, q = geometry.closest_points_of_segments(a0, a1, b0, b1)
        A, B = a0 + u[:, None] * (a1 - a0), b0 + u[:, None] * (b1 - b0)
        sampled = np.linalg.norm(A[:, None] - B[None], axis=2).min()
        assert sampled - 1e-2 <= np.linalg.norm(p - q) <= sampled + 1e-12
    # Parallel segments and a point.
    p, q = geometry.closest_points_of_segments([0, 0, 0], [1, 0, 0], [0.5, 1, 0], [2, 1, 0])
    assert np.linalg.norm(p - q) == pytest.approx(1.0)
    p, q = geometry.closest_points_of_segments([0, 0, 0], [0, 0, 0], [1, -1, 0], [1, 1, 0])
    np.testing.assert_allclose(q, [1, 0, 0])


def test_arm_positions_inverts_full_positions():
    kin, q0 = _setup()
    full = kin.full_positions(q0)
    assert len(full) > len(q0)
    np.testing.assert_array_equal(kin.arm_positions(full), q0)


def test_an_arm_not_yet_measured_reports_an_unknown_tip_not_the_default_posture():
    kin, q0 = _setup()
    ik = RcmDifferentialIK(kin, RcmIkParams(period_s=PERIOD_S))
    context = ik.CreateDefaultContext()
    ik.GetInputPort("robot_state").FixValue(context, np.full(14, np.nan))  # no status yet
    ik.ExecuteInitializationEvents(context)
    assert not ik.is_initialised(context)
    assert np.isnan(ik.GetOutputPort("tip_pose").Eval(context).GetAsMatrix4()[:3]).all()
    assert np.isnan(ik.GetOutputPort("trocar_state").Eval(context)).all()
    assert np.isnan(ik.GetOutputPort("rcm_error").Eval(context)).all()
    ik.GetInputPort("robot_state").FixValue(context, np.concatenate([q0, np.zeros(7)]))  # the first status
    X = ik.GetOutputPort("tip_pose").Eval(context)
    np.testing.assert_allclose(X.GetAsMatrix4(), kin.tip_pose(q0).GetAsMatrix4(), atol=1e-12)
