"""The paper's simulator protocol: 16 seeded 15 s episodes, stage counts with Wilson intervals.

    python benchmarks/bench_protocol.py [--episodes 16] [--duration 15] [--policy CKPT] [--out summary.json]
                                        [--tets RINGS SECTORS LAYERS] [--approximation sap|similar]

Scripted surgeon by default (target: all five stages without a trocar violation in ≥ 15 of 16,
peak RCM error ≤ 0.1 mm on both arms); with --policy the trained policy with the oracle phase.
"""

import argparse
import json
import statistics

import numpy as np

from lapdrake.scenario import load_scenario
from lapdrake.simulation import SCORED_STAGES, run_episodes


def wilson(k: int, n: int, z: float = 1.96):
    if n == 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--first-seed", type=int, default=0)
    parser.add_argument("--policy", default=None)
    parser.add_argument("--phase", default="oracle")
    parser.add_argument("--out", default=None)
    parser.add_argument("--tets", type=int, nargs=3, metavar=("RINGS", "SECTORS", "LAYERS"),
                        help="appendix mesh resolution (default: the scenario's)")
    parser.add_argument("--approximation", default=None, help="discrete contact approximation")
    args = parser.parse_args()
    scenario = load_scenario()
    if args.tets:
        a = scenario.station.appendix
        a.rings, a.sectors, a.layers = args.tets
    if args.approximation:
        scenario.station.contact_approximation = args.approximation
    if args.policy:
        scenario.control.driver = "policy"
        scenario.control.policy_checkpoint = args.policy
        scenario.control.phase_source = args.phase
    summary = run_episodes(scenario, range(args.first_seed, args.first_seed + args.episodes), args.duration)
    eps = summary["episodes"]
    n = len(eps)
    a = scenario.station.appendix
    print(f"{n} episodes of {args.duration:.0f} s, driver {scenario.control.driver}, appendix "
          f"{a.rings}x{a.sectors}x{a.layers}, {scenario.station.contact_approximation}")
    for stage in SCORED_STAGES:
        k = sum(1 for e in eps if e["stages"][stage] and not e["trocar_violation"])
        lo, hi = wilson(k, n)
        print(f"  {stage:14s} {k:2d}/{n}  [{100 * lo:.0f}–{100 * hi:.0f} %]  (violation-free)")
    full = sum(1 for e in eps if all(e["stages"].values()) and not e["trocar_violation"])
    viol = sum(1 for e in eps if e["trocar_violation"])
    print(f"  all five stages, no violation: {full}/{n};  trocar violations: {viol}/{n}")
    for arm in ("left", "right"):
        peaks = [e["max_rcm_error_mm"][arm] for e in eps]
        print(f"  peak RCM error {arm}: max {max(peaks):.3f} mm, median {statistics.median(peaks):.3f} mm")
    rtf = [e["realtime_factor"] for e in eps]
    print(f"  real-time factor: median {statistics.median(rtf):.3f}")
    jaw_open = sum(e["energy"]["granted_with_jaw_open_s"] for e in eps)
    print(f"  energy granted with the cutting jaw open: {jaw_open:.3f} s in total")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(summary, f, indent=2)


if __name__ == "__main__":
    main()
