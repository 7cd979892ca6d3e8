"""Speed-up of the simulated appendectomy against an older checkout: equal episodes, side by side, interleaved.

    python benchmarks/bench_speedup.py --baseline /tmp/base [--baseline-python /tmp/basevenv/bin/python]
        [--seeds 1 2] [--repeats 2] [--duration 8] [--policy CKPT.pt [--policy-only]]
        [--no-plant-rows] [--no-profiled-rows] [--out benchmarks/results/speedup.json]

`--baseline` is a git worktree of the code before the change (e.g. `git worktree add /tmp/base 9b068c6`);
each side runs in a fresh subprocess of its own interpreter (`--baseline-python`, `--current-python`:
default each checkout's `.venv/bin/python`, else this interpreter) with cwd and PYTHONPATH at its
checkout, so each side imports its own lapdrake (every row records which file it imported).

Like for like: both sides run the same episodes, the default scenario (diagrams/sim.yaml) with the
scripted surgeon's plan built for the scenario's own duration (15 s) and simulated for `--duration`
seconds. The default 8 s stops before the cut (~9 s) and any release after it, so even two checkouts
whose surgeons differ after the cut (5e5e1db holds the clamp, later ones let go) run the same plan.
Every row records a fingerprint of the plan (the waypoints, energy intervals, phase boundaries and
tremor, rounded to 1e-9) and the scored outcome; the summary says whether the plans and the outcomes
(stages, stage times, peak RCM, grasp depth, energy, ending) agree between the sides, and lists any
difference.

Order, for every repeat and seed: baseline then current on even repeats, current then baseline on odd
ones (ABBA: a slow minute falls on both sides), then, unless --no-profiled-rows, current under
lapdrake.profiling.SystemProfiler (per-system shares); with --policy the same pair with that checkpoint
driving (oracle phase; --policy-only: these rows alone); unless --no-plant-rows, the current checkout's
plant alone (benchmarks/bench_realtime: recorded commands replayed, and commands held).

Every row reports the simulated seconds, the wall time of `Simulator.AdvanceTo` (build excluded), the
real-time factor, the process CPU time, and the machine's load: /proc/loadavg before and after and the
steal share of /proc/stat over the run. The speed-up is the median over seeds of the per-seed ratio of
median walls (baseline / current); the median of the per-pair ratios is given beside it.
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
import contextlib, hashlib, json, sys, time
import numpy as np
import lapdrake
from lapdrake.builder import build_diagram
from lapdrake.scenario import DEFAULT_SCENARIO, load_scenario
from lapdrake.simulation import simulate_built
seed, duration, policy, profile = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3], sys.argv[4] == "1"
scenario = load_scenario(DEFAULT_SCENARIO)
if policy:
    scenario.control.driver, scenario.control.policy_checkpoint = "policy", policy
    scenario.control.phase_source = "oracle"


def fingerprint(plan):
    if plan is None:
        return None
    h = hashlib.sha1()
    def add(x):
        h.update(np.round(np.asarray(x, float), 9).tobytes())
    for arm in sorted(plan.waypoints):
        for w in plan.waypoints[arm]:
            add([w.time_s, *w.p_WE, w.roll, w.jaw])
        for part in plan.tremor[arm]:
            add(part)
    add(np.ravel(plan.energy_intervals))
    add(plan.phase_boundaries_s)
    return h.hexdigest()


profiler = None
if profile:
    from lapdrake.profiling import SystemProfiler
    profiler = SystemProfiler()
# The profiler wraps a system's callbacks as they are declared: the diagram is built inside it.
with profiler if profiler is not None else contextlib.nullcontext():
    t_build = time.perf_counter()
    built = build_diagram(scenario, seed=seed)
    build_s = time.perf_counter() - t_build
    cpu0 = time.process_time()
    r = simulate_built(built, seed, duration)
out = {"sim_s": r["sim_s"], "wall_s": r["wall_s"], "rtf": r["realtime_factor"], "build_s": build_s,
       "cpu_s": time.process_time() - cpu0, "stages": [k for k, v in r["stages"].items() if v],
       "trocar_violation": r["trocar_violation"], "max_rcm_error_mm": r["max_rcm_error_mm"],
       "outcome": {k: r[k] for k in ("stages", "stage_times_s", "trocar_violation", "max_rcm_error_mm",
                                     "grasp_depth_mm", "energy", "ended_by")},
       "plan": fingerprint(getattr(built, "surgeon_plan", None)),
       "release_retract_m": float(getattr(scenario.control.surgeon, "release_retract_m", float("nan"))),
       "lapdrake": lapdrake.__file__}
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


def _run(python: str, checkout: Path, program: str, *args) -> dict:
    env = dict(os.environ, PYTHONPATH=str(checkout))
    load0, (total0, steal0) = _load(), _cpu_counters()
    t0 = time.perf_counter()
    proc = subprocess.run([python, "-c", program, *map(str, args)], cwd=checkout, env=env,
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


def _default_python(checkout: Path) -> str:
    venv = checkout / ".venv" / "bin" / "python"
    return str(venv) if venv.exists() else sys.executable


def _differences(a, b, path="") -> list[str]:
    """Where two outcome records differ (exact comparison), as 'key.path: a != b'."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            out += _differences(a.get(k), b.get(k), f"{path}.{k}" if path else str(k))
        return out
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def agreement(rows: list[dict], base_label: str, current_label: str, seeds) -> dict:
    """Whether every row of both labels has the same plan and outcome per seed; the differences if not."""
    plans_equal, diffs = True, {}
    for s in seeds:
        runs = [r for r in rows if r["seed"] == s and r["label"] in (base_label, current_label)]
        if not runs:
            continue
        ref = runs[0]
        plans_equal &= all(r.get("plan") == ref.get("plan") for r in runs)
        found = sorted({d for r in runs[1:] for d in
                        (f"{r['label']} repeat {r['repeat']}: {x}" for x in _differences(ref["outcome"], r["outcome"]))})
        if found:
            diffs[str(s)] = found
    return {"plans_identical": bool(plans_equal), "outcomes_identical": not diffs, "differences": diffs}


def speedup(rows: list[dict], base_label: str, current_label: str, seeds) -> dict:
    """Medians: per seed the ratio of the sides' median walls, then over seeds; the per-pair ratios."""
    def walls(label, s):
        return [r["wall_s"] for r in rows if r["label"] == label and r["seed"] == s]

    per_seed = {str(s): statistics.median(walls(base_label, s)) / statistics.median(walls(current_label, s))
                for s in seeds}
    pairs = [b / c for s in seeds for b, c in zip(walls(base_label, s), walls(current_label, s))]
    rtf = {label: statistics.median(r["rtf"] for r in rows if r["label"] == label)
           for label in (base_label, current_label)}
    wall = {label: statistics.median(r["wall_s"] for r in rows if r["label"] == label)
            for label in (base_label, current_label)}
    return {"speedup": statistics.median(per_seed.values()), "speedup_per_seed": per_seed,
            "speedup_median_of_pairs": statistics.median(pairs), "pairs": pairs,
            "median_wall_s": wall, "median_rtf": rtf}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", required=True, type=Path, help="worktree of the code before the change")
    parser.add_argument("--baseline-python", default=None, help="its interpreter (default BASELINE/.venv/bin/python)")
    parser.add_argument("--current-python", default=None, help="this checkout's (default .venv/bin/python)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeats", type=int, default=2, help="runs per side and seed, interleaved ABBA")
    parser.add_argument("--duration", type=float, default=8.0,
                        help="simulated seconds of the 15 s plan (8: before the cut and any release)")
    parser.add_argument("--policy", default=None, help="also time this checkpoint driving (both checkouts)")
    parser.add_argument("--policy-only", action="store_true", help="with --policy: only the two policy rows")
    parser.add_argument("--no-plant-rows", action="store_true", help="skip the replayed and bare plant rows")
    parser.add_argument("--no-profiled-rows", action="store_true", help="skip the profiled current rows")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "speedup.json")
    args = parser.parse_args(argv)
    if args.policy_only and not args.policy:
        parser.error("--policy-only needs --policy")
    if args.repeats < 1 or args.duration <= 0:
        parser.error("--repeats must be >= 1 and --duration > 0")
    scripted = not args.policy_only
    baseline, current = args.baseline.resolve(), REPO
    if not (baseline / "lapdrake").is_dir():
        print(f"--baseline {baseline}: no lapdrake/ checkout there", file=sys.stderr)
        return 2
    pythons = {baseline: args.baseline_python or _default_python(baseline),
               current: args.current_python or _default_python(current)}
    policy = str(Path(args.policy).resolve()) if args.policy else ""
    rows = []

    def record(label, checkout, program, seed, repeat, *extra):
        row = _run(pythons[checkout], checkout, program, seed, *extra)
        row.update(label=label, seed=seed, repeat=repeat, checkout=str(checkout), python=pythons[checkout])
        rows.append(row)
        print(f"seed {seed} r{repeat} {label:18s} rtf {row.get('rtf', row.get('replayed_rtf', float('nan'))):.3f} "
              f"wall {row.get('wall_s', float('nan')):6.1f} s  load {row['load_before'][0]:.2f}->"
              f"{row['load_after'][0]:.2f} steal {100 * row['steal_share']:.1f}%  "
              f"{row.get('stages', '')} {row.get('python_share', '')}", flush=True)

    def pair(prefix, repeat, seed, *extra):
        sides = [("baseline", baseline), ("current", current)]
        for name, checkout in (sides if repeat % 2 == 0 else sides[::-1]):
            record(f"{name}_{prefix}", checkout, _EPISODE, seed, repeat, args.duration, *extra)

    for repeat in range(args.repeats):
        for seed in args.seeds:
            if scripted:
                pair("full", repeat, seed, "", "0")
                if not args.no_profiled_rows:
                    record("current_profiled", current, _EPISODE, seed, repeat, args.duration, "", "1")
            if policy:
                pair("policy", repeat, seed, policy, "0")
            if scripted and not args.no_plant_rows and repeat == 0:
                record("current_plant", current, _PLANT, seed, repeat, args.duration)

    summary = {}
    if scripted:
        summary["scripted"] = {**speedup(rows, "baseline_full", "current_full", args.seeds),
                               **agreement(rows, "baseline_full", "current_full", args.seeds)}
        if not args.no_profiled_rows:
            summary["python_share_current"] = statistics.median(r["python_share"] for r in rows
                                                                if r["label"] == "current_profiled")
    if policy:
        summary["policy"] = {**speedup(rows, "baseline_policy", "current_policy", args.seeds),
                             **agreement(rows, "baseline_policy", "current_policy", args.seeds)}
    if scripted and not args.no_plant_rows:
        summary["rtf_current_replayed_plant"] = statistics.median(r["replayed_rtf"] for r in rows
                                                                  if r["label"] == "current_plant")
        summary["rtf_current_bare_plant"] = statistics.median(r["bare_rtf"] for r in rows
                                                              if r["label"] == "current_plant")
    result = {"baseline": str(baseline), "current": str(current), "pythons": {str(k): v for k, v in pythons.items()},
              "seeds": args.seeds, "repeats": args.repeats, "duration_s": args.duration,
              "nproc": os.cpu_count(), "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
              "argv": sys.argv[1:] if argv is None else list(argv), "summary": summary, "rows": rows}
    write_result(args.out, result, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
