"""Scaling of `lapdrake evaluate`: the same seeds with 1 and 2 workers, interleaved, on this machine.

    python benchmarks/bench_evaluate_scaling.py [--episodes 16] [--duration 15] [--seed 0] [--repeats 1]
                                                [--policy CKPT] [--phase oracle] [--out result.json]
                                                [--configs in_process ray_x1 ray_x2]

Issue 11's target: 16 episodes with 2 workers take ≤ 0.55 × the wall time of 1 worker on the 2-core
machine. Three configurations run in turn, each repeat in a rotated order so a change of machine load
hits them alike (FACTS: these machines are shared and noisy; measure side by side, report the load):

- `in process`: --workers 1, no Ray at all (the baseline the target compares with);
- `ray x1`:     a local Ray with 1 CPU, so `ray x1` − `in process` is what Ray costs per task;
- `ray x2`:     a local Ray with 2 CPUs.

Ray's start-up (ray.init) is timed apart and not in the evaluation's wall time. Per-task overhead is
(evaluation wall − Σ task wall) / episodes for `ray x1`, where a task's wall is measured inside the worker
(run_episode: build + simulate); it holds the task's scheduling, the worker's first import of lapdrake
and the result's transfer. Also reported: the load average and the CPU steal over each run
(/proc/loadavg, /proc/stat), and whether every configuration gave the same stage counts.
"""

import os

# The same threads in every configuration: Ray tasks run with one BLAS/OpenMP thread (engine._TASK_ENV),
# so the in-process baseline must too, or it competes with itself on a 2-core machine. Set before numpy.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from lapdrake.tasks import Cluster  # noqa: E402
from lapdrake.evaluation.evaluate import configure, evaluate  # noqa: E402
from lapdrake.scenario import load_scenario  # noqa: E402

CONFIGS = (("in process", 1, False), ("ray x1", 1, True), ("ray x2", 2, True))
_RAY_ENV = {"env_vars": {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}


def cpu_times():
    """(steal, total) jiffies of all CPUs, from /proc/stat."""
    fields = [int(x) for x in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    return fields[7] if len(fields) > 7 else 0, sum(fields[:8])


def loadavg():
    return [float(x) for x in Path("/proc/loadavg").read_text().split()[:3]]


def run_config(scenario, name, workers, use_ray, args):
    init_s = 0.0
    if use_ray:
        import ray
        t0 = time.perf_counter()
        ray.init(address="local", num_cpus=workers, include_dashboard=False, log_to_driver=False,
                 runtime_env=_RAY_ENV)
        init_s = time.perf_counter() - t0
    steal0, total0 = cpu_times()
    load0 = loadavg()
    try:
        with tempfile.TemporaryDirectory(prefix="bench_eval_") as out:
            result = evaluate(scenario, out, episodes=args.episodes, first_seed=args.seed,
                              duration_s=args.duration, cluster=Cluster(workers=workers, address=None)
                              if use_ray else Cluster(workers=1), progress=False, plot=False)
    finally:
        if use_ray:
            import ray
            ray.shutdown()
    steal1, total1 = cpu_times()
    s = result.summary
    task_s = s["run"]["task_wall_s"]
    return {"config": name, "workers": workers, "ray": use_ray, "wall_s": result.wall_s, "ray_init_s": init_s,
            "task_wall_s_sum": sum(task_s), "task_wall_s_median": statistics.median(task_s),
            "overhead_per_task_s": (result.wall_s * workers - sum(task_s)) / len(task_s),
            "counts": s["counts"], "load_before": load0, "load_after": loadavg(),
            "steal_pct": 100.0 * (steal1 - steal0) / max(1, total1 - total0), "failed": result.failed}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=16)
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--policy", default=None)
    parser.add_argument("--phase", default=None)
    parser.add_argument("--out", default=None, help="write every run and the medians as JSON")
    parser.add_argument("--configs", nargs="+", default=[c[0].replace(" ", "_") for c in CONFIGS],
                        choices=[c[0].replace(" ", "_") for c in CONFIGS],
                        help="which to run (default all; in_process and ray_x2 give the target's ratio)")
    args = parser.parse_args()
    scenario = configure(load_scenario(), args.policy, args.phase)
    configs = [c for c in CONFIGS if c[0].replace(" ", "_") in args.configs]
    runs = []
    for r in range(args.repeats):
        k = r % len(configs)
        order = configs[k:] + configs[:k]   # rotate: no configuration always runs first
        for name, workers, use_ray in order:
            run = run_config(scenario, name, workers, use_ray, args)
            run["repeat"] = r
            runs.append(run)
            print(f"repeat {r} {name:10s}: {run['wall_s']:7.1f} s wall (Ray init {run['ray_init_s']:.1f} s), "
                  f"tasks {run['task_wall_s_median']:.1f} s median, overhead/task {run['overhead_per_task_s']:.2f} s, "
                  f"load {run['load_before'][0]:.2f}→{run['load_after'][0]:.2f}, steal {run['steal_pct']:.1f} %",
                  flush=True)
    medians = {name: statistics.median(r["wall_s"] for r in runs if r["config"] == name) for name, _, _ in configs}
    nan = float("nan")

    def ratio(a, b):
        return medians[a] / medians[b] if a in medians and b in medians else nan

    ray1 = [r["overhead_per_task_s"] for r in runs if r["config"] == "ray x1"]
    overhead = statistics.median(ray1) if ray1 else nan
    same = len({json.dumps(r["counts"], sort_keys=True) for r in runs}) == 1
    report = {
        "episodes": args.episodes, "duration_s": args.duration, "repeats": args.repeats,
        "median_wall_s": medians,
        "ratio_2_vs_1": ratio("ray x2", "in process"),
        "ratio_2_vs_ray1": ratio("ray x2", "ray x1"),
        "ray_overhead_per_task_s": overhead,
        "ray_vs_in_process_per_task_s": (medians["ray x1"] - medians["in process"]) / args.episodes
        if "ray x1" in medians and "in process" in medians else nan,
        "same_counts_everywhere": same, "runs": runs,
    }
    print("median wall: " + ", ".join(f"{name} {wall:.1f} s" for name, wall in medians.items()))
    print(f"ratio 2 workers / 1 (in process): {report['ratio_2_vs_1']:.3f} (target ≤ 0.55); "
          f"2 / ray x1: {report['ratio_2_vs_ray1']:.3f}")
    print(f"Ray per-task overhead (ray x1): {overhead:.2f} s; ray x1 − in process per task: "
          f"{report['ray_vs_in_process_per_task_s']:.2f} s; same stage counts everywhere: {same}")
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
