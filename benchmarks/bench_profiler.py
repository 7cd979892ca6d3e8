"""What `lapdrake simulate --profile` costs, and where an episode's wall time goes.

Runs the same scripted episode (seed, duration) alternately without and with the SystemProfiler,
interleaved so that a change of the machine's load hits both; reports the median wall times, their
ratio (the profiler's overhead; target < 5 %), the machine's load, and the profile's top shares.

Usage: python benchmarks/bench_profiler.py [--duration 2] [--repeats 3] [--seed 0] [--out r.json]
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np

from lapdrake.profiling import SystemProfiler
from lapdrake.scenario import load_scenario
from lapdrake.simulation import run_episode


def _steal() -> float:
    fields = [float(x) for x in open("/proc/stat").readline().split()[1:]]
    return fields[7] / sum(fields) if len(fields) > 7 else float("nan")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=2.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    scenario = load_scenario()
    plain, profiled, profiles = [], [], []
    loads = []
    for _ in range(args.repeats):
        for with_profiler in (False, True):
            loads.append(open("/proc/loadavg").read().split()[0])
            t0 = time.perf_counter()
            if with_profiler:
                with SystemProfiler() as profiler:
                    run_episode(scenario, args.seed, args.duration)
                profiled.append(time.perf_counter() - t0)
                profiles.append(profiler.report())
            else:
                run_episode(scenario, args.seed, args.duration)
                plain.append(time.perf_counter() - t0)
    ratio = float(np.median(profiled) / np.median(plain))
    last = profiles[-1]
    result = {"duration_s": args.duration, "repeats": args.repeats,
              "wall_s_plain": plain, "wall_s_profiled": profiled,
              "median_plain_s": float(np.median(plain)), "median_profiled_s": float(np.median(profiled)),
              "overhead_ratio": ratio, "loadavg_1min": loads, "cpu_steal_fraction_since_boot": _steal(),
              "python_share": last["python_share"], "remainder_share": last["remainder_share"],
              "top_systems": last["systems"][:12]}
    print(f"profiler overhead: median {result['median_profiled_s']:.1f} s vs {result['median_plain_s']:.1f} s "
          f"= ×{ratio:.3f}; load {loads}")
    print(f"Python systems {100 * last['python_share']:.1f} %, remainder (plant, C++) "
          f"{100 * last['remainder_share']:.1f} %")
    for row in last["systems"][:12]:
        print(f"  {row['system'][-40:]:40s} {row['kind']:7s} {100 * row['share']:5.1f} %")
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
