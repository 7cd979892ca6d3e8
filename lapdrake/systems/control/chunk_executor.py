"""The chunk executor: turns policy action chunks into per-arm trocar targets (docs/design.md §2, §5)."""

# No `from __future__ import annotations`: yaml_load_typed needs real field types, not strings.
import copy
import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from lapdrake.chunks import ACTION_INDEX, ActionChunk, PlannedActions
from lapdrake.contract import ARMS, CHUNK_LENGTH, ImmutableValue, jaw_command_port
from lapdrake.geometry import trocar_from_rotation, trocar_from_tip_pose, trocar_from_tip_position


def tip_pose_port(arm: str) -> str:
    """AbstractValue[RigidTransform] input: the measured tip pose X_WE."""
    return f"{arm}_tip_pose"


def trocar_target_port(arm: str) -> str:
    """BasicVector(4) output: roll, depression, heading, depth (rad, rad, rad, m) for the RCM IK."""
    return f"{arm}_trocar_target"


ENERGY_REQUEST = "energy_request"
NEXT_ADOPTION = "next_adoption_s"
PLANNED_ACTIONS = "planned_actions"


@dataclasses.dataclass
class ChunkExecutorParams:
    """Scenario parameters (loaded with `yaml_load_typed`, hence a plain, non-frozen dataclass).

    period_s: the executor rate (100 Hz).
    action_period_s: the chunk's step period (10 Hz).
    n_exec: actions committed per chunk, per channel group.
    j0_tip, j0_roll, j0_jaw, j0_energy: first committed index per group (tip Δx Δy Δz; roll Δρ; jaw;
        energy); they absorb observation age, arm latency and inference time (paper in vivo 2, 2, 1, 1).
    initial_jaw_aperture: jaw command before any usable chunk (0 closed … 1 open).
    energy_latch: the energy channel is a binary request (the pedal of the demonstrations), decided
        once per chunk and held across replans. A chunk *asks* for energy when its committed energy steps
        (j0_energy … j0_energy + n_exec − 1) average ≥ `energy_on` (≥ `energy_off` while the request is
        already on: hysteresis) and its committed cutting-jaw steps average ≤ `energy_jaw_closed_max`.
        An asking chunk commits the request for its committed steps, n_exec action periods from its
        arrival, and a later chunk that does not ask does not cut that commitment short (each one that
        asks extends it); the request is released at once when the commanded cutting jaw opens above
        `energy_jaw_closed_max` or a chunk is not usable. Off: the channel's value at the current step
        is passed on clipped to [0, 1] (before issue 12). Why: replanning every action period, only one
        step of each chunk was executed, and the policy's energy channel is sampled anew each chunk
        (bimodal: most chunks say "on for the next steps" or "off", few say 0.5), so the interlock, which
        needs two consecutive requests, saw isolated ones and denied them as SINGLE_REQUEST.
    energy_on, energy_off: the hysteresis thresholds on the committed steps' mean (request range 0 … 1).
    energy_jaw_closed_max: the cutting (right) jaw command above which the request is released. A request
        with the jaw commanded open would only be denied by the interlock (which gates on the *measured*
        jaw); releasing it here keeps a latch from outliving the cut.
    interpolate: tip and roll targets move linearly from one committed step to the next, instead of
        jumping every action period. Off by default: with the CPU-trained policy it did not lower the
        RCM error transients (one seed: 11.2 mm against 4.4 mm with the staircase).
    preempt: a newer chunk replaces the current one at once, whatever is left of its committed steps
        (lapdrake before issue 12). Off: the executor commits — a chunk is adopted only when the current
        one's n_exec action periods are over (or it is not usable), the paper's "commits n_exec actions
        from index j0 of each chunk and replans". Why: with the policy at the action rate and preempting,
        only step j0 of any chunk was ever executed, so `n_exec` changed nothing but the energy latch,
        and every action period the arm was sent j0 steps ahead of where it was: the policy ran its
        demonstrations ~1.9× too fast (grasp→lift 0.96 s against 1.76 s, lift→cutting jaw on tissue
        1.94 s against 3.74 s: 16 episodes each, the 6k checkpoint) and missed the cut site (at site 5/16).
    timing: which chunk step is executed when. "adoption" (the default, the paper's): step j0_g + k, k
        action periods after the chunk was adopted — j0 absorbs the delays as a fixed count. "anchor"
        (UMI's timing rules, real-stanford/universal_manipulation_interface eval_real.py): step j of a
        chunk is *for* its anchor time + j action periods (the observation it saw), so at time t the
        executor sends the step for t + lead_g: the steps already in the past when the chunk arrives
        (anchor + inference) are dropped, whatever the inference took, and the tip and roll waypoints
        are sent early by the arm's own delay `arm_delay_s` (lead = arm_delay_s, + arm_lag_s with
        `lead_lag`); jaw and energy by `jaw_lead_s`. A chunk whose steps are all past holds its last
        step (as UMI does). j0_* are unused; n_exec still sets how long a chunk is committed to and
        which energy steps the latch reads (the n_exec steps from the first executed one).
        Off until measured in closed loop (benchmarks/bench_latency_execution.py).
    arm_delay_s, arm_lag_s: the FR3's measured response to a position command (paper: 85 ms pure delay +
        205 ms first-order lag), for the "anchor" timing's lead.
    lead_lag: "anchor" timing: lead the tip and roll waypoints by the lag too (its low-frequency delay).
    jaw_lead_s: "anchor" timing: how early the jaw and energy steps are sent (the jaw is the
        instrument's own actuator, not the FR3: 0 by default).
    anchor_pose: the tip frame a chunk's deltas are unwound from. "adoption" (the default): the pose
        measured when the chunk is adopted. "observation": the tip pose measured at the chunk's anchor
        time, the instant of the observation the policy saw, which is the frame the training labels are
        in (lapdrake.corpus.export: Δ from the anchor frame's tip), looked up in the executor's own
        history of measured poses (its Context). The chunk arrives after its observation (capture
        latency, waiting for the loggers' channels, inference) and is adopted after the current
        commitment, so by then the arm has moved on by part of the motion the deltas describe: unwound
        from the pose at adoption, that part is counted twice. "observation" is the consistent frame,
        UMI's; measured with the selected checkpoint it did not do better (docs/latency-execution.md),
        so the default stays the rule that checkpoint was selected with.
    pose_history_s: how far back that history reaches; an anchor older than it takes the oldest pose.
    """

    period_s: float = 0.01
    action_period_s: float = 0.1
    n_exec: int = 3
    j0_tip: int = 2
    j0_roll: int = 2
    j0_jaw: int = 1
    j0_energy: int = 1
    initial_jaw_aperture: float = 0.0
    energy_latch: bool = True
    energy_on: float = 0.5
    energy_off: float = 0.25
    energy_jaw_closed_max: float = 0.3
    interpolate: bool = False
    preempt: bool = False
    timing: str = "adoption"
    arm_delay_s: float = 0.085
    arm_lag_s: float = 0.205
    lead_lag: bool = False
    jaw_lead_s: float = 0.0
    anchor_pose: str = "adoption"
    pose_history_s: float = 1.0


TIMINGS = ("adoption", "anchor")
ANCHOR_POSES = ("observation", "adoption")
GROUPS = ("tip", "roll", "jaw", "energy")


@dataclasses.dataclass(frozen=True)
class _ExecutorState(ImmutableValue):
    chunk: ActionChunk = ActionChunk()  # The chunk being executed (default: none).
    received_s: float = -np.inf  # Executor time at which `chunk` was first seen.
    usable: bool = False  # Valid, finite, and its anchor tip poses were finite.
    X_WE_anchor: tuple = ()  # Per arm in ARMS order: the measured tip pose latched at `received_s`.
    targets: np.ndarray | None = None  # (len(ARMS), 4) trocar targets; None before the first tick.
    jaw: tuple = ()  # Per arm jaw commands.
    energy: float = 0.0
    energy_until_s: float = -np.inf  # energy_latch: the request is committed until this time.
    # anchor_pose "observation": (time, per-arm measured tip poses) of the last pose_history_s, oldest first.
    pose_history: tuple = ()


def _is_finite_pose(X: RigidTransform) -> bool:
    return bool(np.all(np.isfinite(X.GetAsMatrix4())))


class ChunkExecutor(LeafSystem):
    """
    .. pydrake_system::

        name: ChunkExecutor
        input_ports:
        - action_chunk
        - left_tip_pose
        - right_tip_pose
        output_ports:
        - left_trocar_target
        - right_trocar_target
        - left_jaw_command
        - right_jaw_command
        - energy_request
        - next_adoption_s
        - planned_actions

    Every `period_s` (default 10 ms) it executes the adopted ActionChunk. A chunk on `action_chunk` with
    a new anchor time is adopted when the current one's committed steps are over (n_exec action periods
    after its adoption), or at once when there is no usable current chunk, when the new one is not
    usable (it holds: see Hold), or with `preempt`; a policy faster than that is simply sampled at the
    end of each commitment. On adoption it latches the measured tip poses X_WE (`{arm}_tip_pose`) as
    the chunk's anchor frames — those measured at adoption, or with `anchor_pose: observation` those at
    the chunk's anchor time, from its own history of measured poses — so the chunk is unwound in the
    robot's own measured tip frame and the demonstration trocar needs no registration. At time t it uses, per channel group g (tip, roll, jaw, energy),
    step `j0_g + min(floor((t − t_received) / action_period_s), n_exec − 1)`; with `timing: anchor`
    (UMI's rules, ChunkExecutorParams.timing) step `floor((t + lead_g − t_anchor) / action_period_s)`,
    clipped to the chunk: the steps already past on arrival are dropped and the arm's waypoints are sent
    early by its own delay.

    Tip deltas (Δx, Δy, Δz) are expressed in the anchor tip frame: p_WE = X_WE_anchor · Δp; with
    roll = anchor roll + Δρ this gives `{arm}_trocar_target` = (roll, depression, heading, depth) about
    the arm's trocar point p_WT, which the RCM IK tracks. Roll is not wrapped (no ±π jump mid-chunk).
    `{arm}_jaw_command` is the absolute jaw aperture, clipped to [0, 1]; `energy_request` is the
    right arm's energy channel as a request for the EnergyInterlock, never a grant: with `energy_latch`
    (default) a binary request decided when each chunk arrives from its committed steps, with hysteresis,
    held for those committed steps across replans while the commanded cutting jaw stays closed
    (ChunkExecutorParams); without, the current step's value clipped to [0, 1].

    Hold: before any chunk, for a chunk with `valid=False`, any non-finite action anywhere in it (a
    policy that emits a NaN is not trusted for any of its chunk), or a non-finite anchor pose, the
    targets stay at their last value (initialised from the measured poses, an arm not yet measured at
    its first finite pose, NaN until then: the IK holds), the
    jaws are unchanged and the energy request is 0. Outputs come from state only (no feedthrough).

    `next_adoption_s` (BasicVector 1): the earliest time at which a usable newer chunk would be adopted,
    the end of the current commitment; −∞ while any new chunk is adopted at once (no usable chunk, or
    `preempt`). A synchronous simulated policy reads it to infer only the chunks that will be adopted
    (PolicySystem `on_demand`).
    `planned_actions` (lapdrake.chunks.PlannedActions): the steps it will send from now on, one per
    action period for a chunk's length, if it adopts no new chunk, as a chunk anchored at the tip poses
    measured now: the committed prefix a policy step continues (PolicySystem `inpaint`). It is the one
    output that reads the inputs directly (the tip poses now); nothing reads it unless inpainting.
    The update is also a forced event (for `ExecuteForcedEvents`).
    """

    def __init__(self, params: ChunkExecutorParams, trocar_points: dict[str, np.ndarray]):
        LeafSystem.__init__(self)
        self._params = copy.deepcopy(params)
        p = self._params
        for name in ("j0_tip", "j0_roll", "j0_jaw", "j0_energy"):
            j0 = getattr(p, name)
            if not (0 <= j0 and j0 + p.n_exec <= CHUNK_LENGTH and p.n_exec >= 1):
                raise ValueError(f"{name}={j0} with n_exec={p.n_exec} does not fit a "
                                 f"{CHUNK_LENGTH}-step chunk")
        if p.energy_latch and not (0 < p.energy_off <= p.energy_on <= 1 and 0 <= p.energy_jaw_closed_max < 1):
            raise ValueError(f"energy_on={p.energy_on}, energy_off={p.energy_off}, energy_jaw_closed_max="
                             f"{p.energy_jaw_closed_max}: need 0 < energy_off ≤ energy_on ≤ 1 and a "
                             "closed-jaw bound in [0, 1)")
        if p.timing not in TIMINGS:
            raise ValueError(f"timing {p.timing!r} is not one of {TIMINGS}")
        if p.anchor_pose not in ANCHOR_POSES:
            raise ValueError(f"anchor_pose {p.anchor_pose!r} is not one of {ANCHOR_POSES}")
        if not (p.period_s <= p.pose_history_s <= 10.0):
            raise ValueError(f"pose_history_s={p.pose_history_s}: need period_s ≤ it ≤ 10 s")
        if not (0.0 <= p.arm_delay_s <= 1.0 and 0.0 <= p.arm_lag_s <= 2.0 and 0.0 <= p.jaw_lead_s <= 1.0):
            raise ValueError(f"arm_delay_s={p.arm_delay_s}, arm_lag_s={p.arm_lag_s}, jaw_lead_s={p.jaw_lead_s}: "
                             "need delays in [0, 1] s (lag [0, 2] s)")
        self._p_WT = {arm: np.asarray(trocar_points[arm], float).reshape(3) for arm in ARMS}

        self._chunk_port = self.DeclareAbstractInputPort("action_chunk", AbstractValue.Make(ActionChunk()))
        self._tip_ports = [self.DeclareAbstractInputPort(tip_pose_port(arm),
                                                         AbstractValue.Make(RigidTransform()))
                           for arm in ARMS]

        default = _ExecutorState(jaw=tuple(p.initial_jaw_aperture for _ in ARMS))
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(default))
        ticket = {self.abstract_state_ticket(self._state_index)}
        for i, arm in enumerate(ARMS):
            self.DeclareVectorOutputPort(
                trocar_target_port(arm), 4,
                lambda context, output, i=i: output.SetFromVector(self._targets(context)[i]),
                prerequisites_of_calc=ticket)
        for i, arm in enumerate(ARMS):
            self.DeclareVectorOutputPort(
                jaw_command_port(arm), 1,
                lambda context, output, i=i: output.SetAtIndex(0, self._state(context).jaw[i]),
                prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort(
            ENERGY_REQUEST, 1, lambda context, output: output.SetAtIndex(0, self._state(context).energy),
            prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort(
            NEXT_ADOPTION, 1, lambda context, output: output.SetAtIndex(0, self.next_adoption_s(self._state(context))),
            prerequisites_of_calc=ticket)

        self.DeclareAbstractOutputPort(
            PLANNED_ACTIONS, lambda: AbstractValue.Make(PlannedActions()), self._calc_planned,
            prerequisites_of_calc=ticket | {self.time_ticket()}
            | {self.input_port_ticket(port.get_index()) for port in self._tip_ports})

        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(p.period_s, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    def step_indices(self, elapsed_s: float) -> dict[str, int]:
        """The chunk step each channel group uses `elapsed_s` after the chunk was received ("adoption"
        timing)."""
        p = self._params
        # The 1e-6 keeps a tick that lands exactly on a step boundary on the new step despite rounding.
        step = int(min(max(np.floor(elapsed_s / p.action_period_s + 1e-6), 0), p.n_exec - 1))
        return {"tip": p.j0_tip + step, "roll": p.j0_roll + step, "jaw": p.j0_jaw + step,
                "energy": p.j0_energy + step}

    def step_fraction(self, elapsed_s: float) -> float:
        """How far (0..1) the tip and roll targets have moved toward the next committed step; 0 on the
        last committed step (held until the next chunk) and without `interpolate` ("adoption" timing)."""
        p = self._params
        position = max(elapsed_s / p.action_period_s, 0.0)
        step = np.floor(position + 1e-6)  # as step_indices rounds
        if not p.interpolate or step >= p.n_exec - 1:
            return 0.0
        return float(max(position - step, 0.0))

    def leads_s(self) -> dict[str, float]:
        """"anchor" timing: how early each group's steps are sent (the arm's delay, + its lag with
        lead_lag, for tip and roll; jaw_lead_s for jaw and energy)."""
        p = self._params
        arm = p.arm_delay_s + (p.arm_lag_s if p.lead_lag else 0.0)
        return {"tip": arm, "roll": arm, "jaw": p.jaw_lead_s, "energy": p.jaw_lead_s}

    def anchor_indices(self, anchor_time_s: float, t: float) -> tuple[dict[str, int], float]:
        """"anchor" timing: (the step each group sends at time t for a chunk anchored at
        `anchor_time_s`, the tip/roll interpolation fraction toward the next step)."""
        p = self._params
        k, fraction = {}, 0.0
        for group, lead in self.leads_s().items():
            position = (t + lead - anchor_time_s) / p.action_period_s
            step = int(np.floor(position + 1e-6))
            k[group] = int(min(max(step, 0), CHUNK_LENGTH - 1))
            if group == "tip" and p.interpolate and 0 <= step < CHUNK_LENGTH - 1:
                fraction = float(max(position - step, 0.0))
        return k, fraction

    def _indices(self, s: "_ExecutorState", t: float) -> tuple[dict[str, int], float]:
        """(step per group, tip/roll interpolation fraction) of the adopted chunk at time t."""
        if self._params.timing == "anchor":
            return self.anchor_indices(s.chunk.anchor_time_s, t)
        return self.step_indices(t - s.received_s), self.step_fraction(t - s.received_s)

    def energy_asks(self, chunk: ActionChunk, on: bool, t: float | None = None) -> bool:
        """Whether `chunk` (usable) asks for energy, given whether the request is on: hysteresis on the
        mean of its committed energy steps, with its committed cutting-jaw steps closed on average (see
        ChunkExecutorParams.energy_latch). The committed steps start at j0 ("adoption" timing), or at
        the steps sent at its adoption time `t` ("anchor" timing)."""
        p = self._params
        j_energy, j_jaw = p.j0_energy, p.j0_jaw
        if p.timing == "anchor":
            k, _ = self.anchor_indices(chunk.anchor_time_s, t)
            j_energy, j_jaw = (min(k[g], CHUNK_LENGTH - p.n_exec) for g in ("energy", "jaw"))
        energy = chunk.column("right.energy")[j_energy:j_energy + p.n_exec]
        jaw = np.clip(chunk.column("right.jaw")[j_jaw:j_jaw + p.n_exec], 0.0, 1.0)
        if float(np.mean(jaw)) > p.energy_jaw_closed_max:
            return False
        return bool(np.mean(energy) >= (p.energy_off if on else p.energy_on))

    def _commitment_over(self, s: _ExecutorState, t: float) -> bool:
        """Whether a usable new chunk may replace `s.chunk` at time t (see ChunkExecutorParams.preempt).
        An unusable one (invalid, non-finite, or with a non-finite anchor pose) always does: it holds."""
        p = self._params
        if p.preempt or not s.usable:
            return True
        # The 1e-6 as in step_indices: a tick on the boundary ends the commitment despite rounding.
        return (t - s.received_s) / p.action_period_s + 1e-6 >= p.n_exec

    def next_adoption_s(self, s: _ExecutorState) -> float:
        """The first time at which `_commitment_over` holds for `s` (its rounding included); −∞ when any
        time does."""
        p = self._params
        if p.preempt or not s.usable:
            return -np.inf
        return s.received_s + (p.n_exec - 1e-6) * p.action_period_s

    def executed_steps(self, context) -> tuple[float, dict[str, int]] | None:
        """(anchor time of the chunk being executed, the step each channel group uses now), or None
        while it holds (no usable chunk): what the acceptance gates read as the executed stream."""
        s = self._state(context)
        if not s.usable:
            return None
        return s.chunk.anchor_time_s, self._indices(s, float(context.get_time()))[0]

    def _calc_planned(self, context, output):
        s = self._state(context)
        measured = self._measured_poses(context)
        if not s.usable or not all(_is_finite_pose(X) for X in measured):
            output.set_value(PlannedActions())
            return
        p = self._params
        t = float(context.get_time())
        a = s.chunk.actions
        rows = []
        for i in range(CHUNK_LENGTH):
            k, f = self._indices(s, t + i * p.action_period_s)
            row = np.zeros(a.shape[1])
            for arm, X_WE_anchor, X_WE_now in zip(ARMS, s.X_WE_anchor, measured):
                tip = [ACTION_INDEX[f"{arm}.{c}"] for c in ("dx", "dy", "dz")]
                j1 = min(k["tip"] + 1, CHUNK_LENGTH - 1)
                p_WE = X_WE_anchor.multiply((1.0 - f) * a[k["tip"], tip] + f * a[j1, tip])
                row[tip] = X_WE_now.inverse().multiply(p_WE)
                droll = ACTION_INDEX[f"{arm}.droll"]
                roll = trocar_from_rotation(X_WE_anchor.rotation())[0] + (1.0 - f) * a[k["roll"], droll] \
                    + f * a[min(k["roll"] + 1, CHUNK_LENGTH - 1), droll]
                row[droll] = roll - trocar_from_rotation(X_WE_now.rotation())[0]
                row[ACTION_INDEX[f"{arm}.jaw"]] = a[k["jaw"], ACTION_INDEX[f"{arm}.jaw"]]
            row[ACTION_INDEX["right.energy"]] = a[k["energy"], ACTION_INDEX["right.energy"]]
            rows.append(row)
        output.set_value(PlannedActions(time_s=t, action_period_s=p.action_period_s, actions=np.array(rows),
                                        committed_until_s=self.next_adoption_s(s)))

    def _measured_poses(self, context) -> list[RigidTransform]:
        return [port.Eval(context) for port in self._tip_ports]

    def _measured_targets(self, context, old: np.ndarray | None) -> np.ndarray:
        """Trocar coordinates of the measured tip poses; an arm with a non-finite pose keeps `old`
        (NaN when there is none: the RCM IK then holds, where zeros would be a target far from the arm)."""
        targets = np.full((len(ARMS), 4), np.nan) if old is None else np.array(old)
        for i, (arm, X_WE) in enumerate(zip(ARMS, self._measured_poses(context))):
            if _is_finite_pose(X_WE):
                targets[i] = trocar_from_tip_pose(self._p_WT[arm], X_WE).as_array()
        return targets

    def _initialize(self, context, state):
        old = self._state(context)
        new = dataclasses.replace(old, targets=self._frozen(self._measured_targets(context, None)))
        state.get_mutable_abstract_state(self._state_index).set_value(new)

    @staticmethod
    def _frozen(a: np.ndarray) -> np.ndarray:
        a = np.array(a, float)
        a.flags.writeable = False
        return a

    def _update(self, context, state):
        t = float(context.get_time())
        old = self._state(context)
        chunk = self._chunk_port.Eval(context)
        s = old
        adopt = False
        measured = None
        if self._params.anchor_pose == "observation":
            measured = self._measured_poses(context)
            s = dataclasses.replace(s, pose_history=self._history_with(old.pose_history, t, measured))
        if chunk.anchor_time_s != old.chunk.anchor_time_s:
            measured = self._measured_poses(context) if measured is None else measured
            anchor = self._pose_at(s.pose_history, chunk.anchor_time_s, measured)
            usable = chunk.is_usable() and all(_is_finite_pose(X) for X in (*measured, *anchor))
            adopt = not usable or self._commitment_over(old, t)  # a usable newer chunk waits
        if adopt:
            poses = tuple(RigidTransform(X) for X in anchor)  # copied only when latched
            until = old.energy_until_s
            # "On" is the request as it stands (not t < until: a committing executor adopts exactly when
            # the commitment ends, which would lose the hysteresis).
            if usable and self._params.energy_latch and self.energy_asks(chunk, on=old.energy > 0.0, t=t):
                until = max(until, t + self._params.n_exec * self._params.action_period_s)
            s = dataclasses.replace(s, chunk=chunk, received_s=t, usable=usable, X_WE_anchor=poses,
                                    energy_until_s=until)
        if s.targets is None or not np.isfinite(s.targets).all():
            # Not yet measured (a hardware arm before its first status): from its first measured pose.
            s = dataclasses.replace(s, targets=self._frozen(self._measured_targets(context, s.targets)))

        if not s.usable:
            s = dataclasses.replace(s, energy=0.0, energy_until_s=-np.inf)
        else:
            k, f = self._indices(s, t)
            a = s.chunk.actions
            last = len(a) - 1

            def blended(group: str, column: int) -> float:
                return (1.0 - f) * a[k[group], column] + f * a[min(k[group] + 1, last), column]

            targets, jaw = [], []
            for arm, X_WE_anchor in zip(ARMS, s.X_WE_anchor):
                dp_E = np.array([blended("tip", ACTION_INDEX[f"{arm}.{c}"]) for c in ("dx", "dy", "dz")])
                p_WE = X_WE_anchor.multiply(dp_E)
                roll_anchor = trocar_from_rotation(X_WE_anchor.rotation())[0]
                roll = roll_anchor + blended("roll", ACTION_INDEX[f"{arm}.droll"])
                targets.append(trocar_from_tip_position(self._p_WT[arm], p_WE, roll).as_array())
                jaw.append(float(np.clip(a[k["jaw"], ACTION_INDEX[f"{arm}.jaw"]], 0.0, 1.0)))
            if self._params.energy_latch:
                if jaw[ARMS.index("right")] > self._params.energy_jaw_closed_max:
                    s = dataclasses.replace(s, energy_until_s=-np.inf)  # jaw opening: released at once
                energy = 1.0 if t < s.energy_until_s else 0.0
            else:
                energy = float(np.clip(a[k["energy"], ACTION_INDEX["right.energy"]], 0.0, 1.0))
            s = dataclasses.replace(s, targets=self._frozen(np.array(targets)), jaw=tuple(jaw),
                                    energy=energy)
        state.get_mutable_abstract_state(self._state_index).set_value(s)

    def _history_with(self, history: tuple, t: float, measured: list) -> tuple:
        """`history` with the poses measured at t appended (copied), trimmed to pose_history_s."""
        keep_from = t - self._params.pose_history_s - 1e-9
        first = 0
        while first < len(history) and history[first][0] < keep_from:
            first += 1
        return history[first:] + ((t, tuple(RigidTransform(X) for X in measured)),)

    def _pose_at(self, history: tuple, anchor_time_s: float, measured: list) -> list:
        """The tip poses to unwind a chunk anchored at `anchor_time_s` from (ChunkExecutorParams.anchor_pose):
        the newest in `history` measured at or before the anchor (the oldest if the anchor is older than
        all of it), or `measured` (now) with "adoption", an empty history, or a non-finite anchor time."""
        if self._params.anchor_pose != "observation" or not history or not np.isfinite(anchor_time_s):
            return measured
        chosen = history[0][1]
        for t_k, poses in history:
            if t_k > anchor_time_s + 1e-9:
                break
            chosen = poses
        return list(chosen)

    def _state(self, context) -> _ExecutorState:
        return context.get_abstract_state(self._state_index).get_value()

    def _targets(self, context) -> np.ndarray:
        targets = self._state(context).targets
        return np.zeros((len(ARMS), 4)) if targets is None else targets
