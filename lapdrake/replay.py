"""Recorded episodes through the whole control stack: the library behind `lapdrake replay`.

`replay_scenario` turns diagrams/replay.yaml (or another replay scenario) into the scenario of one run:
the episode, the latency table, the policy if one is given. `replay_episode` builds it with
`lapdrake.builder.build_diagram` on the ReplayStation — the same compensator, policy, executor, IK and
interlock as in simulation — and plays it at the recorded times. With a policy it runs open loop on the
recorded, compensated observations (the arms are recorded hands, so the IK has no robot to move), and
each chunk it publishes is kept: `policy_actions_per_frame` lays them beside the recorded actions of
lapdrake.corpus.export's training pairs, which is how a checkpoint is checked against held-out
demonstrations. Offline export (`lapdrake.corpus.export`) computes the same observations with the same
function (lapdrake.corpus.compensation) without a diagram. `replay_in_meshcat` draws both shafts from the
same diagram; `replay_batch` is the whole `lapdrake replay PATH` run over a corpus.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

import numpy as np

from lapdrake.contract import ARMS, CHUNK_LENGTH
from lapdrake.chunks import NUM_ACTIONS
from lapdrake.corpus.episode import Episode
from lapdrake.episode_runner import DURATION, run_chunks
from lapdrake.scenario import Scenario, load_scenario
from lapdrake.resources import diagram_file
from lapdrake.stations.config import ReplayStation


@dataclasses.dataclass
class ReplayTrace:
    """What the control stack saw and did while an episode played (times rebased to its start).

    time_s, frame_index, observation (N, 8), tip_state (N, 2, 4), valid: one row per compensated frame.
    policy_time_s (M,), policy_actions (M, CHUNK_LENGTH, n_actions): each valid chunk the policy
    published, at its anchor time (the capture time of the frame it saw). Empty without a policy.
    """

    time_s: np.ndarray
    frame_index: np.ndarray
    observation: np.ndarray
    tip_state: np.ndarray
    valid: np.ndarray
    policy_time_s: np.ndarray
    policy_actions: np.ndarray

    def policy_actions_per_frame(self, frame_times_s: np.ndarray) -> np.ndarray:
        """(len(frame_times_s), CHUNK_LENGTH, n_actions): the chunk anchored at each frame time, NaN where
        the policy did not run on that frame (it runs at its own period, not at every frame)."""
        out = np.full((len(frame_times_s), CHUNK_LENGTH, NUM_ACTIONS), np.nan)
        if len(self.policy_time_s):
            i = np.clip(np.searchsorted(self.policy_time_s, frame_times_s), 0, len(self.policy_time_s) - 1)
            # 1 µs: anchors are the frames' own stamps, so equal up to float rebasing.
            hit = np.abs(self.policy_time_s[i] - frame_times_s) < 1e-6
            out[hit] = self.policy_actions[i[hit]]
        return out


def replay_scenario(base: Scenario | None = None, *, episode_path: str = "", episode: str = "",
                    video: bool = True, policy: str | None = None, latency_table: str | None = None,
                    invert_lag: bool = False) -> Scenario:
    """The replay scenario of one run: `base` (default diagrams/replay.yaml) with the given overrides."""
    scenario = base if base is not None else load_scenario(diagram_file("replay.yaml"))
    overrides = {} if isinstance(scenario.station, ReplayStation) else {"station": ReplayStation()}
    overrides.update({"station.episode_path": episode_path, "station.episode": episode, "station.video": video,
                      "control.invert_lag": invert_lag})
    if policy:
        overrides.update({"control.driver": "policy", "control.policy_checkpoint": str(policy)})
    if latency_table:
        overrides["control.latency_table"] = str(latency_table)
    return scenario.with_overrides(overrides)


def replay_episode(scenario: Scenario, episode: Episode, *, latency_table=None, realtime_rate: float = 0.0,
                   on_frame: Callable[[object], None] | None = None) -> ReplayTrace:
    """Plays `episode` through the scenario's control stack; `on_frame(observation)` sees each new
    compensated frame (a CompensatedObservation) as it is emitted."""
    from pydrake.systems.analysis import Simulator

    from lapdrake.builder import build_diagram

    built = build_diagram(scenario, episode=episode, latency_table=latency_table)
    station = built.station_system
    compensator = built.compensator
    policy = built.policy
    simulator = Simulator(built.diagram)
    simulator.set_target_realtime_rate(realtime_rate)
    context = simulator.get_mutable_context()
    compensator_context = compensator.GetMyContextFromRoot(context)
    policy_context = policy.GetMyContextFromRoot(context) if policy is not None else None
    simulator.Initialize()

    rows, chunks, last_frame, last_anchor = [], [], -1, -np.inf
    params = compensator.params
    # Past the last frame by the longest wait, so that every frame the compensator holds is emitted.
    end_s = station.duration_s + params.max_wait_s + 2 * params.update_period_s

    def collect(_t, _wall_s):  # every 1/60 s: each new compensated frame and each new chunk
        nonlocal last_frame, last_anchor
        obs = compensator.GetOutputPort("observation").Eval(compensator_context)
        if obs.frame_index != last_frame and np.isfinite(obs.time_s):
            last_frame = obs.frame_index
            rows.append(obs)
            if on_frame is not None:
                on_frame(obs)
        if policy is not None:
            chunk = policy.GetOutputPort("action_chunk").Eval(policy_context)
            if chunk.valid and chunk.anchor_time_s > last_anchor:
                last_anchor = chunk.anchor_time_s
                chunks.append(chunk)

    outcome = run_chunks(simulator, end_s, chunk_s=1.0 / 60.0, on_chunk=collect, catch_interrupt=False)
    if outcome.ended_by != DURATION:
        raise RuntimeError(f"the replay ended at t = {outcome.time_s:.2f} s: {outcome.ended_by}")
    n_obs = len(rows)
    return ReplayTrace(
        time_s=np.array([r.time_s for r in rows], float),
        frame_index=np.array([r.frame_index for r in rows], int),
        observation=np.array([r.obs for r in rows], float).reshape(n_obs, -1),
        tip_state=np.array([r.tip_state for r in rows], float).reshape(n_obs, len(ARMS), 4),
        valid=np.array([r.valid for r in rows], bool),
        policy_time_s=np.array([c.anchor_time_s for c in chunks], float),
        policy_actions=np.array([c.actions for c in chunks], float).reshape(len(chunks), CHUNK_LENGTH, NUM_ACTIONS))


def export_with_policy(episode: Episode, scenario: Scenario, out_path, table, params) -> Path:
    """The episode's training pairs (lapdrake.corpus.export) with the policy's open-loop actions beside the
    recorded ones: `policy_actions` (N, CHUNK_LENGTH, n_actions), NaN on frames the policy skipped."""
    from lapdrake.corpus.export import export_arrays, write_npz_atomically
    out_path = Path(out_path)
    arrays = export_arrays(episode, table, params, out_dir=out_path.parent)
    trace = replay_episode(scenario, episode, latency_table=table)
    arrays["policy_actions"] = trace.policy_actions_per_frame(arrays["t"]).astype(np.float32)
    return write_npz_atomically(out_path, arrays)


# Where the replayed shafts are drawn: the demonstration trocars are not registered (labels do not need
# them), so each arm gets a nominal one.
DISPLAY_TROCARS_W = {"left": np.array([0.0, -0.06, 0.12]), "right": np.array([0.0, 0.06, 0.12])}
SHAFT_RADIUS_M = 0.0025


def replay_in_meshcat(episode: Episode, table, meshcat, align=None,
                      realtime_rate: float = 1.0, video: bool = True, policy: Path | None = None) -> int:
    """Plays an episode through the replay diagram (lapdrake.replay) and draws the shafts; returns frames shown."""
    from pydrake.geometry import Cylinder, Rgba, Sphere
    from pydrake.math import RigidTransform

    from lapdrake.corpus.align import AlignParams
    from lapdrake.corpus.export import params_for_episode
    from lapdrake.geometry import rotation_from_trocar

    align = align or AlignParams()

    scenario = replay_scenario(video=video, policy=policy, invert_lag=align.invert_lag)
    shaft = params_for_episode(episode, align=align).shaft_length_m
    colors = {"left": Rgba(0.2, 0.6, 0.9, 1.0), "right": Rgba(0.9, 0.5, 0.2, 1.0)}
    for i, arm in enumerate(ARMS):
        meshcat.SetObject(f"/replay/{arm}/shaft", Cylinder(SHAFT_RADIUS_M, shaft[i]), colors[arm])
        meshcat.SetObject(f"/replay/{arm}/trocar", Sphere(0.006), Rgba(0.5, 0.5, 0.5, 0.6))
        meshcat.SetTransform(f"/replay/{arm}/trocar", RigidTransform(DISPLAY_TROCARS_W[arm]))
    shown = [0]

    def draw(obs):
        if not obs.valid:
            return
        for i, arm in enumerate(ARMS):
            roll, depression, heading, depth = obs.tip_state[i]
            R_WE = rotation_from_trocar(roll, depression, heading)
            # The shaft spans board (depth − ℓ along s) to tip (depth along s) about the trocar.
            center = DISPLAY_TROCARS_W[arm] + (depth - 0.5 * shaft[i]) * R_WE.col(2)
            meshcat.SetTransform(f"/replay/{arm}/shaft", RigidTransform(R_WE, center))
        shown[0] += 1

    replay_episode(scenario, episode, latency_table=table, realtime_rate=realtime_rate, on_frame=draw)
    return shown[0]


@dataclasses.dataclass
class BatchReport:
    done: int
    total: int
    skipped: list          # (episode name, reason)
    removed: list          # stale exports removed (lapdrake.replay.remove_stale_exports)
    seconds: float
    repaired: list = dataclasses.field(default_factory=list)  # (episode name, repairs on reading)


def replay_batch(sources, *, table=None, export=None, policy=None, meshcat=None, invert_lag: bool = False,
                 realtime_rate: float = 1.0, video: bool = True, progress: bool = True,
                 table_of=None) -> BatchReport:
    """Every episode of `sources` (lapdrake.corpus.discover.episode_sources): the quality filters
    (docs/design.md §9), then `export` (OUT/<episode>.npz training pairs; with `policy`, its open-loop actions
    beside the recorded ones) and/or Meshcat playback. `table` is the latency table (default: each
    episode generation's shipped one); `table_of(table)` transforms the table used for each episode (e.g.
    an ablation without latency matching). A bad episode is reported with its reason and skipped; the
    batch goes on. Exports of this corpus's episodes that were not written this time are removed."""
    import sys
    import time

    from tqdm import tqdm

    from lapdrake.corpus.align import AlignParams
    from lapdrake.corpus.episode import CorpusError
    from lapdrake.corpus.export import export_episode, export_path, params_for_episode
    from lapdrake.corpus.quality import check_episode
    from lapdrake.latency import default_latency_table

    align = AlignParams(invert_lag=invert_lag)
    done, skipped, written, repaired = 0, [], set(), []
    start = time.perf_counter()
    for source in tqdm(sources, desc="replay", unit="episode", file=sys.stderr, disable=not progress):
        try:
            episode = source.load()
            report = check_episode(episode)
            if not report.ok:
                skipped.append((source.name, str(report)))
                continue
            if episode.metadata.get("repairs"):
                repaired.append((source.name, list(episode.metadata["repairs"])))
            episode_table = table or default_latency_table(episode.generation)
            if table_of is not None:
                episode_table = table_of(episode_table)
            params = params_for_episode(episode, align=align)
            if export is not None:
                out = export_path(export, source.name)
                if policy is not None:
                    scenario = replay_scenario(video=video, policy=policy, invert_lag=invert_lag)
                    export_with_policy(episode, scenario, out, episode_table, params)
                else:
                    export_episode(episode, episode_table, out, params)
                written.add(out.resolve())
            if meshcat is not None:
                replay_in_meshcat(episode, episode_table, meshcat, align, realtime_rate, video=video, policy=policy)
            done += 1
        except Exception as e:  # A bad episode must never end the batch: report it and go on.
            first = str(e).splitlines()[0][:200] if str(e) else ""
            skipped.append((source.name, first if isinstance(e, CorpusError) else
                            f"{source.path}: {type(e).__name__}: {first}"))
    removed = remove_stale_exports(export, [s.name for s in sources], written) if export is not None else []
    return BatchReport(done, len(sources), skipped, removed, time.perf_counter() - start, repaired)


def remove_stale_exports(out_dir, names, written) -> list:
    """Removes the .npz of episodes of this corpus that an earlier export wrote and this one did not (they
    are now skipped); files that belong to no episode of the corpus are left alone. Returns the removed."""
    from lapdrake.corpus.episode import CorpusError
    from lapdrake.corpus.export import export_path
    removed = []
    for name in names:
        try:
            path = export_path(out_dir, name)
        except CorpusError:
            continue
        if path.exists() and path.resolve() not in written:
            path.unlink()
            removed.append(Path(path))
    return removed
