"""Speed-up of the simulated appendectomy against an older checkout, side by side, interleaved.

    python benchmarks/bench_speedup.py --baseline ../base5e5 [--seeds 1 2] [--duration 15]
        [--policy CKPT.pt [--policy-only]] [--no-plant-rows] [--out benchmarks/results/speedup.json]

`--baseline` is a git worktree of the code before the change (e.g. `git worktree add ../base5e5 5e5e1db`).
For every seed, in this order, each run in a fresh subprocess with PYTHONPATH at its checkout:

- baseline full: the checkout's default scenario (diagrams/sim.yaml: endoscope on, default mesh), the
  scripted surgeon, one 15 s episode;
- current full, the same; then the same under lapdrake.profiling.SystemProfiler (per-system shares);
- with --policy: baseline and current with that checkpoint driving (oracle phase); with --policy-only,
  these two rows alone (and whether their outcomes — stages, peak RCM — are identical);
- unless --no-plant-rows, two rows of the current checkout's plant alone (benchmarks/bench_realtime):
  the station replaying the full run's recorded commands (same contact, no control stack) and the
  station with its commands held (no contact).

Every row reports the simulated seconds, the wall time of `Simulator.AdvanceTo` (build excluded), the
real-time factor, the process CPU time, and the machine's load beside it: /proc/loadavg before and after
and the steal share of /proc/stat over the run. Ratios are medians over seeds of per-seed ratios
(baseline wall / current wall), so slow minutes on a shared machine cancel as far as they can.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

_EPISODE = r"""
import json, sys, time
from lapdrake.scenario import DEFAULT_SCENARIO, load_scenario
from lapdrake.simulation import run_episode
seed, duration, policy, profile = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3], sys.argv[4] == "1"
scenario = load_scenario(DEFAULT_SCENARIO)
if policy:
    scenario.control.driver, scenario.control.policy_checkpoint = "policy", policy
    scenario.control.phase_source = "oracle"
cpu0 = time.process_time()
profiler = None
if profile:
    from lapdrake.profiling import SystemProfiler
    profiler = SystemProfiler()
    with profiler:
        r = run_episode(scenario, seed, duration)
else:
    r = run_episode(scenario, seed, duration)
out = {"sim_s": r["sim_s"], "wall_s": r["wall_s"], "rtf": r["realtime_factor"],
       "cpu_s": time.process_time() - cpu0, "stages": [k for k, v in r["stages"].items() if v],
       "trocar_violation": r["trocar_violation"], "max_rcm_error_mm": r["max_rcm_error_mm"]}
if profiler is not None:
    rep = profiler.report(wall_s=r["wall_s"])
    out["python_share"] = rep["python_share"]
    out["top_systems"] = [(row["system"], row["kind"], round(row["share"], 4)) for row in rep["systems"][:8]]
print("RESULT " + json.dumps(out))
"""

_PLANT = r"""
import json, sys, tempfile, os
sys.path.insert(0, os.path.join(os.getcwd(), "benchmarks"))
from bench_realtime import bare_plant_rtf, recorded_commands, replayed_plant_rtf
from lapdrake.scenario import DEFAULT_SCENARIO, load_scenario
from lapdrake.builder import build_diagram
seed, duration = int(sys.argv[1]), float(sys.argv[2])
scenario = load_scenario(DEFAULT_SCENARIO)
q0 = build_diagram(scenario, seed=seed).q0
with tempfile.TemporaryDirectory() as tmp:
    commands = recorded_commands(scenario, seed, duration, os.path.join(tmp, "run.mcap"))
replayed = replayed_plant_rtf(scenario, seed, duration, q0, commands)
bare = bare_plant_rtf(scenario, seed, duration, q0)
print("RESULT " + json.dumps({"replayed_rtf": replayed, "bare_rtf": bare}))
"""


def _cpu_counters():
    with open("/proc/stat") as f:
        fields = [float(x) for x in f.readline().split()[1:]]
    return sum(fields), fields[7] if len(fields) > 7 else 0.0  # total jiffies, steal


def _load() -> list[float]:
    with open("/proc/loadavg") as f:
        return [float(x) for x in f.read().split()[:3]]


def _run(checkout: Path, program: str, *args) -> dict:
    env = dict(os.environ, PYTHONPATH=str(checkout))
    load0, (total0, steal0) = _load(), _cpu_counters()
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", program, *map(str, args)], cwd=checkout, env=env,
                          capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    total1, steal1 = _cpu_counters()
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"{checkout}: run failed:\n{proc.stderr[-2000:]}")
    out = json.loads(lines[-1][len("RESULT "):])
    out.update(process_s=elapsed, load_before=load0, load_after=_load(),
               steal_share=(steal1 - steal0) / max(total1 - total0, 1.0))
    return out


def write_result(path: Path, result: dict, headline: dict) -> None:
    """Writes a benchmark's JSON and prints its headline figures."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(headline, indent=1))
    print(f"wrote {path}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", required=True, type=Path, help="worktree of the code before the change")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--policy", default=None, help="also time this checkpoint driving (both checkouts)")
    parser.add_argument("--policy-only", action="store_true", help="with --policy: only the two policy rows")
    parser.add_argument("--no-plant-rows", action="store_true", help="skip the replayed and bare plant rows")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "speedup.json")
    args = parser.parse_args(argv)
    if args.policy_only and not args.policy:
        parser.error("--policy-only needs --policy")
    scripted = not args.policy_only
    baseline, current = args.baseline.resolve(), REPO
    policy = str(Path(args.policy).resolve()) if args.policy else ""
    rows = []

    def record(label, checkout, program, *extra):
        row = _run(checkout, program, *extra)
        row.update(label=label, seed=seed)
        rows.append(row)
        print(f"seed {seed} {label:18s} rtf {row.get('rtf', row.get('replayed_rtf', float('nan'))):.3f} "
              f"wall {row.get('wall_s', float('nan')):6.1f} s  load {row['load_before'][0]:.2f}->"
              f"{row['load_after'][0]:.2f} steal {100 * row['steal_share']:.1f}%  "
              f"{row.get('stages', '')} {row.get('python_share', '')}", flush=True)

    for seed in args.seeds:
        if scripted:
            record("baseline_full", baseline, _EPISODE, seed, args.duration, "", "0")
            record("current_full", current, _EPISODE, seed, args.duration, "", "0")
            record("current_profiled", current, _EPISODE, seed, args.duration, "", "1")
        if policy:
            record("baseline_policy", baseline, _EPISODE, seed, args.duration, policy, "0")
            record("current_policy", current, _EPISODE, seed, args.duration, policy, "0")
        if scripted and not args.no_plant_rows:
            record("current_plant", current, _PLANT, seed, args.duration)

    def wall(label, seed):
        return next(r["wall_s"] for r in rows if r["label"] == label and r["seed"] == seed)

    summary = {}
    if scripted:
        summary = {"speedup_full": statistics.median(wall("baseline_full", s) / wall("current_full", s)
                                                    for s in args.seeds),
                   "rtf_baseline_full": statistics.median(r["rtf"] for r in rows if r["label"] == "baseline_full"),
                   "rtf_current_full": statistics.median(r["rtf"] for r in rows if r["label"] == "current_full"),
                   "python_share_current": statistics.median(r["python_share"] for r in rows
                                                             if r["label"] == "current_profiled")}
    if policy:
        def outcome(label, seed):
            row = next(r for r in rows if r["label"] == label and r["seed"] == seed)
            return row["stages"], row["trocar_violation"], row["max_rcm_error_mm"]

        summary["policy_outcomes_identical"] = all(outcome("baseline_policy", s) == outcome("current_policy", s)
                                                   for s in args.seeds)
        summary["speedup_policy"] = statistics.median(wall("baseline_policy", s) / wall("current_policy", s)
                                                      for s in args.seeds)
        summary["rtf_current_policy"] = statistics.median(r["rtf"] for r in rows if r["label"] == "current_policy")
    if scripted and not args.no_plant_rows:
        summary["rtf_current_replayed_plant"] = statistics.median(r["replayed_rtf"] for r in rows
                                                                  if r["label"] == "current_plant")
        summary["rtf_current_bare_plant"] = statistics.median(r["bare_rtf"] for r in rows
                                                              if r["label"] == "current_plant")
    result = {"baseline": str(baseline), "seeds": args.seeds, "duration_s": args.duration,
              "nproc": os.cpu_count(), "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
              "summary": summary, "rows": rows}
    write_result(args.out, result, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
