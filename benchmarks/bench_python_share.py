"""lapdrake's own Python in a short scripted episode, against an older checkout, interleaved (issue 23).

    python benchmarks/bench_python_share.py --baseline /tmp/base23 [--rounds 3] [--seed 1] [--duration 4]
        [--out benchmarks/results/python_share.json]

`--baseline` is a git worktree of the code before the change (`git worktree add /tmp/base23 <commit>`).
Each round runs, each in a fresh subprocess with PYTHONPATH at its checkout: the baseline episode, the
current one, then both again under lapdrake.profiling.SystemProfiler. Every row has the wall time of
the simulation (build excluded), the process CPU time, /proc/loadavg before and after and, profiled, the
Python share and its largest systems. The plain rows also record both arms' commanded joint positions
(the RCM IKs' `position_command`, every 5 ms), so the two checkouts' episodes are compared: the largest
difference is reported (issue 23 asks 1e-9). Ratios are medians over rounds of baseline / current, so
slow minutes on a shared machine cancel as far as they can.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

_EPISODE = r"""
import json, sys, time
import numpy as np
from pydrake.systems.analysis import Simulator
from lapdrake.builder import build_diagram
from lapdrake.profiling import SystemProfiler
from lapdrake.scenario import DEFAULT_SCENARIO, load_scenario
from lapdrake.simulation import quiet_garbage_collector
seed, duration, profile, out = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3] == "1", sys.argv[4]
scenario = load_scenario(DEFAULT_SCENARIO)
profiler = SystemProfiler() if profile else None

def episode():
    built = build_diagram(scenario, seed=seed)
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    iks = {arm: built.systems[f"{arm}_rcm_ik"] for arm in ("left", "right")}
    q = {arm: [] for arm in iks}
    cpu0, wall0 = time.process_time(), time.perf_counter()
    with quiet_garbage_collector():
        for k in range(int(round(duration / 0.005))):
            simulator.AdvanceTo((k + 0.5) * 0.005)   # just after the IK update at k * 5 ms
            if not profile:
                for arm, ik in iks.items():
                    q[arm].append(ik.GetOutputPort("position_command").Eval(ik.GetMyContextFromRoot(context)))
    return time.perf_counter() - wall0, time.process_time() - cpu0, q

if profile:
    with profiler:
        wall, cpu, q = episode()
else:
    wall, cpu, q = episode()
row = {"wall_s": wall, "cpu_s": cpu, "rtf": duration / wall}
if profile:
    rep = profiler.report(wall_s=wall)
    row["python_share"] = rep["python_share"]
    row["top_systems"] = [(r["system"], r["kind"], round(r["share"], 4)) for r in rep["systems"][:8]]
else:
    np.savez(out, **{arm: np.array(v) for arm, v in q.items()})
print("RESULT " + json.dumps(row))
"""


def _load() -> list[float]:
    with open("/proc/loadavg") as f:
        return [float(x) for x in f.read().split()[:3]]


def _run(checkout: Path, *args) -> dict:
    env = dict(os.environ, PYTHONPATH=str(checkout))
    load0 = _load()
    proc = subprocess.run([sys.executable, "-c", _EPISODE, *map(str, args)], cwd=checkout, env=env,
                          capture_output=True, text=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"{checkout}: run failed:\n{proc.stderr[-2000:]}")
    row = json.loads(lines[-1][len("RESULT "):])
    row.update(load_before=load0, load_after=_load())
    return row


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--baseline", required=True, type=Path)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--duration", type=float, default=4.0)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "python_share.json")
    args = parser.parse_args(argv)
    checkouts = {"baseline": args.baseline.resolve(), "current": REPO}
    rows, max_dq = [], 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            q = {}
            for label, checkout in checkouts.items():
                for profile in (False, True):
                    path = Path(tmp) / f"{label}_{r}.npz"
                    row = _run(checkout, args.seed, args.duration, int(profile), path)
                    row.update(label=label, round=r, profiled=profile)
                    rows.append(row)
                    print(f"round {r} {label:8s} {'profiled' if profile else 'plain   '} wall {row['wall_s']:6.2f} s "
                          f"cpu {row['cpu_s']:6.2f} s rtf {row['rtf']:.3f} load {row['load_before'][0]:.2f}->"
                          f"{row['load_after'][0]:.2f} {row.get('python_share', '')}", flush=True)
                    if not profile:
                        q[label] = np.load(path)
            max_dq = max([max_dq] + [float(np.max(np.abs(q["baseline"][arm] - q["current"][arm])))
                                     for arm in ("left", "right")])

    def med(label, key, profiled):
        return statistics.median(x[key] for x in rows if x["label"] == label and x["profiled"] == profiled)

    def ratio(key, profiled):
        return statistics.median(
            next(x[key] for x in rows if x["label"] == "baseline" and x["round"] == r and x["profiled"] == profiled)
            / next(x[key] for x in rows if x["label"] == "current" and x["round"] == r and x["profiled"] == profiled)
            for r in range(args.rounds))

    summary = {"wall_ratio_baseline_over_current": ratio("wall_s", False),
               "cpu_ratio_baseline_over_current": ratio("cpu_s", False),
               "python_share_baseline": med("baseline", "python_share", True),
               "python_share_current": med("current", "python_share", True),
               "max_abs_q_command_difference_rad": max_dq}
    result = {"baseline": str(checkouts["baseline"]), "seed": args.seed, "duration_s": args.duration,
              "rounds": args.rounds, "summary": summary, "rows": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
