"""StageMonitor: scores an episode's progress from the plant state (the paper's simulator protocol)."""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import GeometryConfigurationVector
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from lapdrake.contract import ARMS, instrument_state_port
from lapdrake.geometry import rcm_error
from lapdrake.phases import NOMINAL_PHASE_DURATIONS_S

STAGES = ("grasp", "lift", "at_site", "jaw_on_tissue", "cut", "trocar_violation")
# Each scored stage's marker in the plots that mark stages (the evaluation's timeline, the profile's).
STAGE_MARKERS = {"grasp": "o", "lift": "^", "at_site": "s", "jaw_on_tissue": "D", "cut": "*"}


@dataclasses.dataclass(frozen=True)
class StageMonitorParams:
    lift_m: float = 0.010            # paper: lift ≥ 10 mm
    at_site_radius_m: float = 0.006
    jaw_closed_on_tissue_max: float = 0.8   # aperture below which a jaw is closing on what it holds
    cut_energy_s: float = 0.5        # energy delivered with the cutting jaw closed on tissue
    trocar_violation_m: float = 0.010
    period_s: float = 0.01


@dataclasses.dataclass(frozen=True)
class ArmGeometry:
    tip_body_index: int
    X_BE: RigidTransform
    p_WT: np.ndarray
    max_half_opening_m: float
    jaw_thickness_m: float
    jaw_width_m: float
    jaw_length_m: float


class StageMonitor(LeafSystem):
    """Latches the stages grasp, lift ≥ 10 mm, at site, jaw on tissue, cut, and a trocar violation.

    .. pydrake_system::

        name: StageMonitor
        input_ports:
        - body_poses
        - deformable_configuration
        - left_instrument_state
        - right_instrument_state
        - energy_state
        output_ports:
        - stages
        - stage_times
        - max_rcm_error
        - grasp_depth
        - oracle_phase
        - cut_site
        - cut_site_approach

    At `period_s` (100 Hz): tissue is *held* by a jaw when appendix vertices lie between its jaws (in the
    tip frame) with the aperture below `jaw_closed_on_tissue_max`. grasp = the left jaw holds tissue;
    lift = while held, the held vertices are ≥ lift_m above their rest height; at_site = the right tip
    within at_site_radius_m of the (deformed) cut site; jaw_on_tissue = the right jaw holds tissue; cut =
    energy delivered for ≥ cut_energy_s with the right jaw holding tissue; trocar_violation = the distance
    from a trocar to its shaft line exceeded trocar_violation_m (it ends the episode: the update that
    sees it returns EventStatus.ReachedTermination, so the Simulator stops after that step).
    `stages` is a 0/1 vector in STAGES order, `stage_times` a dict of first times, `max_rcm_error`
    [left, right] in metres, `grasp_depth` [left, right] in metres: the largest mean depth of the held
    tissue between an arm's jaws over the episode, each point's depth measured from the jaws' distal end
    (0 when a jaw never closed on tissue; lapdrake's reading of the paper's Table 2 "grasp depth"), `oracle_phase` [ordinal, fraction, time_to_boundary] from the stages, `cut_site` p_WS of the
    (deformed) cut site now, from `deformable_configuration` (what the scripted surgeon looks at). `cut_site_approach` [closest m, its time s, at bite m] says how
    near the cutting (right) tip came to that site: the smallest distance over the episode and when, and
    the distance when its jaw first held tissue (NaN until then) — whether a missed cut bit the appendix
    elsewhere or never came near it.
    """

    def __init__(self, params: StageMonitorParams, arms: dict, appendix_geometry_id,
                 reference_vertices_W: np.ndarray, cut_site_vertices: np.ndarray, cut_site_weights: np.ndarray,
                 nominal_phase_durations_s=NOMINAL_PHASE_DURATIONS_S, tets: np.ndarray | None = None):
        super().__init__()
        self._p = params
        self._arms = arms
        self._gid = appendix_geometry_id
        # Material points tested against the jaws: the vertices and, given the tets, every edge's
        # midpoint, so tissue held between two vertices (a coarse mesh spaces them ~6 mm apart, half a
        # jaw length) still counts as held.
        self._edges = _unique_edges(tets) if tets is not None else np.zeros((0, 2), int)
        self._ref = self._material_points(np.asarray(reference_vertices_W, float))
        # The cut site moves with the tissue: a material point, the weighted mean of these vertices (the
        # builder gives its barycentric weights in its reference tet, tet_mesh.barycentric_point).
        self._cut_site = np.asarray(cut_site_vertices, int)
        self._cut_weights = np.asarray(cut_site_weights, float)
        if self._cut_weights.shape != self._cut_site.shape or abs(self._cut_weights.sum() - 1.0) > 1e-9:
            raise ValueError("cut_site_weights: one weight per cut-site vertex, summing to 1")
        self._durations = np.asarray(nominal_phase_durations_s, float)
        self.DeclareAbstractInputPort("body_poses", AbstractValue.Make([RigidTransform()]))
        self.DeclareAbstractInputPort("deformable_configuration",
                                      AbstractValue.Make(GeometryConfigurationVector()))
        for arm in ARMS:
            self.DeclareVectorInputPort(instrument_state_port(arm), 5)
        self.DeclareVectorInputPort("energy_state", 1)
        # Discrete state: stage flags (6), first times (6), max RCM (2), cut energy time (1),
        # time each phase began (4).
        n = len(STAGES)
        self._flags = self.DeclareDiscreteState(np.zeros(n))
        self._times = self.DeclareDiscreteState(np.full(n, -1.0))
        self._rcm = self.DeclareDiscreteState(np.zeros(2))
        self._cut_time = self.DeclareDiscreteState(np.zeros(1))
        self._depth = self.DeclareDiscreteState(np.zeros(2))
        self._approach = self.DeclareDiscreteState(np.array([np.inf, -1.0, np.nan]))
        # Unrestricted, like the loggers' updates at the same ticks: the Simulator applies unrestricted
        # updates before it computes discrete ones, which invalidates every cache in between; in one
        # phase the instrument-state sensors and the plant's body poses are computed once per tick.
        self.DeclarePeriodicUnrestrictedUpdateEvent(params.period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("stages", n, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._flags).value()))
        self.DeclareAbstractOutputPort("stage_times", lambda: AbstractValue.Make({}), self._stage_times)
        self.DeclareVectorOutputPort("max_rcm_error", 2, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._rcm).value()))
        self.DeclareVectorOutputPort("grasp_depth", 2, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._depth).value()))
        self.DeclareVectorOutputPort("cut_site_approach", 3, lambda c, o: o.SetFromVector(
            c.get_discrete_state(self._approach).value()))
        self.DeclareVectorOutputPort("oracle_phase", 3, self._oracle_phase,
                                     prerequisites_of_calc={self.time_ticket(), self.all_state_ticket()})
        self.DeclareVectorOutputPort("cut_site", 3, lambda c, o: o.SetFromVector(self.cut_site(c)),
                                     prerequisites_of_calc={self.input_port_ticket(self.get_input_port(1).get_index())})

    # Geometry helpers, public so tests and the surgeon's evaluation can use them.
    def vertices(self, context) -> np.ndarray:
        config = self.get_input_port(1).Eval(context)
        return np.asarray(config.value(self._gid)).reshape(-1, 3)

    def cut_site(self, context) -> np.ndarray:
        """p_WS of the material cut site in the deformed appendix now."""
        return self._cut_weights @ self.vertices(context)[self._cut_site]

    def trocar(self, arm: str) -> np.ndarray:
        """p_WT of `arm`'s trocar, the point its RCM error is measured from."""
        return self._arms[arm].p_WT

    def tip_pose(self, context, arm: str, body_poses=None) -> RigidTransform:
        """X_WE of an arm's tip; `body_poses` is the input's value where the caller has it already (each
        Eval of the plant's body poses converts every body's pose to Python)."""
        g = self._arms[arm]
        poses = self.get_input_port(0).Eval(context) if body_poses is None else body_poses
        return poses[g.tip_body_index] @ g.X_BE

    def _material_points(self, vertices: np.ndarray) -> np.ndarray:
        """The vertices, then the edge midpoints (a fixed linear function of the vertices)."""
        e = self._edges
        return np.concatenate([vertices, 0.5 * (vertices[e[:, 0]] + vertices[e[:, 1]])])

    def held_vertices(self, context, arm: str, vertices: np.ndarray, body_poses=None) -> np.ndarray:
        """Indices of the points `vertices` between the jaws of an arm when its jaw is closed on them."""
        return self._held(context, arm, vertices, body_poses)[0]

    def _held(self, context, arm: str, vertices: np.ndarray, body_poses=None):
        """(indices of the held points, their depth between the jaws in m): the depth of a point is its
        distance from the jaws' distal end along the jaw (E's z points distally, E at the jaws' middle),
        0 at the tip, the jaw length at the hinge."""
        g = self._arms[arm]
        aperture = self.get_input_port(2 if arm == "left" else 3).Eval(context)[4]
        if aperture > self._p.jaw_closed_on_tissue_max:
            return np.zeros(0, int), np.zeros(0)
        X_EW = self.tip_pose(context, arm, body_poses).inverse()
        p_E = (X_EW.rotation().matrix() @ vertices.T).T + X_EW.translation()
        half = aperture * g.max_half_opening_m  # inner jaw faces
        inside = ((np.abs(p_E[:, 0]) <= half + 0.0005) & (np.abs(p_E[:, 1]) <= g.jaw_width_m / 2 + 0.002)
                  & (np.abs(p_E[:, 2]) <= g.jaw_length_m / 2 + 0.001))
        held = np.flatnonzero(inside)
        return held, np.clip(g.jaw_length_m / 2 - p_E[held, 2], 0.0, g.jaw_length_m)

    def _update(self, context, state):
        discrete_state = state.get_mutable_discrete_state()
        t = context.get_time()
        flags = context.get_discrete_state(self._flags).value().copy()
        times = context.get_discrete_state(self._times).value().copy()
        rcm = context.get_discrete_state(self._rcm).value().copy()
        cut_time = context.get_discrete_state(self._cut_time).value()[0]
        v = self.vertices(context)
        poses = self.get_input_port(0).Eval(context)
        now = np.zeros(len(STAGES), bool)
        tips = {arm: self.tip_pose(context, arm, poses) for arm in ARMS}
        for i, arm in enumerate(ARMS):
            X = tips[arm]
            rcm[i] = max(rcm[i], rcm_error(self._arms[arm].p_WT, X.translation(), X.rotation().col(2)))
        points = self._material_points(v)
        held_left, depth_left = self._held(context, "left", points, poses)
        now[0] = len(held_left) >= 1
        now[1] = now[0] and np.mean(points[held_left, 2] - self._ref[held_left, 2]) >= self._p.lift_m
        X_right = tips["right"]
        site = self._cut_weights @ v[self._cut_site]
        distance = float(np.linalg.norm(X_right.translation() - site))
        now[2] = distance <= self._p.at_site_radius_m
        held_right, depth_right = self._held(context, "right", points, poses)
        approach = context.get_discrete_state(self._approach).value().copy()
        if distance < approach[0]:
            approach[:2] = distance, t
        if len(held_right) and np.isnan(approach[2]):
            approach[2] = distance
        depth = context.get_discrete_state(self._depth).value().copy()
        for i, d in enumerate((depth_left, depth_right)):
            if len(d):  # the mean over the held points: a tip bite is shallow, a full bite half the jaw
                depth[i] = max(depth[i], float(d.mean()))
        now[3] = len(held_right) >= 1
        energy = self.get_input_port(4).Eval(context)[0] >= 0.5
        if energy and now[3]:
            cut_time += self._p.period_s
        now[4] = cut_time >= self._p.cut_energy_s
        now[5] = rcm.max() > self._p.trocar_violation_m
        newly = now & (flags < 0.5)
        times[newly] = t
        flags = np.maximum(flags, now.astype(float))
        discrete_state.get_mutable_vector(self._flags).SetFromVector(flags)
        discrete_state.get_mutable_vector(self._times).SetFromVector(times)
        discrete_state.get_mutable_vector(self._rcm).SetFromVector(rcm)
        discrete_state.get_mutable_vector(self._cut_time).SetFromVector([cut_time])
        discrete_state.get_mutable_vector(self._depth).SetFromVector(depth)
        discrete_state.get_mutable_vector(self._approach).SetFromVector(approach)
        if now[5]:
            # The protocol ends the episode here; the Simulator stops after this step (no per-step
            # monitor callback needed).
            return EventStatus.ReachedTermination(self, "trocar violation")
        return EventStatus.Succeeded()

    def _stage_times(self, context, output):
        times = context.get_discrete_state(self._times).value()
        output.set_value({name: (float(t) if t >= 0 else None) for name, t in zip(STAGES, times)})

    def _oracle_phase(self, context, output: BasicVector):
        """Phase from what has happened: grasp approach until grasped, lift until lifted, cut approach
        until the cutting jaw is on tissue, then cut. Timing channels use nominal phase durations."""
        flags = context.get_discrete_state(self._flags).value()
        times = context.get_discrete_state(self._times).value()
        t = context.get_time()
        if flags[3] > 0.5:
            phase, start = 3, times[3]
        elif flags[1] > 0.5:
            phase, start = 2, times[1]
        elif flags[0] > 0.5:
            phase, start = 1, times[0]
        else:
            phase, start = 0, 0.0
        from lapdrake.phases import TIME_TO_BOUNDARY_NORM_S
        duration = self._durations[phase]
        fraction = float(np.clip((t - start) / duration, 0.0, 1.0))
        ttb = float(np.clip((start + duration - t) / TIME_TO_BOUNDARY_NORM_S, 0.0, 1.0))
        output.SetFromVector([phase, fraction, ttb])


def _unique_edges(tets: np.ndarray) -> np.ndarray:
    """(E, 2) vertex pairs of the tets' edges, each once."""
    t = np.asarray(tets, int)
    pairs = np.concatenate([t[:, [i, j]] for i, j in ((0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3))])
    return np.unique(np.sort(pairs, axis=1), axis=0)
