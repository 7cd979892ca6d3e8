"""Runs simulated appendectomy episodes and summarises them (the library behind `lapdrake simulate`)."""

from __future__ import annotations

import contextlib
import gc
import json
import time
from pathlib import Path

import numpy as np

from pydrake.systems.analysis import Simulator

from lapdrake.builder import build_diagram
from lapdrake.contract import ARMS
from lapdrake.scenario import Scenario
from lapdrake.systems.sim.stage_monitor import STAGES
from lapdrake.atomic_files import write_text_atomically
from lapdrake.episode_runner import SIMULATOR_ERROR, run_chunks, simulator_error  # noqa: F401 (the names callers import from here)

SCORED_STAGES = STAGES[:5]


def run_episode(scenario: Scenario, seed: int, duration_s: float | None = None, meshcat=None,
                record_path: str | None = None, progress=None, realtime_rate: float = 0.0,
                timings: dict | None = None) -> dict:
    """Simulates one episode; returns its summary (the `episodes[i]` object of the summary JSON).

    A trocar violation (RCM error > control.trocar_violation_m) ends the episode early, as in the
    paper's protocol. `progress` is an optional callable(sim_time_s) for a progress bar; `timings`, a
    dict given, receives `build_s` (the wall seconds of build_diagram).
    """
    duration_s = scenario.duration_s if duration_s is None else duration_s
    t0 = time.perf_counter()
    built = build_diagram(scenario, meshcat=meshcat, seed=seed, record_path=record_path)
    if timings is not None:
        timings["build_s"] = time.perf_counter() - t0
    return simulate_built(built, seed, duration_s, progress=progress, realtime_rate=realtime_rate)


_PROGRESS_CHUNK_S = 0.1  # simulated seconds between progress reports


@contextlib.contextmanager
def quiet_garbage_collector():
    """Python's cyclic collector off the objects that exist when a run starts (gc.freeze): the built
    diagram, pydrake, numpy and torch hold millions of them, and a per-step Python system allocates
    enough to trigger a full scan of them every few milliseconds (~5 % of an episode's wall time)."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def _advance(simulator, duration_s: float, progress, on_chunk=None):
    """The episode's run to `duration_s` (lapdrake.episode_runner), in chunks of 0.1 s of simulated
    time when someone listens: `progress(t)` or the profile's `on_chunk(t, wall_s)`. The StageMonitor ends
    the episode on a trocar violation (its update returns ReachedTermination); a per-step monitor callback
    would be Python at the plant's rate."""
    def report(t, wall_s):
        if on_chunk is not None:
            on_chunk(t, wall_s)
        if progress is not None:
            progress(t)

    chunked = progress is not None or on_chunk is not None
    return run_chunks(simulator, duration_s, chunk_s=_PROGRESS_CHUNK_S if chunked else None,
                      on_chunk=report if chunked else None, catch_interrupt=False)


def _profile_timeline(built, seed: int, context):
    """The active SystemProfiler's per-chunk recorder for this episode, or None (no profiler, or no
    simulated plant to count contacts in)."""
    from lapdrake.profiling import SystemProfiler, plant_contacts

    profiler = SystemProfiler.active()
    if profiler is None or built.station is None:
        return None
    plant = built.station.plant
    plant_context = plant.GetMyContextFromRoot(context)
    return lambda t, wall: profiler.record_chunk(seed, t, wall, plant_contacts(plant, plant_context))


def simulate_built(built, seed: int, duration_s: float, context=None, progress=None,
                   realtime_rate: float = 0.0) -> dict:
    """Simulates one episode of an already built diagram (in `context`, default a new default Context)."""
    diagram = built.diagram
    simulator = Simulator(diagram, context) if context is not None else Simulator(diagram)
    context = simulator.get_mutable_context()
    simulator.set_target_realtime_rate(realtime_rate)
    simulator.Initialize()
    wall0 = time.perf_counter()
    with quiet_garbage_collector():
        # Drake's errors end the episode as "simulator error: …"; a Python system's own exceptions keep
        # their types; Ctrl-C propagates to the CLI (exit 130) as before.
        ended_by = _advance(simulator, duration_s, progress, _profile_timeline(built, seed, context)).ended_by
    wall = time.perf_counter() - wall0
    sim_s = context.get_time()
    if built.recorder is not None:
        built.recorder.close(ended_by=ended_by, sim_s=sim_s)
    log = built.output(context, "energy_log")
    energy = {"granted_s": float(log.granted_s), "granted_with_jaw_open_s": float(log.granted_with_jaw_open_s),
              "denials": {reason: int(n) for reason, n in log.denial_counts}}
    summary = episode_summary(lambda name: built.output(context, name), seed, sim_s, wall, ended_by, energy,
                              governor_status(built, context))
    surgeon = built.scripted_surgeon
    if surgeon is not None and surgeon.plan_in(surgeon.GetMyContextFromRoot(context)).reaim is not None:
        # cut_aim "look": the shift the look applied, seen − modelled site + the aim correction (None: no look).
        offset = surgeon.cut_reaim(surgeon.GetMyContextFromRoot(context))
        summary["surgeon_cut_reaim_mm"] = None if offset is None else [float(x * 1e3) for x in offset]
    return summary


def governor_status(built, root_context) -> dict:
    """Per arm, each SafetyGovernor's status at the end: {mode, reason, since_s}. An ABORT is latched, so
    a governor that aborted at any time during the episode still says so here."""
    out = {}
    for arm in ARMS:
        if built.has_output(f"{arm}_governor_status"):
            status = built.output(root_context, f"{arm}_governor_status")
            out[arm] = {"mode": str(status.mode), "reason": str(status.reason), "since_s": float(status.since_s)}
    return out


def episode_summary(read_monitor, seed: int, sim_s: float, wall_s: float, ended_by: str,
                    energy: dict, governor: dict | None = None) -> dict:
    """One episode of the summary schema (`episodes[i]`), from the StageMonitor's outputs now
    (`read_monitor(port_name)`: stages, stage_times, max_rcm_error, grasp_depth, cut_site_approach), the energy record
    ({granted_s, granted_with_jaw_open_s, denials}) and the governors' final status (governor_status);
    `lapdrake simulate` and `lapdrake sim-driver` write it."""
    flags = read_monitor("stages")
    times = read_monitor("stage_times")
    rcm = read_monitor("max_rcm_error")
    depth = read_monitor("grasp_depth")
    closest, closest_at, at_bite = read_monitor("cut_site_approach")
    return {
        "seed": int(seed),
        "stages": {name: bool(flags[i] > 0.5) for i, name in enumerate(SCORED_STAGES)},
        "stage_times_s": {name: times[name] for name in SCORED_STAGES},
        "trocar_violation": bool(flags[STAGES.index("trocar_violation")] > 0.5),
        "max_rcm_error_mm": {arm: float(rcm[i] * 1e3) for i, arm in enumerate(ARMS)},
        "grasp_depth_mm": {arm: float(depth[i] * 1e3) for i, arm in enumerate(ARMS)},
        # How near the cutting tip came to the cut site (None: it never did / its jaw never held tissue).
        "cut_site_approach": {"closest_mm": _reading_or_none(closest), "closest_at_s": _reading_or_none(closest_at, 1.0),
                              "at_bite_mm": _reading_or_none(at_bite)},
        "energy": energy,
        "governor": governor or {},
        "sim_s": float(sim_s),
        "wall_s": float(wall_s),
        "realtime_factor": float(sim_s / wall_s) if wall_s > 0 else float("inf"),
        "ended_by": ended_by,
    }


def _reading_or_none(value: float, scale: float = 1e3):
    """A finite reading scaled (m to mm by default), None where there is none (NaN, inf, a negative time)."""
    return float(value * scale) if np.isfinite(value) and value >= 0 else None


def run_episodes(scenario: Scenario, seeds, duration_s=None, meshcat=None, record_path=None,
                 show_progress: bool = True, one_diagram: bool = False) -> dict:
    """Runs several episodes with a progress bar over total simulated time; returns the summary.

    one_diagram: build the diagram once (with the first seed: it fixes the appendix) and run each
    episode in a Context seeded by `diagram.SetRandomContext(context, RandomGenerator(seed))`, which
    draws the logger noise and the surgeon's variability (builder.build_diagram's random_episodes).
    """
    from tqdm import tqdm
    from pydrake.common import RandomGenerator

    duration_s = scenario.duration_s if duration_s is None else duration_s
    seeds = list(seeds)
    episodes = []
    with tqdm(total=duration_s * len(seeds), unit="sim s", disable=not show_progress, mininterval=0.5,
              bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} sim s [{elapsed}<{remaining}]") as bar:
        for k, seed in enumerate(seeds):
            bar.set_description(f"episode {k + 1}/{len(seeds)} seed {seed}")
            base = bar.n

            def progress(t, base=base):
                # The monitor runs every plant step; tqdm.update rate-limits the redraws itself.
                step = min(base + t, bar.total) - bar.n
                if step >= 0.05:
                    bar.update(step)

            path = None
            if record_path:
                path = record_path if len(seeds) == 1 else str(Path(record_path).with_suffix("")) + f"_seed{seed}.mcap"
            if one_diagram:
                if k == 0:
                    built = build_diagram(scenario, meshcat=meshcat, seed=seed, random_episodes=True)
                context = built.diagram.CreateDefaultContext()
                built.diagram.SetRandomContext(context, RandomGenerator(int(seed)))
                episodes.append(simulate_built(built, seed, duration_s, context=context, progress=progress))
            else:
                episodes.append(run_episode(scenario, seed, duration_s, meshcat=meshcat, record_path=path,
                                            progress=progress))
            bar.update(base + duration_s - bar.n)
    return {"episodes": episodes}


def write_summary(summary: dict, path) -> None:
    write_text_atomically(path, json.dumps(summary, indent=2))
