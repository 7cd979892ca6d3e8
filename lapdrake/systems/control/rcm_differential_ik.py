"""Differential inverse kinematics of one FR3 + instrument that keeps the shaft through its trocar."""


import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.solvers import (ClarabelSolver, MathematicalProgram, MathematicalProgramResult,
                             OsqpSolver, SolverOptions)
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from lapdrake import geometry
from lapdrake.systems.control.rcm_kinematics import RcmKinematics, RcmSnapshot

NUM_ARM_JOINTS = 7
MAX_PERIOD_S = 0.01  # The controller must run at 100 Hz or faster.

# The tip pose of an arm not yet measured nor commanded: unknown.
_UNKNOWN_POSE = RigidTransform(np.vstack([np.full((3, 4), np.nan), [0.0, 0.0, 0.0, 1.0]]))

# Status discrete-state slots.
_INITIALISED, _QP_FAILURES, _RESYNCS = range(3)


@dataclasses.dataclass
class RcmIkParams:
    """Scenario parameters of RcmDifferentialIK (plain dataclass for `yaml_load_typed`).

    period_s: update period (≤ 0.01 s, i.e. ≥ 100 Hz).
    solver: "osqp" or "clarabel".
    tip_gain_per_s, roll_gain_per_s: proportional gains turning the tip position and roll errors into
        the desired tip velocity and roll rate, then clipped to max_tip_speed_m_s / max_roll_rate_rad_s.
    rcm_gain_per_s: k_rcm; the RCM error decays as (1 − k_rcm·period_s) per update
        (k_rcm·period_s must be ≤ 1).
    roll_weight_m: the roll row of the task cost is scaled by this length, so 1 rad/s of roll-rate
        error costs like roll_weight_m m/s of tip-velocity error.
    posture_weight, posture_gain_per_s: regulariser pulling q toward the posture target with joint
        velocity posture_gain_per_s·(q_posture − q), projected onto the null space of the tip and RCM
        rows (so it never fights the task).
    damping_weight: weight of |v|² (rad²/s²) against the task cost (m²/s²); keeps the QP strictly
        convex and the joint speeds bounded near singularities.
    joint_margin_rad: commanded q stays within [q_min + margin, q_max − margin].
    velocity_limit_fraction: joint speeds are bounded by this fraction of the FR3 velocity limits.
    min_depth_m, max_depth_m: insertion depth kept within this range (targets are clamped, and the
        commanded depth is bounded in the QP). max_depth_m ≤ 0 means "the shaft length − 0.03 m".
    slowdown_tolerance_rad, resync_tolerance_rad: the kinematics is linearised at the commanded q
        (smooth, free of sensor noise and of the arm's tracking lag, and on the RCM), not at the
        measured q. When the measured q is available, its gap to the command (∞-norm) is watched:
        above slowdown_tolerance_rad the desired tip speed and roll rate are scaled down linearly, to
        zero at resync_tolerance_rad, so the command waits for a lagging arm without leaving the RCM;
        above resync_tolerance_rad (a stalled or blocked arm) the command is blended to the measured q —
        pulled onto the ball of that radius about it — before the step, so it cannot run away.
        Blends are counted in `resync_count`.
    q_nominal: posture target (7 joints); empty means the initial command.
    osqp_eps: OSQP absolute and relative tolerance.
    rcm_drift_compensation: the RCM rows are exact only to first order in the step: a step of joint
        velocity v moves the trocar offset by −J_rcm v dt + δ, with δ = O(|v|² dt²) from the curvature
        of the arm's motion (≈ 20 µm per 5 ms step at the joint speeds of a 110 mm/s tip motion in a
        wrist-heavy branch). With compensation on, each step observes the last step's δ (the offset
        it finds minus the linear prediction, kept in discrete state) and pre-cancels it in the
        equality's right-hand side, as δ changes slowly along a smooth motion. Reset after a resync.
    max_rcm_drift_m: bound on the compensated drift per step (a safety clip, not normally active).
    max_tip_accel_m_s2, max_roll_accel_rad_s2: bound on how fast the desired tip velocity and roll rate
        may change from the tip's velocity of the last step (J_task times its joint velocity); ≤ 0 is no
        bound. Why: a target that jumps (a policy's action steps at 10 Hz) asked for 0 → 130 mm/s in one
        5 ms step; the PD-tracked arm lags each joint differently in such a lurch, and its shaft left the
        trocar by 1–4 mm for ~50 ms, while the scripted surgeon's minimum-jerk motions (≤ 0.5 m/s²) stay
        within 0.06 mm.
    max_joint_accel_rad_s2: bound on how much each joint's commanded velocity may change per second
        (|v − v_last| ≤ a·period_s, inside the velocity and position bounds, which win where they
        conflict; near a position limit the speed is also held to what can brake to rest before it,
        √(2a·distance)); ≤ 0 is no bound. The FR3's published limit is 10 rad/s² per joint. Why: a target
        step (a policy's chunk switch) asked joint 5 for 0.07 → 1.75 rad/s in 35 ms (~50 rad/s²); the
        simulated arm's 12 N·m wrist lagged the command by 46 mrad and the shaft left the trocar by
        7 mm (the instant loop's 5 mm aborts); a real FR3 rejects or rate-limits such a command. A QP
        made infeasible by the bound is solved again without it.
    instrument_clearance_m, clearance_gain_per_s: with `other_tip_pose` connected, the distance between
        the two instruments' distal axes (from clearance_distal_m beyond each tip to clearance_shaft_m up
        each shaft) may shrink at most at clearance_gain_per_s × (distance − instrument_clearance_m), and
        not at all below it (a velocity damper on this arm's own motion: it never pushes the arm away, so
        a still arm is never moved by the other). ≤ 0 is off. Why: the policy brought its dissector
        into the grasper (axes 0.2 mm apart); the 20–30 N between the jaws pushed the grasper's shaft
        1.8 mm off its trocar. The scripted surgeon keeps the axes ≥ 15 mm apart.
    """

    period_s: float = 0.005
    solver: str = "osqp"
    tip_gain_per_s: float = 20.0
    roll_gain_per_s: float = 20.0
    max_tip_speed_m_s: float = 0.15
    max_roll_rate_rad_s: float = 2.0
    rcm_gain_per_s: float = 100.0
    roll_weight_m: float = 0.1
    posture_weight: float = 1e-3
    posture_gain_per_s: float = 1.0
    damping_weight: float = 1e-4
    joint_margin_rad: float = 0.05
    velocity_limit_fraction: float = 0.5
    min_depth_m: float = 0.02
    max_depth_m: float = 0.0
    slowdown_tolerance_rad: float = 0.03
    resync_tolerance_rad: float = 0.1
    q_nominal: list[float] = dataclasses.field(default_factory=list)
    osqp_eps: float = 1e-6
    rcm_drift_compensation: bool = True
    max_rcm_drift_m: float = 2e-4
    max_tip_accel_m_s2: float = 0.0
    max_roll_accel_rad_s2: float = 0.0
    max_joint_accel_rad_s2: float = 0.0
    instrument_clearance_m: float = 0.0
    clearance_gain_per_s: float = 10.0
    clearance_distal_m: float = 0.006
    clearance_shaft_m: float = 0.06


@dataclasses.dataclass(frozen=True)
class TipTarget:
    """What one update tracks: the tip position p_WE (on a shaft line through the trocar) and roll."""

    p_WE: np.ndarray
    roll: float


class RcmDifferentialIK(LeafSystem):
    """
    .. pydrake_system::

        name: RcmDifferentialIK
        input_ports:
        - robot_state
        - trocar_target
        - tip_pose_target
        - other_tip_pose
        output_ports:
        - position_command
        - rcm_error
        - tip_pose
        - trocar_state
        - inverse_condition

    Joint-position commands for one arm that move the instrument tip toward a target while the shaft
    stays through the trocar point p_WT (the remote centre of motion), at 1 / params.period_s Hz.

    Inputs: ``robot_state`` BasicVector(14), measured q then v of the 7 arm joints (optional; unconnected
    means "no robot" — the controller then runs on its own command; non-finite, once the command has
    started, means the arm's state is unknown — a hardware status stream gone unhealthy, while the
    station holds the arm at its last command — and the command holds too, at rest, so that it has not
    run away from the held arm when the state comes back); ``trocar_target``
    BasicVector(4), (roll, depression, heading, depth) about p_WT; ``tip_pose_target``
    AbstractValue[RigidTransform], X_WE; ``other_tip_pose`` AbstractValue[RigidTransform], the other
    arm's measured X_WE, which the instrument clearance row keeps this instrument away from (optional;
    unconnected or non-finite: no clearance row). The controller tracks ``trocar_target`` when it is connected,
    otherwise ``tip_pose_target``, otherwise holds the tip. Only the tip position and the roll of a target
    are tracked: with the shaft through the trocar, the tip position fixes the shaft direction.

    Outputs: ``position_command`` BasicVector(7), the commanded q (discrete state); ``rcm_error``
    BasicVector(1), metres; ``tip_pose`` AbstractValue[RigidTransform], X_WE; ``trocar_state``
    BasicVector(4), (roll, depression, heading, depth); ``inverse_condition`` BasicVector(1)
    (RcmKinematics.inverse_condition). The last four come from the measured q (from the command where
    there is no robot); they are NaN while a connected arm has been neither measured nor initialised.

    Each update solves one QP in the joint velocity v (7), built once and updated in place:

        min |W (J_task v − V_des)|² + w_post |P_N (v − v_post)|² + w_damp |v|²
        s.t. R_perp J_S v = R_perp (k_rcm e_W + δ̂/dt)    (2 rows: RCM, existing error decays)
             d_min ≤ depth + dt s·J_E v ≤ d_max            (insertion depth)
             q_min + m ≤ q + v dt ≤ q_max − m, |v| ≤ f v_max
             |v − v_last| ≤ a_max dt                          (joint acceleration, when bounded)
             n·J_C v ≥ min(−k_c (d − d_c), 0)                  (instrument clearance, when connected)

    J_task = [tip translation; trocar-coordinate roll rate], V_des = gains × error clipped to the speed
    limits, J_S the Jacobian of the instrument point currently nearest the trocar, e_W = p_WT − p_WS,
    P_N the projector onto the null space of [J_task; R_perp J_S], v_post = k_post (q_posture − q),
    δ̂ the last step's observed non-linear drift of e_W (RcmIkParams.rcm_drift_compensation), d the
    distance between the two instruments' distal axes, C this instrument's point closest to the other's,
    n the unit vector from the other's closest point to C (RcmIkParams.instrument_clearance_m).
    Where a bound is already violated, that bound is relaxed to allow v = 0. If the QP fails the arm holds
    (v = 0) and the failure is counted. Then q_cmd ← q_cmd + v dt.
    """

    def __init__(self, kinematics: RcmKinematics, params: RcmIkParams | None = None):
        LeafSystem.__init__(self)
        params = params or RcmIkParams()
        if not 0.0 < params.period_s <= MAX_PERIOD_S:
            raise ValueError(f"RcmDifferentialIK period_s {params.period_s} s: must be in (0, {MAX_PERIOD_S}] "
                             "(the controller runs at 100 Hz or faster)")
        if params.rcm_gain_per_s * params.period_s > 1.0:
            raise ValueError("rcm_gain_per_s × period_s must be ≤ 1 (a larger step overshoots the trocar)")
        if params.solver not in ("osqp", "clarabel"):
            raise ValueError(f"RcmIkParams.solver {params.solver!r}: expected 'osqp' or 'clarabel'")
        if params.q_nominal and len(params.q_nominal) != NUM_ARM_JOINTS:
            raise ValueError("RcmIkParams.q_nominal needs 7 joint positions (or none)")
        self._kin = kinematics
        self._params = params
        self._dt = params.period_s
        self._q_lo = kinematics.q_min + params.joint_margin_rad
        self._q_hi = kinematics.q_max - params.joint_margin_rad
        self._v_max = params.velocity_limit_fraction * kinematics.v_max
        self._min_depth = params.min_depth_m
        self._max_depth = (params.max_depth_m if params.max_depth_m > 0
                           else kinematics.geometry.shaft_length_m - 0.03)
        # The task weights W = diag(w): J_task.T @ W as a column scaling by w.
        self._w = np.array([1.0, 1.0, 1.0, params.roll_weight_m ** 2])
        self._damping = params.damping_weight * np.eye(NUM_ARM_JOINTS)
        self._neg_v_max = -self._v_max
        # The depth row's bounds, rewritten in place each tick (UpdateCoefficients copies them).
        self._depth_lo, self._depth_hi = np.zeros(1), np.zeros(1)

        self._robot_state = self.DeclareVectorInputPort("robot_state", 2 * NUM_ARM_JOINTS)
        self._trocar_target = self.DeclareVectorInputPort("trocar_target", 4)
        self._tip_pose_target = self.DeclareAbstractInputPort(
            "tip_pose_target", AbstractValue.Make(RigidTransform()))
        self._other_tip_pose = self.DeclareAbstractInputPort(
            "other_tip_pose", AbstractValue.Make(RigidTransform()))

        q_default = np.asarray(params.q_nominal, float) if params.q_nominal else np.zeros(NUM_ARM_JOINTS)
        self._q_cmd_index = self.DeclareDiscreteState(q_default)
        self._posture_index = self.DeclareDiscreteState(q_default)
        self._status_index = self.DeclareDiscreteState(3)
        # The trocar offset e_W predicted (to first order) for the current command; NaN: unknown.
        self._e_predicted_index = self.DeclareDiscreteState(np.full(3, np.nan))
        # The last step's joint velocity (the QP's warm start).
        self._v_last_index = self.DeclareDiscreteState(NUM_ARM_JOINTS)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt, 0.0, self._update)

        xd = {self.xd_ticket()}
        measured = {self.xd_ticket(), self._robot_state.ticket()}
        self.DeclareVectorOutputPort("position_command", NUM_ARM_JOINTS, self._calc_position_command,
                                     prerequisites_of_calc=xd)
        self.DeclareVectorOutputPort("rcm_error", 1, self._calc_rcm_error, prerequisites_of_calc=measured)
        self.DeclareAbstractOutputPort("tip_pose", lambda: AbstractValue.Make(RigidTransform()),
                                       self._calc_tip_pose, prerequisites_of_calc=measured)
        self.DeclareVectorOutputPort("trocar_state", 4, self._calc_trocar_state,
                                     prerequisites_of_calc=measured)
        self.DeclareVectorOutputPort("inverse_condition", 1, self._calc_inverse_condition,
                                     prerequisites_of_calc=measured)
        self._build_qp()

    # ---------------------------------------------------------------- the QP (built once)
    def _build_qp(self):
        n = NUM_ARM_JOINTS
        prog = MathematicalProgram()
        self._v = prog.NewContinuousVariables(n, "v")
        self._cost = prog.AddQuadraticCost(np.eye(n), np.zeros(n), self._v, is_convex=True)
        self._rcm = prog.AddLinearEqualityConstraint(np.zeros((2, n)), np.zeros(2), self._v)
        self._depth = prog.AddLinearConstraint(np.zeros((1, n)), [-1.0], [1.0], self._v)
        self._bounds = prog.AddBoundingBoxConstraint(-self._v_max, self._v_max, self._v)
        # The clearance row exists only where it is asked for: off, the QP is the one without it.
        self._clearance = (prog.AddLinearConstraint(np.zeros((1, n)), [-np.inf], [np.inf], self._v)
                           if self._params.instrument_clearance_m > 0.0 else None)
        self._prog = prog
        # solve_qp reads the solution as the whole decision vector: v must be all of it, in order.
        assert list(prog.FindDecisionVariableIndices(self._v)) == list(range(n)) == list(range(prog.num_vars()))
        self._options = SolverOptions()
        if self._params.solver == "osqp":
            self._solver = OsqpSolver()
            for key in ("eps_abs", "eps_rel"):
                self._options.SetOption(OsqpSolver.id(), key, self._params.osqp_eps)
        else:
            self._solver = ClarabelSolver()
        self._result = MathematicalProgramResult()  # Scratch, overwritten by every solve.

    @property
    def solver(self):
        return self._solver

    @property
    def program(self) -> MathematicalProgram:
        return self._prog

    @property
    def kinematics(self) -> RcmKinematics:
        return self._kin

    @property
    def params(self) -> RcmIkParams:
        return self._params

    def update_qp(self, snap: RcmSnapshot, target: TipTarget, q_posture: np.ndarray,
                  drift_W: np.ndarray | None = None, speed_scale: float = 1.0,
                  v_last: np.ndarray | None = None, X_WE_other: RigidTransform | None = None) -> None:
        """Writes the QP coefficients for one step at the linearisation `snap` (in place).

        drift_W: the expected non-linear change of the trocar offset e_W over this step, cancelled by
        the RCM rows (see RcmIkParams.rcm_drift_compensation); None for none.
        speed_scale: factor (0 … 1) on the desired tip velocity and roll rate.
        v_last: the last step's joint velocity, from which the acceleration bounds are measured.
        X_WE_other: the other arm's tip pose, for the instrument clearance row; None for no row.
        """
        p, dt = self._params, self._dt
        n = NUM_ARM_JOINTS
        q = snap.q
        # Desired tip velocity and roll rate.
        # Scalar arithmetic where it is scalars: this runs every control tick of both arms.
        v_tip = p.tip_gain_per_s * (target.p_WE - snap.X_WE.translation())
        speed = math.sqrt(float(v_tip @ v_tip))
        if speed > p.max_tip_speed_m_s:
            v_tip *= p.max_tip_speed_m_s / speed
        droll = (target.roll - snap.coords.roll + math.pi) % (2 * math.pi) - math.pi  # geometry.wrap_angle
        roll_rate = min(max(p.roll_gain_per_s * droll, -p.max_roll_rate_rad_s), p.max_roll_rate_rad_s)
        V_des = speed_scale * np.array([*v_tip.tolist(), roll_rate])

        J_task = snap.J_task
        if v_last is not None and (p.max_tip_accel_m_s2 > 0.0 or p.max_roll_accel_rad_s2 > 0.0):
            V_des = self._acceleration_bounded(V_des, J_task @ v_last)
        J_rcm = snap.J_rcm
        # Null-space projector of the task and RCM rows (1-D for 7 joints and 6 rows).
        _, sigma, Vt = np.linalg.svd(np.vstack([J_task, J_rcm]))
        rank = int(np.count_nonzero(sigma > 1e-6 * max(sigma[0], 1e-12)))
        N = Vt[rank:].T
        wP_null = p.posture_weight * (N @ N.T)   # once for H and g (`w * P @ v` is `(w * P) @ v`)
        v_post = p.posture_gain_per_s * (q_posture - q)
        JtW = J_task.T * self._w
        H = JtW @ J_task + wP_null + self._damping
        g = -(JtW @ V_des + wP_null @ v_post)
        self._cost.evaluator().UpdateCoefficients(2.0 * H, 2.0 * g, 0.0, True)

        rcm_rate = p.rcm_gain_per_s * snap.e_W
        if drift_W is not None:
            rcm_rate = rcm_rate + drift_W / dt
        self._rcm.evaluator().UpdateCoefficients(J_rcm, snap.R_perp @ rcm_rate)

        depth = snap.coords.depth
        self._depth_lo[0] = min((self._min_depth - depth) / dt, 0.0)
        self._depth_hi[0] = max((self._max_depth - depth) / dt, 0.0)
        self._depth.evaluator().UpdateCoefficients((snap.s_W @ snap.Jv_WE).reshape(1, n),
                                                    self._depth_lo, self._depth_hi)

        lo, hi = self._velocity_box(q)
        if v_last is not None and p.max_joint_accel_rad_s2 > 0.0:
            a = p.max_joint_accel_rad_s2
            step = a * dt
            # Near a position limit, only the speed the bound can still brake to rest before it: a joint
            # the limit stopped in one step left the others to jump (the RCM rows) beyond their band.
            lo = np.maximum(lo, -np.sqrt(2.0 * a * np.maximum(q - self._q_lo, 0.0)))
            hi = np.minimum(hi, np.sqrt(2.0 * a * np.maximum(self._q_hi - q, 0.0)))
            lo_a, hi_a = np.maximum(lo, v_last - step), np.minimum(hi, v_last + step)
            # Where the acceleration band misses the position and velocity bounds, those win.
            conflict = lo_a > hi_a
            lo, hi = np.where(conflict, lo, lo_a), np.where(conflict, hi, hi_a)
        self._bounds.evaluator().set_bounds(lo, hi)
        if self._clearance is not None:
            self._update_clearance(snap, X_WE_other)

    def _velocity_box(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The joint velocity bounds at q from the velocity and position limits (a limit already passed
        is relaxed to allow v = 0), without the acceleration band."""
        dt = self._dt
        lo = np.maximum(self._neg_v_max, np.minimum((self._q_lo - q) / dt, 0.0))
        hi = np.minimum(self._v_max, np.maximum((self._q_hi - q) / dt, 0.0))
        return lo, hi

    def instrument_axis(self, X_WE: RigidTransform) -> tuple[np.ndarray, np.ndarray]:
        """The distal axis segment of an instrument at tip pose X_WE (E's z points distally)."""
        p, z = X_WE.translation(), X_WE.rotation().col(2)
        return p + self._params.clearance_distal_m * z, p - self._params.clearance_shaft_m * z

    def _update_clearance(self, snap: RcmSnapshot, X_WE_other: RigidTransform | None) -> None:
        p = self._params
        evaluator = self._clearance.evaluator()
        if X_WE_other is not None:
            c_self, c_other = geometry.closest_points_of_segments(
                *self.instrument_axis(snap.X_WE), *self.instrument_axis(X_WE_other))
            gap = c_self - c_other
            distance = math.sqrt(float(gap @ gap))
            # Beyond the distance the damper could ever bind at (the arm's top speed), the row is inert.
            if 1e-9 < distance < p.instrument_clearance_m + p.max_tip_speed_m_s / p.clearance_gain_per_s:
                J_C = snap.Jv_WE - geometry.skew(c_self - snap.X_WE.translation()) @ snap.Jw_WE
                lower = min(-p.clearance_gain_per_s * (distance - p.instrument_clearance_m), 0.0)
                evaluator.UpdateCoefficients(((gap / distance) @ J_C).reshape(1, -1), [lower], [np.inf])
                return
        if np.isfinite(evaluator.lower_bound()[0]):  # active last tick: made inert (once, not every tick)
            evaluator.UpdateCoefficients(np.zeros((1, NUM_ARM_JOINTS)), [-np.inf], [np.inf])

    def _acceleration_bounded(self, V_des: np.ndarray, V_last: np.ndarray) -> np.ndarray:
        """V_des moved toward from V_last by at most the acceleration bounds over one step."""
        p, dt = self._params, self._dt
        V = V_des.copy()
        if p.max_tip_accel_m_s2 > 0.0:
            change = V_des[:3] - V_last[:3]
            norm = math.sqrt(float(change @ change))
            limit = p.max_tip_accel_m_s2 * dt
            if norm > limit:
                V[:3] = V_last[:3] + change * (limit / norm)
        if p.max_roll_accel_rad_s2 > 0.0:
            limit = p.max_roll_accel_rad_s2 * dt
            V[3] = V_last[3] + min(max(V_des[3] - V_last[3], -limit), limit)
        return V

    def solve_qp(self, v_guess: np.ndarray | None = None) -> np.ndarray | None:
        """Solves the QP as last written; the joint velocity, or None if the solver failed."""
        self._solver.Solve(self._prog, v_guess, self._options, self._result)
        if not self._result.is_success():
            return None
        v = self._result.get_x_val()  # = GetSolution(self._v): v is the program's only variable, in order
        if not np.isfinite(v).all():
            return None
        return v

    def step(self, q_cmd: np.ndarray, target: TipTarget | None, q_posture: np.ndarray,
             e_predicted_W: np.ndarray | None = None, speed_scale: float = 1.0,
             v_guess: np.ndarray | None = None, X_WE_other: RigidTransform | None = None):
        """One controller step from the linearisation point q_cmd.

        e_predicted_W: the trocar offset that the last step's linearisation predicted for q_cmd (None
        or NaN: unknown); the difference from the actual offset is the drift to pre-cancel.
        v_guess: the last step's joint velocity: the solver's starting point, and what the acceleration
            bounds are measured from.
        Returns (new q_cmd, QP succeeded, the linear prediction of the trocar offset at the new q_cmd).
        """
        snap = self._kin.snapshot(q_cmd)
        if target is None:
            target = TipTarget(snap.X_WE.translation(), snap.coords.roll)
        drift_W = None
        if (self._params.rcm_drift_compensation and e_predicted_W is not None
                and np.isfinite(e_predicted_W).all()):
            drift_W = snap.e_W - e_predicted_W
            drift_W -= (drift_W @ snap.s_W) * snap.s_W
            norm = math.sqrt(drift_W.dot(drift_W))  # np.linalg.norm's arithmetic, without its checks
            if norm > self._params.max_rcm_drift_m:
                drift_W *= self._params.max_rcm_drift_m / norm
        self.update_qp(snap, target, q_posture, drift_W, speed_scale, v_guess, X_WE_other)
        v = self.solve_qp(v_guess)
        if v is None and v_guess is not None and self._params.max_joint_accel_rad_s2 > 0.0:
            self._bounds.evaluator().set_bounds(*self._velocity_box(snap.q))  # infeasible within the band
            v = self.solve_qp(v_guess)
        if v is None:
            return np.array(q_cmd, float), False, snap.e_W.copy()
        e_linear_W = snap.e_W - self._dt * snap.R_perp.T @ (snap.J_rcm @ v)
        return q_cmd + v * self._dt, True, e_linear_W

    # ---------------------------------------------------------------- targets and measurements
    def _clamped(self, p_WE: np.ndarray, roll: float) -> TipTarget:
        """The target with its depth (distance from the trocar) within [min_depth, max_depth]."""
        r = p_WE - self._kin.p_WT
        depth = math.sqrt(r.dot(r))  # np.linalg.norm's arithmetic, without its checks
        if depth < 1e-9:
            return TipTarget(p_WE, roll)  # Direction undefined; the QP's depth bound takes over.
        clamped = min(max(depth, self._min_depth), self._max_depth)
        return TipTarget(self._kin.p_WT + r * (clamped / depth), roll)

    def target(self, context) -> TipTarget | None:
        """The tip target of this tick (trocar_target wins over tip_pose_target), or None to hold."""
        if self._trocar_target.HasValue(context):
            x = self._trocar_target.Eval(context)
            if np.isfinite(x).all():
                roll, depression, heading, depth = x.tolist()
                return self._clamped(
                    geometry.tip_position_from_trocar(self._kin.p_WT, depression, heading, depth), roll)
            return None
        if self._tip_pose_target.HasValue(context):
            X_WE = self._tip_pose_target.Eval(context)
            p_WE = X_WE.translation()
            if not np.isfinite(p_WE).all():
                return None
            roll, _, _ = geometry.trocar_from_rotation(X_WE.rotation())
            return self._clamped(np.array(p_WE), roll)
        return None

    def _other_pose(self, context) -> RigidTransform | None:
        if self._clearance is None or not self._other_tip_pose.HasValue(context):
            return None
        X = self._other_tip_pose.Eval(context)
        return X if np.isfinite(X.GetAsMatrix4()).all() else None

    def _measured_q(self, context) -> np.ndarray | None:
        if not self._robot_state.HasValue(context):
            return None
        q = self._robot_state.Eval(context)[:NUM_ARM_JOINTS]
        return np.array(q) if np.isfinite(q).all() else None

    def _reported_q(self, context) -> np.ndarray | None:
        """The measured q, else the command once there is one; None before either (a hardware arm
        before its first status): the outputs are then NaN, not those of the default posture, which
        the chunk executor would take for the tip's start and the IK then drive to."""
        q = self._measured_q(context)
        if q is not None:
            return q
        if self._robot_state.HasValue(context) and not self.is_initialised(context):
            return None
        return context.get_discrete_state(self._q_cmd_index).get_value()

    # ---------------------------------------------------------------- state
    def set_initial_command(self, context, q0) -> None:
        """Starts the command (and, unless params.q_nominal is set, the posture target) at q0."""
        q0 = np.asarray(q0, float).reshape(NUM_ARM_JOINTS)
        context.get_mutable_discrete_state(self._q_cmd_index).set_value(q0)
        if not self._params.q_nominal:
            context.get_mutable_discrete_state(self._posture_index).set_value(q0)
        context.get_mutable_discrete_state(self._e_predicted_index).set_value(np.full(3, np.nan))
        context.get_mutable_discrete_state(self._v_last_index).set_value(np.zeros(NUM_ARM_JOINTS))
        status = context.get_mutable_discrete_state(self._status_index)
        status.SetAtIndex(_INITIALISED, 1.0)

    def qp_failure_count(self, context) -> int:
        return int(context.get_discrete_state(self._status_index).GetAtIndex(_QP_FAILURES))

    def resync_count(self, context) -> int:
        return int(context.get_discrete_state(self._status_index).GetAtIndex(_RESYNCS))

    def is_initialised(self, context) -> bool:
        return bool(context.get_discrete_state(self._status_index).GetAtIndex(_INITIALISED))

    def _try_initialise(self, context, discrete_state, status=None) -> bool:
        if status is None:
            status = discrete_state.get_mutable_vector(self._status_index)
        if status.GetAtIndex(_INITIALISED):
            return True
        q = self._measured_q(context)
        if q is None:
            return False
        discrete_state.get_mutable_vector(self._q_cmd_index).set_value(q)
        if not self._params.q_nominal:
            discrete_state.get_mutable_vector(self._posture_index).set_value(q)
        status.SetAtIndex(_INITIALISED, 1.0)
        return True

    def _initialize(self, context, discrete_state):
        self._try_initialise(context, discrete_state)
        return EventStatus.Succeeded()

    def _update(self, context, discrete_state):
        status = discrete_state.get_mutable_vector(self._status_index)
        if not self._try_initialise(context, discrete_state, status):
            return EventStatus.DidNothing()  # No command and no measurement yet: nothing to hold.
        # discrete_state arrives holding the current state (plus any initialisation just above).
        q_cmd = np.array(discrete_state.get_vector(self._q_cmd_index).get_value())
        q_meas = self._measured_q(context)
        if q_meas is None and self._robot_state.HasValue(context):
            # The arm's state is unknown (its stream is unhealthy; the station holds the arm): the
            # command holds with it. Integrating on would lead the held arm by up to the whole motion of
            # the hold, which the resync then pulls back along a joint-space line, off the trocar.
            discrete_state.get_mutable_vector(self._v_last_index).set_value(np.zeros(NUM_ARM_JOINTS))
            return EventStatus.Succeeded()
        e_predicted = np.array(discrete_state.get_vector(self._e_predicted_index).get_value())
        speed_scale = 1.0
        if q_meas is not None:
            p = self._params
            lead = q_cmd - q_meas
            gap = float(np.abs(lead).max())
            if gap > p.resync_tolerance_rad:
                q_cmd = q_meas + lead * (p.resync_tolerance_rad / gap)
                status.SetAtIndex(_RESYNCS, status.GetAtIndex(_RESYNCS) + 1)
                e_predicted[:] = np.nan  # The command jumped: the last prediction says nothing.
            span = max(p.resync_tolerance_rad - p.slowdown_tolerance_rad, 1e-9)
            speed_scale = min(max((p.resync_tolerance_rad - gap) / span, 0.0), 1.0)  # np.clip of a float
        q_posture = np.array(discrete_state.get_vector(self._posture_index).get_value())
        v_last = np.array(discrete_state.get_vector(self._v_last_index).get_value())
        q_next, ok, e_next = self.step(q_cmd, self.target(context), q_posture, e_predicted, speed_scale,
                                       v_last, self._other_pose(context))
        discrete_state.get_mutable_vector(self._v_last_index).set_value((q_next - q_cmd) / self._dt)
        if not ok:
            status.SetAtIndex(_QP_FAILURES, status.GetAtIndex(_QP_FAILURES) + 1)
        discrete_state.get_mutable_vector(self._q_cmd_index).set_value(q_next)
        discrete_state.get_mutable_vector(self._e_predicted_index).set_value(e_next)
        return EventStatus.Succeeded()

    # ---------------------------------------------------------------- outputs
    def _calc_position_command(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._q_cmd_index).get_value())

    def _calc_rcm_error(self, context, output: BasicVector):
        q = self._measured_q(context)  # once: _reported_q would evaluate and check the input again
        if q is None:
            if not self.is_initialised(context):
                # Nothing measured and nothing commanded yet (a hardware arm before its first status, a
                # replay of hand-held demonstrations): unknown, not the error of a default posture. The
                # governor holds on NaN; it would latch an abort on the default posture's error.
                output.SetAtIndex(0, np.nan)
                return
            q = context.get_discrete_state(self._q_cmd_index).get_value()
        output.SetAtIndex(0, self._kin.rcm_error(q))

    def _calc_tip_pose(self, context, output):
        q = self._reported_q(context)
        output.set_value(_UNKNOWN_POSE if q is None else self._kin.tip_pose(q))

    def _calc_trocar_state(self, context, output: BasicVector):
        q = self._reported_q(context)
        output.SetFromVector(np.full(4, np.nan) if q is None else self._kin.trocar_coordinates(q).as_array())

    def _calc_inverse_condition(self, context, output: BasicVector):
        q = self._reported_q(context)
        output.SetAtIndex(0, np.nan if q is None else self._kin.inverse_condition(q))
