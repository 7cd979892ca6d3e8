"""`lapdrake evaluate`: the paper's closed-loop protocol, one Ray task per episode.

Each episode is `lapdrake.simulation.run_episode(scenario, seed, duration_s)`: the task builds the one
diagram (`build_diagram`) in its own process and runs it, so episodes are independent and the result of
a seed does not depend on which worker ran it, nor on how many there were (every source of randomness is
the seed's Context). The driver alone writes, as each task finishes:

    OUT/evaluation.json            what is evaluated (driver, checkpoint, phase, duration) and its fingerprint
    OUT/episodes/seed_<seed>.json  {"seed", "fingerprint", "episode": <simulate's episode object>, "task": {...}}
    OUT/summary.json               the `lapdrake simulate` summary (`episodes`) + counts, Wilson 95 %, full approach
    OUT/timeline.png               one row per episode, each stage's time, violations marked

Every file is written to a temporary name and renamed, so a stopped evaluation leaves only whole files.
Resumable: an episode whose file is there (with the same fingerprint) is not run again. The fingerprint
hashes the scenario (as loaded, with the policy and phase options applied), the episode duration and the
contents of the checkpoints it names; an OUT holding an evaluation with another fingerprint is refused,
so two configurations never mix in one summary.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import socket
import sys
import time
from pathlib import Path

from lapdrake.evaluation import stats
from lapdrake.tasks import Cluster, Resources, TaskFailed, TaskPool
from lapdrake.scenario import Scenario

PHASES = ("oracle", "manual", "tcn")


class EvaluationError(ValueError):
    """An evaluation that cannot start (bad options, an OUT holding another configuration)."""


def configure(scenario: Scenario, policy: str | None = None, phase: str | None = None,
              phase_checkpoint: str | None = None, latency_faithful: bool | None = None) -> Scenario:
    """A copy of `scenario` driven by `policy` (a checkpoint; None: the scripted surgeon) and `phase`;
    `latency_faithful` (unless None) turns the SimStation's station.latency_faithful on or off."""
    overrides = {}
    if latency_faithful is not None:
        if getattr(scenario.station, "latency_faithful", None) is None:
            raise EvaluationError("--latency-faithful: the scenario's station is not a SimStation")
        overrides["station.latency_faithful.enabled"] = bool(latency_faithful)
    if policy:
        if not Path(policy).is_file():
            raise EvaluationError(f"--policy {policy}: no such checkpoint file")
        from lapdrake.learning.policy import load_checkpoint
        load_checkpoint(policy)  # read once here: a bad file is refused before any episode runs
        overrides.update({"control.driver": "policy", "control.policy_checkpoint": str(Path(policy).resolve())})
    if phase:
        if phase not in PHASES:
            raise EvaluationError(f"--phase {phase!r}: expected one of {', '.join(PHASES)}")
        overrides["control.phase_source"] = phase
    if phase_checkpoint:
        if not Path(phase_checkpoint).is_file():
            raise EvaluationError(f"--phase-ckpt {phase_checkpoint}: no such checkpoint file")
        from lapdrake.learning.phase_tcn import load_phase_predictor
        load_phase_predictor(phase_checkpoint)  # a bad file is refused before any episode runs
        overrides["control.phase_checkpoint"] = str(Path(phase_checkpoint).resolve())
    s = scenario.with_overrides(overrides)
    if s.control.driver == "policy" and s.control.phase_source == "tcn" and not s.control.phase_checkpoint:
        raise EvaluationError("--phase tcn needs --phase-ckpt (a TCN phase predictor, lapdrake train-phase)")
    return s


def _file_digest(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def describe(scenario: Scenario, duration_s: float) -> dict:
    """What is evaluated, in words and as a fingerprint (scenario, duration, checkpoint contents)."""
    c = scenario.control
    policy = c.policy_checkpoint if c.driver == "policy" else None
    phase_ckpt = c.phase_checkpoint if policy and c.phase_source == "tcn" else None
    replay = c.replay_trajectory if policy and c.baseline == "open_loop_replay" else None
    h = hashlib.sha256(repr(scenario).encode())
    h.update(repr(float(duration_s)).encode())
    for path in (policy, phase_ckpt, replay):
        if path:
            h.update(_file_digest(path).encode())
    return {
        "driver": c.driver,
        "policy_checkpoint": policy,
        "baseline": (c.baseline or None) if policy else None,
        "replay_trajectory": replay,
        "phase_source": c.phase_source if policy else None,
        "phase_checkpoint": phase_ckpt,
        "duration_s": float(duration_s),
        "fingerprint": h.hexdigest()[:16],
    }


def episode_path(out_dir: Path, seed: int) -> Path:
    return Path(out_dir) / "episodes" / f"seed_{int(seed):04d}.json"


def write_json_atomic(path: Path, obj) -> None:
    """Writes JSON to a temporary name beside `path` and renames it: readers see no half-written file."""
    from lapdrake.atomic_files import write_text_atomically
    write_text_atomically(path, json.dumps(obj, indent=2))


def _process_started_unix() -> float | None:
    """When this process started (Unix time, from /proc: Linux only), or None."""
    try:
        ticks = int(Path("/proc/self/stat").read_text().rpartition(")")[2].split()[19])
        boot = next(float(line.split()[1]) for line in Path("/proc/stat").read_text().splitlines()
                    if line.startswith("btime"))
        return boot + ticks / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, StopIteration):
        return None


def episode_task(scenario: Scenario, seed: int, duration_s: float, profile: bool = False) -> dict:
    """One protocol episode, as a task runs it: the episode summary and where and how long it ran;
    with `profile`, also where its wall time went (lapdrake.profiling.SystemProfiler's report, shares of
    the episode's simulation wall time)."""
    started_unix = time.time()
    t0 = time.perf_counter()
    from lapdrake.profiling import run_profiled
    from lapdrake.simulation import run_episode

    phases = {}
    t_import = time.perf_counter()
    episode, report = run_profiled(lambda: run_episode(scenario, seed, duration_s, timings=phases),
                                   lambda e: e["wall_s"], profile)
    wall = time.perf_counter() - t0
    # Where the task's wall went: imports (a worker's first task pays pydrake's), build_diagram, the
    # simulation's AdvanceTo (the episode's wall_s), and the rest (Simulator Initialize, the summary).
    phases.update(import_s=t_import - t0, advance_s=episode["wall_s"],
                  worker_started_unix=_process_started_unix(), started_unix=started_unix)
    phases["other_s"] = wall - phases["import_s"] - phases["build_s"] - phases["advance_s"]
    task = {"wall_s": wall, "host": socket.gethostname(), "pid": os.getpid(), "node": None, "phases": phases}
    if report is not None:
        task["profile"] = report
    if "ray" in sys.modules:  # in a Ray worker: which node of the cluster ran it
        import ray
        if ray.is_initialized():
            task["node"] = ray.get_runtime_context().get_node_id()
    return {"episode": episode, "task": task}


@dataclasses.dataclass
class EvaluationResult:
    summary: dict
    out_dir: Path
    ran: list            # seeds simulated by this call
    kept: list           # seeds already on disk, not run again
    failed: dict         # seed -> one-line error
    wall_s: float
    profile: object = None  # SystemProfiler merged over the episodes run, with evaluate(profile=True)


def _load_finished(out_dir: Path, seeds, fingerprint: str) -> dict:
    finished = {}
    for seed in seeds:
        path = episode_path(out_dir, seed)
        if not path.exists():
            continue
        try:
            record = json.loads(path.read_text())
        except json.JSONDecodeError:
            continue  # not ours (ours are renamed into place whole): run it again
        if record.get("fingerprint") != fingerprint:
            raise EvaluationError(f"{path} holds an episode of another configuration "
                                  f"(fingerprint {record.get('fingerprint')}, this one {fingerprint}); "
                                  "use another --out")
        finished[seed] = record
    return finished


class Evaluation:
    """One configuration's protocol in `out_dir`: the episodes still to run, and each one's record.

    `Evaluation.open` checks the options, writes the manifest (refusing an OUT of another configuration)
    and loads the episodes already written; `task(seed)` is the (function, arguments) of the episode's
    task; `record(seed, result)` writes what a task returned as it finishes; `finish()` writes the
    summary and the timeline. `evaluate` runs one; `sweep` interleaves many in one TaskPool.
    """

    def __init__(self, scenario: Scenario, out_dir: Path, seeds: list, duration_s: float, info: dict,
                 records: dict):
        self.scenario, self.out_dir, self.seeds, self.duration_s = scenario, out_dir, seeds, duration_s
        self.info, self.records = info, records
        self.kept = sorted(records)
        self.ran: list = []
        self.failed: dict = {}
        self.phases: dict = {}  # the driver's wall times (evaluate): Ray start, first result, stop, finish

    @classmethod
    def open(cls, scenario: Scenario, out_dir, episodes: int = 16, first_seed: int = 0,
             duration_s: float = 15.0) -> "Evaluation":
        if episodes < 1:
            raise EvaluationError("--episodes must be at least 1")
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise EvaluationError(f"--duration {duration_s} must be a finite number > 0")
        if first_seed < 0:
            raise EvaluationError("--seed must be non-negative")
        out_dir = Path(out_dir)
        if out_dir.exists() and not out_dir.is_dir():
            raise EvaluationError(f"--out {out_dir}: exists and is not a folder")
        info = describe(scenario, duration_s)
        manifest_path = out_dir / "evaluation.json"
        if manifest_path.exists():
            previous = json.loads(manifest_path.read_text())
            if previous.get("fingerprint") != info["fingerprint"]:
                raise EvaluationError(f"{out_dir} holds an evaluation of another configuration "
                                      f"({previous.get('driver')}, {previous.get('policy_checkpoint')}, "
                                      f"{previous.get('duration_s')} s); use another --out")
        write_json_atomic(manifest_path, info)
        seeds = list(range(first_seed, first_seed + episodes))
        return cls(scenario, out_dir, seeds, float(duration_s), info, _load_finished(out_dir, seeds, info["fingerprint"]))

    def todo(self) -> list:
        return [s for s in self.seeds if s not in self.records and s not in self.failed]

    def task(self, seed: int, profile: bool = False):
        return episode_task, (self.scenario, seed, self.duration_s, profile)

    def record(self, seed: int, result) -> None:
        if isinstance(result, TaskFailed):
            self.failed[seed] = result.message
            return
        record = {"seed": seed, "fingerprint": self.info["fingerprint"], **result}
        write_json_atomic(episode_path(self.out_dir, seed), record)
        self.records[seed] = record
        self.ran.append(seed)

    def finish(self, cluster: Cluster, wall_s: float, plot: bool = True) -> dict:
        done = [self.records[s]["episode"] for s in self.seeds if s in self.records]
        summary = {
            "episodes": done,
            "protocol": {**self.info, "episodes": len(self.seeds), "first_seed": self.seeds[0],
                         "seeds_missing": sorted(set(self.seeds) - set(self.records))},
            **stats.scored_statistics(done),
            "run": {"workers": cluster.workers, "ray_address": cluster.address,
                    "in_process": cluster.in_process, "ran": len(self.ran), "kept": len(self.kept),
                    "wall_s": wall_s, "task_wall_s": [self.records[s]["task"]["wall_s"] for s in self.ran],
                    "phases": dict(self.phases)},
        }
        write_json_atomic(self.out_dir / "summary.json", summary)
        if plot and done:
            from lapdrake.evaluation.timeline import plot_timeline
            policy = self.info["policy_checkpoint"]
            plot_timeline(done, self.out_dir / "timeline.png", duration_s=self.duration_s,
                          title=f"{self.info['driver']} {Path(policy).name if policy else ''}".strip())
        return summary


def evaluate(scenario: Scenario, out_dir, episodes: int = 16, first_seed: int = 0, duration_s: float = 15.0,
             cluster: Cluster = Cluster(), progress: bool = True, plot: bool = True,
             profile: bool = False) -> EvaluationResult:
    """Runs (or resumes) the protocol for `scenario` (already configured: `configure`) into `out_dir`.

    profile: each episode this call runs is profiled in its task (`task.profile` of its record); the
    merged profile of those episodes is written to `out_dir/profile.json` and is `result.profile`."""
    from tqdm import tqdm

    ev = Evaluation.open(scenario, out_dir, episodes, first_seed, duration_s)
    todo = ev.todo()
    t0 = time.perf_counter()
    with tqdm(total=len(ev.seeds), initial=len(ev.kept), unit="episode", disable=not progress, mininterval=0.5,
              desc=f"evaluate ({'in process' if cluster.in_process else 'Ray'})") as bar:
        if ev.kept:
            bar.write(f"{len(ev.kept)} episode(s) already in {ev.out_dir / 'episodes'}; kept")
        with TaskPool(cluster) as pool:
            ev.phases["pool_start_s"] = pool.start_s
            for seed in todo:
                pool.submit(seed, *ev.task(seed, profile), Resources(num_cpus=1))
            while pool.pending():
                seed, result = pool.next()
                ev.phases.setdefault("first_result_s", time.perf_counter() - t0)
                ev.record(seed, result)
                if isinstance(result, TaskFailed):
                    bar.write(f"seed {seed}: failed: {result.message}")
                bar.update(1)
            t_stop = time.perf_counter()
        ev.phases["pool_stop_s"] = time.perf_counter() - t_stop
    wall = time.perf_counter() - t0
    summary = ev.finish(cluster, wall, plot=plot)
    profiler = None
    if profile:
        from lapdrake.profiling import SystemProfiler
        profiler = SystemProfiler.merged(ev.records[s]["task"]["profile"] for s in ev.ran)
        profiler.write_json(ev.out_dir / "profile.json", episodes=[ev.records[s]["episode"] for s in ev.ran])
    return EvaluationResult(summary=summary, out_dir=ev.out_dir, ran=ev.ran, kept=ev.kept, failed=ev.failed,
                            wall_s=wall, profile=profiler)


def format_summary(summary: dict) -> list[str]:
    """The protocol's table in lines of text (counts of violation-free episodes, Wilson 95 %)."""
    n = summary["n"]
    if not n:
        return ["  no episode finished"]
    lines = []
    for name in (*stats.SCORED_STAGES, "full_approach", "trocar_violation", "governor_abort", "simulator_error"):
        if name not in summary["counts"]:
            continue  # a summary written before the governor record
        k = summary["counts"][name]
        if name == "simulator_error" and not k:
            continue
        lo, hi = summary["wilson95"][name]
        note = "" if name in ("trocar_violation", "governor_abort", "simulator_error") else "  (violation-free)"
        lines.append(f"  {name:16s} {k:2d}/{n}  {100 * k / n:3.0f} %  [{100 * lo:.0f}–{100 * hi:.0f} %]{note}")
    if not summary.get("episodes"):
        return lines  # counts alone (stats.protocol_statistics)
    extras = stats.closed_loop_extras(summary["episodes"])
    rcm = extras["max_rcm_error_mm"]
    lines.append(f"  peak RCM error   left {rcm['left']:.2f} / right {rcm['right']:.2f} mm (the largest); "
                 f"{extras['rcm_within_target']}/{n} episodes within {stats.RCM_TARGET_MM} mm on both arms")
    lines.append(f"  energy granted   {extras['energy_granted_s']:.2f} s per episode; "
                 f"{extras['energy_with_jaw_open_s']:.2f} s with the cutting jaw open (the most)")
    approach = stats.cut_site_approach(summary["episodes"])
    if approach["episodes"]:
        lines.append(f"  cut site         the cutting tip came within {approach['closest_mm_median']:.1f} mm of it "
                     f"(median); its jaw bit tissue in {approach['bites']}/{approach['episodes']} episodes, "
                     f"{approach['at_bite_mm_median']:.1f} mm from the site (median)")
    return lines
