"""A policy episode with its inference inside vs beside the simulation (issue 23 item 6), interleaved.

    python benchmarks/bench_background_inference.py --out benchmarks/results/background_inference.json \
        [--checkpoint CKPT] [--seeds 1 2] [--rounds 2] [--duration 6] [--loops instant latency_faithful]

Each row is one episode in its own process (`control.policy_background_inference: off`, then `on`, then
`off`, ... per seed and loop), the policy driving with the oracle phase. Without --checkpoint the policy
is diagrams/policy_default.yaml's network after one training step on a synthetic corpus: its actions
are not a surgeon's, but its inference costs what the default checkpoint's does, which is what is
timed. Each row records wall time, real-time factor, /proc/loadavg before and after, the episode's
stages, stage times and RCM peaks; the summary has the median wall per cell, the ratio (off / on) and
whether the two sides' outcomes are identical (they must be: the chunks are a pure function of the
request).
"""
import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

REPO = pathlib.Path(__file__).resolve().parents[1]


def _child(args) -> None:
    from lapdrake.scenario import load_scenario
    from lapdrake.simulation import run_episode

    overrides = {"control.driver": "policy", "control.policy_checkpoint": args.checkpoint,
                 "control.policy_background_inference": args.choice}
    if args.loop == "latency_faithful":
        overrides["station.latency_faithful.enabled"] = True
    scenario = load_scenario().with_overrides(overrides)
    load = open("/proc/loadavg").read().split()[:3]
    start = time.perf_counter()
    episode = run_episode(scenario, args.seed, args.duration)
    wall = time.perf_counter() - start
    print("RESULT " + json.dumps({
        "wall_s": wall, "rtf": episode["realtime_factor"], "load_before": load,
        "load_after": open("/proc/loadavg").read().split()[:3],
        "outcome": {k: episode[k] for k in ("stages", "stage_times_s", "max_rcm_error_mm", "ended_by")}}))


def _default_checkpoint(folder: pathlib.Path) -> str:
    from lapdrake.learning.config import load_config
    from lapdrake.learning.synthetic import write_corpus
    from lapdrake.learning.train import train_policy

    write_corpus(folder / "data", num_episodes=2, num_frames=40)
    config = load_config(REPO / "diagrams" / "policy_default.yaml")
    train_policy(folder / "data", config, folder / "ckpt.pt", steps=1, progress=False, log=lambda *_: None)
    return str(folder / "ckpt.pt")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=pathlib.Path)
    parser.add_argument("--checkpoint", default="")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--duration", type=float, default=6.0)
    parser.add_argument("--loops", nargs="+", default=["instant", "latency_faithful"],
                        choices=["instant", "latency_faithful"])
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--choice", default="off", help=argparse.SUPPRESS)
    parser.add_argument("--loop", default="instant", help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, default=1, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        return _child(args)
    if args.out is None:
        parser.error("--out is required")
    if args.checkpoint and not pathlib.Path(args.checkpoint).is_file():
        parser.error(f"--checkpoint {args.checkpoint}: no such file")
    folder = args.out.resolve().parent
    if not (folder.is_dir() and os.access(folder, os.W_OK)):
        parser.error(f"--out {args.out}: its folder {folder} does not exist or is not writable")
    scratch = pathlib.Path(tempfile.mkdtemp(prefix="bench_background_"))
    checkpoint = args.checkpoint or _default_checkpoint(scratch)
    rows = []
    for round_ in range(args.rounds):
        for seed in args.seeds:
            for loop in args.loops:
                for choice in ("off", "on"):
                    command = [sys.executable, __file__, "--child", "--checkpoint", checkpoint, "--choice", choice,
                               "--loop", loop, "--seed", str(seed), "--duration", str(args.duration)]
                    out = subprocess.run(command, capture_output=True, text=True, cwd=REPO)
                    line = next((l for l in out.stdout.splitlines() if l.startswith("RESULT ")), None)
                    if line is None:  # the child's own last line says why
                        last = (out.stderr.strip().splitlines() or ["no output"])[-1]
                        raise SystemExit(f"bench_background_inference.py: a row failed ({loop}, seed {seed}, "
                                         f"{choice}): {last}")
                    row = {"round": round_, "seed": seed, "loop": loop, "choice": choice, **json.loads(line[7:])}
                    rows.append(row)
                    print(f"{loop:16s} seed {seed} {choice:3s} wall {row['wall_s']:.1f} s rtf {row['rtf']:.3f} "
                          f"load {row['load_before'][0]}", flush=True)
    summary = {}
    for loop in args.loops:
        wall = {c: [r["wall_s"] for r in rows if r["loop"] == loop and r["choice"] == c] for c in ("off", "on")}
        ratios = [off["wall_s"] / on["wall_s"] for off, on in zip(
            [r for r in rows if r["loop"] == loop and r["choice"] == "off"],
            [r for r in rows if r["loop"] == loop and r["choice"] == "on"])]
        identical = all(a["outcome"] == b["outcome"] for a, b in zip(
            [r for r in rows if r["loop"] == loop and r["choice"] == "off"],
            [r for r in rows if r["loop"] == loop and r["choice"] == "on"]))
        summary[loop] = {"median_wall_off_s": statistics.median(wall["off"]),
                         "median_wall_on_s": statistics.median(wall["on"]),
                         "median_speedup_off_over_on": statistics.median(ratios), "outcomes_identical": identical}
    result = {"benchmark": "policy inference inside vs beside the simulation (issue 23 item 6)",
              "command": " ".join(sys.argv), "checkpoint": args.checkpoint or "policy_default.yaml, 1 step",
              "duration_s": args.duration, "summary": summary, "rows": rows}
    args.out.write_text(json.dumps(result, indent=1))
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
