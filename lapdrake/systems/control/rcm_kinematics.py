"""Kinematics of one FR3 arm and its instrument about a trocar point (the remote centre of motion).

`RcmKinematics` wraps a *control plant*: a finalized MultibodyPlant that holds just this arm and its
instrument (built with `add_arm_with_instrument` at the arm's base pose), with positions = 7 arm joints
+ 2 jaw joints. Only the 7 arm joints are controlled; the jaws are held at zero here (they do not move
the tip frame E). All quantities are in the world frame W of the station:

- E, the tip frame: origin between the jaws, z along the shaft into the body (geometry.py). The shaft
  is the z axis of the `instrument_body` frame, i.e. the line through p_WE along s_W = R_WE.col(2).
- S, the shaft point nearest the trocar point p_WT: p_WS = p_WE + ((p_WT − p_WE)·s_W) s_W.
- The RCM error is |p_WT − p_WS| (geometry.rcm_error), and its vector e_W = p_WT − p_WS ⟂ s_W.

Jacobians are with respect to the 7 arm joint velocities (v = q̇ for revolute joints).

`solve_initial_configuration` is the build-time inverse kinematics that puts the instrument at a given
trocar-coordinate pose; it raises `UnreachableTrocarError` when no seed converges.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.solvers import Solve

from lapdrake import geometry
from lapdrake.geometry import TrocarCoordinates
from lapdrake.modeling.rig import ArmHandles, add_arm_with_instrument

# A comfortable FR3 posture for an instrument pointing down and away from the base (flange z tilted
# forward-down); used as the IK seed and the posture regulariser's default target.
DEFAULT_Q_NOMINAL = np.array([0.0, 0.3, 0.0, -1.9, 0.0, 2.6, 0.785])

# Length that turns roll (rad) into metres where roll and tip translation share one norm: a roll of
# 1 rad weighs like a 0.1 m tip displacement (the nominal insertion depth).
ROLL_REFERENCE_LENGTH_M = 0.1


class UnreachableTrocarError(ValueError):
    """No joint configuration of the named arm places its instrument at the requested trocar pose."""


@dataclasses.dataclass(frozen=True)
class RcmSnapshot:
    """Everything the RCM controller needs at one arm configuration q (7), all in W.

    X_WE: tip pose. s_W: unit shaft direction (= R_WE z). p_WS: shaft point nearest p_WT.
    e_W: p_WT − p_WS (⟂ s_W; its norm is the RCM error). coords: trocar coordinates of X_WE (depth is
    signed, measured along the shaft from the trocar's projection to the tip).
    Jw_WE (3×7): angular velocity of E. Jv_WE (3×7): translational velocity of E's origin.
    Jv_WS (3×7): translational velocity of the instrument-fixed point coincident with S.
    J_roll (1×7): time derivative of the trocar-coordinate roll (exact, not just ω·s).
    """

    q: np.ndarray
    X_WE: RigidTransform
    s_W: np.ndarray
    p_WS: np.ndarray
    e_W: np.ndarray
    coords: TrocarCoordinates
    Jw_WE: np.ndarray
    Jv_WE: np.ndarray
    Jv_WS: np.ndarray
    J_roll: np.ndarray

    @property
    def rcm_error(self) -> float:
        return float(np.linalg.norm(self.e_W))

    @functools.cached_property
    def J_task(self) -> np.ndarray:
        """4×7: [tip translational velocity (m/s); roll rate (rad/s)]. (Computed once per snapshot, like
        R_perp and J_rcm; read-only.)"""
        return _read_only(np.vstack([self.Jv_WE, self.J_roll]))

    @functools.cached_property
    def R_perp(self) -> np.ndarray:
        """2×3: rows span the plane ⟂ to the shaft (E's x and y axes in W)."""
        R = self.X_WE.rotation().matrix()
        return _read_only(np.ascontiguousarray(R[:, :2].T))

    @functools.cached_property
    def J_rcm(self) -> np.ndarray:
        """2×7: velocity of the shaft point at the trocar, ⟂ to the shaft. Zero rows keep the RCM.

        d/dt e_W = −P_s v_S + (terms along s_W), so these rows also give the rate of the RCM error
        vector to first order: R_perp ė = −J_rcm v.
        """
        return _read_only(self.R_perp @ self.Jv_WS)


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


def _same_q(a: np.ndarray, b: np.ndarray) -> bool:
    """np.array_equal for the cache's 1-D float arrays, without its argument handling (it runs for
    every cached query, several per control tick)."""
    return a.shape == b.shape and bool((a == b).all())


_CONTROL_PLANTS: dict = {}


def control_plant(name: str, X_WB: RigidTransform, instrument: str) -> tuple[MultibodyPlant, ArmHandles]:
    """The finalized control plant of one arm + instrument welded at X_WB, and its handles: built once per
    process for each (name, X_WB to the last bit, instrument) and shared, read-only, by the RcmKinematics
    of every diagram built from them (each holds its own Context of it). Parsing the arm and instrument
    models and finalizing is ~0.1 s per arm, paid by every episode's build_diagram before this cache (a
    Ray worker builds one diagram per protocol episode); a finalized plant is not changed by its users,
    whose state lives in their own Contexts."""
    key = (name, X_WB.GetAsMatrix34().tobytes(), instrument)
    if key not in _CONTROL_PLANTS:
        plant = MultibodyPlant(0.0)
        handles = add_arm_with_instrument(plant, name, X_WB, instrument)
        plant.Finalize()
        _CONTROL_PLANTS[key] = (plant, handles)
    return _CONTROL_PLANTS[key]


class RcmKinematics:
    """Kinematics of one arm + instrument about the trocar point p_WT (see module docstring).

    Holds its own scratch context of the control plant and caches the last evaluated configuration,
    so repeated queries at the same q (pose, Jacobians, error) cost one kinematics pass. Snapshot
    arrays are shared with the cache: treat them as read-only.
    """

    def __init__(self, plant: MultibodyPlant, handles: ArmHandles, p_WT):
        if not plant.is_finalized():
            raise ValueError("RcmKinematics needs a finalized control plant")
        self.plant = plant
        self.handles = handles
        self.name = handles.name
        self.p_WT = np.asarray(p_WT, float).reshape(3).copy()
        self.geometry = handles.geometry
        self._context = plant.CreateDefaultContext()
        self._q_index = handles.arm_position_indices(plant)
        self._v_index = handles.arm_velocity_indices(plant)
        self._q_full = plant.GetPositions(self._context).copy()
        self._q_full[handles.jaw_position_indices(plant)] = 0.0
        self.q_min = plant.GetPositionLowerLimits()[self._q_index].copy()
        self.q_max = plant.GetPositionUpperLimits()[self._q_index].copy()
        self.v_max = plant.GetVelocityUpperLimits()[self._v_index].copy()
        self._tip_frame = handles.tip_frame
        self._world = plant.world_frame()
        # The two most recent snapshots: a controller alternates between its command and the
        # measurement, so two entries keep both warm.
        self._cache: list[RcmSnapshot] = []
        # Poses alone ([q, X_WE, coords or None]) for the last two q that only a pose was asked of: the
        # controller's outputs at the measured q (RCM error, tip pose, trocar state) need no Jacobian.
        self._pose_cache: list[list] = []

    @staticmethod
    def build(name: str, X_WB: RigidTransform, instrument: str, p_WT) -> "RcmKinematics":
        """The kinematics of the control plant (one arm + instrument welded at X_WB) about p_WT; a new
        RcmKinematics (its own scratch context and caches) on the process's one control plant of those
        arguments (`control_plant`)."""
        return RcmKinematics(*control_plant(name, X_WB, instrument), p_WT)

    @property
    def num_joints(self) -> int:
        return len(self._q_index)

    def full_positions(self, q7) -> np.ndarray:
        """Control-plant positions (9) for arm joints q7, jaws at zero."""
        q = self._q_full.copy()
        q[self._q_index] = q7
        return q

    def arm_positions(self, q) -> np.ndarray:
        """Arm joints q7 of control-plant positions q (9): the inverse of full_positions."""
        return np.asarray(q)[self._q_index]

    def snapshot(self, q7) -> RcmSnapshot:
        """Pose, trocar quantities and Jacobians at q7 (cached for the last two q7)."""
        q7 = np.asarray(q7, float).reshape(-1)
        for cached in self._cache:
            if _same_q(cached.q, q7):
                return cached
        plant, context = self.plant, self._context
        plant.SetPositions(context, self.full_positions(q7))
        X_WE = self._tip_frame.CalcPoseInWorld(context)
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, self._tip_frame,
                                              np.zeros(3), self._world, self._world)
        Jw_WE = J[:3, self._v_index]
        Jv_WE = J[3:, self._v_index]
        p_WE = X_WE.translation()
        R_WE = X_WE.rotation()
        s_W = R_WE.col(2)
        along = float((self.p_WT - p_WE) @ s_W)
        p_WS = p_WE + along * s_W
        e_W = self.p_WT - p_WS
        # v_S = v_E + ω × p_ES for the instrument-fixed point at S.
        Jv_WS = Jv_WE - geometry.skew(p_WS - p_WE) @ Jw_WE
        # geometry.trocar_from_tip_pose without recomputing its depth (p_WE − p_WT)·s_W: that is −along,
        # bit for bit (negating both operands of a subtraction and of a rounded sum negates the result).
        coords = TrocarCoordinates(*geometry.trocar_from_rotation(R_WE), -along)
        # Roll ρ: ρ̇ = ω·s + sinθ ψ̇ (the reference axis h turns with the heading ψ; θ = depression),
        # with ṡ = ω × s and ψ = atan2(s_y, s_x).
        Js = -geometry.skew(s_W) @ Jw_WE
        rho_xy = s_W[0] ** 2 + s_W[1] ** 2
        J_heading = (s_W[0] * Js[1] - s_W[1] * Js[0]) / max(rho_xy, 1e-12)
        J_roll = (s_W @ Jw_WE + (-s_W[2]) * J_heading).reshape(1, -1)
        snap = RcmSnapshot(q=q7.copy(), X_WE=X_WE, s_W=s_W, p_WS=p_WS, e_W=e_W, coords=coords,
                           Jw_WE=Jw_WE, Jv_WE=Jv_WE, Jv_WS=Jv_WS, J_roll=J_roll)
        for value in (snap.q, s_W, p_WS, e_W, Jw_WE, Jv_WE, Jv_WS, J_roll):
            value.flags.writeable = False
        self._cache = [snap] + self._cache[:1]
        return snap

    def _pose_entry(self, q7) -> list:
        """[q, X_WE, coords or None] at q7: from a snapshot when one is cached, else one pose pass."""
        q7 = np.asarray(q7, float).reshape(-1)
        for cached in self._cache:
            if _same_q(cached.q, q7):
                return [cached.q, cached.X_WE, cached.coords]
        for entry in self._pose_cache:
            if _same_q(entry[0], q7):
                return entry
        self.plant.SetPositions(self._context, self.full_positions(q7))
        entry = [q7.copy(), self._tip_frame.CalcPoseInWorld(self._context), None]
        self._pose_cache = [entry] + self._pose_cache[:1]
        return entry

    def tip_pose(self, q7) -> RigidTransform:
        """X_WE."""
        return self._pose_entry(q7)[1]

    def rcm_error(self, q7) -> float:
        """Distance from p_WT to the shaft line, metres (geometry.rcm_error)."""
        X_WE = self._pose_entry(q7)[1]
        return geometry.rcm_error(self.p_WT, X_WE.translation(), X_WE.rotation().col(2))

    def trocar_coordinates(self, q7) -> TrocarCoordinates:
        """Roll, depression, heading, depth of the tip pose about p_WT."""
        entry = self._pose_entry(q7)
        if entry[2] is None:
            entry[2] = geometry.trocar_from_tip_pose(self.p_WT, entry[1])
        return entry[2]

    def tip_jacobian(self, q7) -> np.ndarray:
        """6×7 spatial velocity Jacobian of E in W: rows [ω_WE (3); v_WE (3)] (Drake's order)."""
        snap = self.snapshot(q7)
        return np.vstack([snap.Jw_WE, snap.Jv_WE])

    def rcm_point_jacobian(self, q7) -> np.ndarray:
        """3×7 translational Jacobian of the instrument point currently nearest the trocar."""
        return self.snapshot(q7).Jv_WS

    def task_jacobian(self, q7) -> np.ndarray:
        """4×7 [tip translation (m/s); trocar-coordinate roll rate (rad/s)]."""
        return self.snapshot(q7).J_task

    def inverse_condition(self, q7) -> float:
        """Inverse condition number (0 … 1) of the task the RCM controller solves.

        Defined as σ_min / σ_max of M = J_task' N, where J_task' is the 4-DoF task Jacobian [tip
        translation (m); roll × ROLL_REFERENCE_LENGTH_M (m)] and N (7×5) an orthonormal basis of the
        RCM-feasible joint motions (the null space of J_rcm). 1 is isotropic; values near 0 mean that
        some tip motion or roll needs very large joint speeds in this IK branch (an arm singularity, a
        wrist flip, or — inherent to the RCM — a tip at the trocar, depth → 0, which cannot move
        sideways). A joint-limit governor can refuse hand-over below a threshold.
        """
        snap = self.snapshot(q7)
        J_task = snap.J_task.copy()
        J_task[3] *= ROLL_REFERENCE_LENGTH_M
        _, _, Vt = np.linalg.svd(snap.J_rcm)
        N = Vt[2:].T
        sigma = np.linalg.svd(J_task @ N, compute_uv=False)
        return float(sigma[-1] / sigma[0]) if sigma[0] > 0 else 0.0


def solve_initial_configuration(kinematics: RcmKinematics, coords: TrocarCoordinates, q_nominal=None,
                                arm_name: str | None = None, *, margin_rad: float = 0.05,
                                tolerance_m: float = 1e-5, restarts: int = 8,
                                seed: int = 0) -> np.ndarray:
    """Build-time IK: arm joints q (7) that put the tip at `coords` about the trocar.

    The tip pose X_WE = geometry.tip_pose_from_trocar(p_WT, coords) is imposed as a position and an
    orientation constraint, so the shaft passes through the trocar; joint limits are tightened by
    `margin_rad`; the cost is |q − q_nominal|². Seeds: q_nominal, then `restarts` − 1 random
    perturbations of it. A solution is accepted when the tip position error and the RCM error are
    both within `tolerance_m` and the roll error within tolerance_m / ROLL_REFERENCE_LENGTH_M.

    Raises UnreachableTrocarError (a ValueError) naming the arm when no seed gives such a solution.
    """
    arm_name = arm_name or kinematics.name
    plant = kinematics.plant
    q_nominal = DEFAULT_Q_NOMINAL if q_nominal is None else np.asarray(q_nominal, float)
    X_WE_target = geometry.tip_pose_from_trocar(kinematics.p_WT, coords)
    q_lo = kinematics.q_min + margin_rad
    q_hi = kinematics.q_max - margin_rad

    ik = InverseKinematics(plant, with_joint_limits=False)
    q_var = ik.q()
    lower = kinematics.full_positions(q_lo)
    upper = kinematics.full_positions(q_hi)
    ik.prog().AddBoundingBoxConstraint(lower, upper, q_var)
    p = X_WE_target.translation()
    tight = 1e-8
    ik.AddPositionConstraint(kinematics.handles.tip_frame, np.zeros(3), plant.world_frame(),
                             p - tight, p + tight)
    ik.AddOrientationConstraint(plant.world_frame(), X_WE_target.rotation(),
                                kinematics.handles.tip_frame, X_WE_target.rotation().Identity(), 1e-7)
    q_nominal_full = kinematics.full_positions(q_nominal)
    ik.prog().AddQuadraticErrorCost(np.eye(len(q_nominal_full)), q_nominal_full, q_var)

    rng = np.random.default_rng(seed)
    best = np.inf
    for attempt in range(max(restarts, 1)):
        q0 = q_nominal if attempt == 0 else q_nominal + rng.normal(0.0, 0.5, size=len(q_nominal))
        q0 = np.clip(q0, q_lo, q_hi)
        result = Solve(ik.prog(), kinematics.full_positions(q0))
        q = np.clip(kinematics.arm_positions(result.GetSolution(q_var)), q_lo, q_hi)
        snap = kinematics.snapshot(q)
        tip_err = float(np.linalg.norm(snap.X_WE.translation() - p))
        roll_err = abs(float(geometry.wrap_angle(snap.coords.roll - coords.roll)))
        residual = max(tip_err, snap.rcm_error, roll_err * ROLL_REFERENCE_LENGTH_M)
        best = min(best, residual)
        if residual <= tolerance_m:
            return q
    raise UnreachableTrocarError(
        f"{arm_name} arm: no joint configuration puts the tip at roll {coords.roll:.3f} rad, depression "
        f"{coords.depression:.3f} rad, heading {coords.heading:.3f} rad, depth {coords.depth:.3f} m about "
        f"trocar p_WT = {np.round(kinematics.p_WT, 4).tolist()} within {tolerance_m:g} m and joint limits "
        f"− {margin_rad} rad ({restarts} seeds; best residual {best:.3g} m)")
