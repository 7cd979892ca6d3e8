"""Where the wall time of `lapdrake evaluate --workers 2` goes, and the same protocol on two source trees.

    python benchmarks/bench_protocol_overhead.py --tree A=/tmp/base --tree B=. [--episodes 4] [--duration 15]
                                                 [--repeats 2] [--workers 2] [--out result.json]

Each run is the whole command, `lapdrake evaluate --episodes N --duration D --workers W --out TMP`, in a
fresh process whose PYTHONPATH is the tree's (its Ray workers inherit it), timed from outside: Python's
start, the CLI's imports, Ray's start, the episodes, the summary, the timeline plot and Ray's shutdown.
The trees run in turn, A B A B, so a change of machine load hits them alike (FACTS: these machines are
shared and noisy); each run records /proc/loadavg before and after and the CPU steal over it.

From summary.json: the evaluation's own wall (`run.wall_s`), each task's wall measured inside its worker
and, where the tree records them (`task.phases`, `run.phases`), the task's imports, build_diagram,
AdvanceTo and rest, and the driver's Ray start and first result. The floor of a run is its busiest
worker's summed AdvanceTo; everything above it is overhead or idle cores.

Outcome identity: every episode's summary less its wall times (stages, stage times, trocar violation,
max RCM error, grasp depth, energy, governor, sim time, ending) must be equal, to the last digit, in
every run of every tree.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

WALL_KEYS = ("wall_s", "realtime_factor")


def loadavg():
    return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]


def cpu_times():
    """(steal, total) jiffies of all CPUs, from /proc/stat."""
    fields = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    return fields[7] if len(fields) > 7 else 0, sum(fields[:8])


def outcome(episode: dict) -> dict:
    return {k: v for k, v in episode.items() if k not in WALL_KEYS}


def run_once(name: str, tree: Path, args) -> dict:
    out = Path(tempfile.mkdtemp(prefix=f"bench_overhead_{name}_"))
    code = ("import sys, lapdrake; print('lapdrake from', lapdrake.__file__, file=sys.stderr); "
            "from lapdrake.cli import main; sys.argv = ['lapdrake'] + sys.argv[1:]; sys.exit(main())")
    cmd = [sys.executable, "-c", code, "evaluate", "--episodes", str(args.episodes), "--duration",
           str(args.duration), "--workers", str(args.workers), "--out", str(out)]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    load_before, (steal0, total0) = loadavg(), cpu_times()
    t0, t0_unix = time.perf_counter(), time.time()
    proc = subprocess.run(cmd, env=env, cwd=str(tree), capture_output=True, text=True)
    wall = time.perf_counter() - t0
    steal1, total1 = cpu_times()
    source = next((line for line in proc.stderr.splitlines() if line.startswith("lapdrake from")), "?")
    if proc.returncode != 0 or str(tree) not in source:
        raise SystemExit(f"{name}: exit {proc.returncode}, {source}\n{proc.stderr[-3000:]}")
    summary = json.loads((out / "summary.json").read_text())
    records = [json.loads(p.read_text()) for p in sorted((out / "episodes").glob("seed_*.json"))]
    tasks = [r["task"] for r in records]
    advance = [r["episode"]["wall_s"] for r in records]
    by_worker: dict = {}  # pid -> [Σ task wall, Σ AdvanceTo]
    for t, a in zip(tasks, advance):
        w = by_worker.setdefault(t["pid"], [0.0, 0.0])
        w[0], w[1] = w[0] + t["wall_s"], w[1] + a
    busiest = max(by_worker.values())
    phases = [t.get("phases") for t in tasks]
    starts = [p["started_unix"] for p in phases if p]
    run = {
        "tree": name, "command_wall_s": wall, "evaluate_wall_s": summary["run"]["wall_s"],
        "driver_phases": summary["run"].get("phases"),
        "task_wall_s": [t["wall_s"] for t in tasks], "advance_s": advance,
        "task_wall_s_sum": sum(t["wall_s"] for t in tasks), "advance_s_sum": sum(advance),
        "busiest_worker_advance_s": max(w[1] for w in by_worker.values()), "workers_seen": len(by_worker),
        # what the command spent outside the tasks of the worker that finished last (start-up: Python, the
        # CLI's imports, Ray, the worker's boot; gaps between its tasks; Ray's shutdown, summary, plot)
        "outside_busiest_worker_tasks_s": wall - busiest[0],
        # and inside them, outside AdvanceTo (build_diagram, Initialize, the summary)
        "busiest_worker_in_task_overhead_s": busiest[0] - busiest[1],
        "first_task_started_after_s": (min(starts) - t0_unix) if starts else None,
        "task_phases": phases if any(phases) else None,
        "load_before": load_before, "load_after": loadavg(),
        "steal_pct": 100.0 * (steal1 - steal0) / max(1, total1 - total0),
        "outcomes": [outcome(r["episode"]) for r in records],
    }
    print(f"{name}: command {wall:.1f} s, "
          f"outside the last worker's tasks {run['outside_busiest_worker_tasks_s']:.1f} s, "
          f"its builds etc. {run['busiest_worker_in_task_overhead_s']:.1f} s, evaluate {run['evaluate_wall_s']:.1f} s, "
          f"tasks Σ {run['task_wall_s_sum']:.1f} s, AdvanceTo Σ {run['advance_s_sum']:.1f} s "
          f"(busiest worker {run['busiest_worker_advance_s']:.1f} s), load {load_before} → {run['load_after']}",
          flush=True)
    return run


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tree", action="append", required=True, help="NAME=PATH of a lapdrake source tree")
    parser.add_argument("--episodes", type=int, default=4)
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--out", default=None)
    args = parser.parse_args()
    trees = [(n, Path(p).resolve()) for n, _, p in (t.partition("=") for t in args.tree)]

    runs = []
    for repeat in range(args.repeats):
        for name, tree in trees:  # A B A B
            runs.append({**run_once(name, tree, args), "repeat": repeat})
    reference = runs[0]["outcomes"]
    identical = all(r["outcomes"] == reference for r in runs)
    median = {name: statistics.median(r["command_wall_s"] for r in runs if r["tree"] == name) for name, _ in trees}
    overhead = {name: statistics.median(r["command_wall_s"] - r["busiest_worker_advance_s"]
                                        for r in runs if r["tree"] == name) for name, _ in trees}
    outside = {name: statistics.median(r["outside_busiest_worker_tasks_s"] for r in runs if r["tree"] == name)
               for name, _ in trees}
    result = {"episodes": args.episodes, "duration_s": args.duration, "workers": args.workers,
              "repeats": args.repeats, "trees": {n: str(p) for n, p in trees},
              "median_command_wall_s": median,
              "median_overhead_above_busiest_worker_s": overhead,
              "median_outside_busiest_worker_tasks_s": outside,
              "outcomes_identical": identical, "runs": runs}
    if len(trees) == 2:
        (a, _), (b, _) = trees
        result[f"ratio_{b}_vs_{a}"] = median[b] / median[a]
    print(json.dumps({k: v for k, v in result.items() if k != "runs"}, indent=2))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2))
    if not identical:
        raise SystemExit("outcomes differ between runs")


if __name__ == "__main__":
    main()
