"""What building the diagram costs per episode, against seeding a Context of one built diagram.

    python benchmarks/bench_build.py [--episodes 16] [--policy CKPT]

Per-episode build (the protocol's default: the appendix pose and stiffness are build-time in Drake):
build_diagram(seed) + a default Context + Simulator.Initialize. One diagram (build_diagram(...,
random_episodes=True)): a new Context, SetRandomContext(RandomGenerator(seed)) + Initialize; the logger
noise and the surgeon's variability come from the Context, the appendix stays the first build's.
Interleaved, so machine load affects both alike; report /proc/loadavg with the numbers.
"""

import argparse
import statistics
import time

from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator

from lapdrake.builder import build_diagram
from lapdrake.scenario import load_scenario


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--policy", default=None)
    args = parser.parse_args()
    scenario = load_scenario()
    if args.policy:
        scenario.control.driver, scenario.control.policy_checkpoint = "policy", args.policy
    build_diagram(scenario, seed=0)  # warm up imports and parsers
    one = build_diagram(scenario, seed=0, random_episodes=True)
    rebuild, reuse = [], []
    for seed in range(args.episodes):
        t0 = time.perf_counter()
        built = build_diagram(scenario, seed=seed)
        Simulator(built.diagram).Initialize()
        t1 = time.perf_counter()
        context = one.diagram.CreateDefaultContext()
        one.diagram.SetRandomContext(context, RandomGenerator(seed))
        Simulator(one.diagram, context).Initialize()
        t2 = time.perf_counter()
        rebuild.append(t1 - t0)
        reuse.append(t2 - t1)
    with open("/proc/loadavg") as f:
        load = f.read().split()[:3]
    print(f"{args.episodes} episodes, driver {scenario.control.driver}, load {' '.join(load)}")
    print(f"  build per episode      : median {1e3 * statistics.median(rebuild):7.1f} ms, total {sum(rebuild):.2f} s")
    print(f"  seed a Context instead : median {1e3 * statistics.median(reuse):7.1f} ms, total {sum(reuse):.2f} s")
    print(f"  saved per episode      : {1e3 * (statistics.median(rebuild) - statistics.median(reuse)):7.1f} ms")


if __name__ == "__main__":
    main()
