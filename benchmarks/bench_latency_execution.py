"""Which delay breaks the policy, and which execution absorbs it (issue 21 items 2 and 3), in one command.

    python benchmarks/bench_latency_execution.py --checkpoint CKPT --out results/latency_execution.json
        [--seeds 0-15] [--cells instant,inference_only,...] [--workers 2] [--duration 15]
        [--rtc-checkpoint CKPT_RTC] [--relabel-checkpoint CKPT_RELABEL] [--inference-ms P50 P95]
        [--trace-seed SEED] [--records DIR]

The same seeds (the protocol's 16 by default) in every cell, the checkpoint with the oracle phase on
diagrams/sim.yaml:

- diagnosis (item 2): `instant` (no latency), `inference_only` (station.latency_faithful with only the
  simulated inference time: arm_response false), `arm_only` (only the FR3's 85 + 205 ms response:
  inference_delay false), `both` (the rig's loop, `lapdrake evaluate --latency-faithful`);
- execution variants on the rig's loop (item 3): `both_umi` (control.executor.timing: anchor, UMI's
  rules: past steps dropped, waypoints sent 85 ms early), `both_umi_lag` (also led by the 205 ms lag),
  `both_umi_preempt` (UMI's rules with every new chunk adopted on arrival, as UMI does),
  `both_inpaint` (control.policy_inpaint: the committed prefix inpainted), `both_umi_inpaint`;
  `both_rtc` (a checkpoint trained with train.rtc_max_delay, inpainted clean: --rtc-checkpoint) and
  `both_relabelled` (a checkpoint trained with data.relabel_arm_response: --relabel-checkpoint) run
  when those checkpoints are given.

Every episode's record (the `lapdrake simulate` episode schema) is written to --records (default: beside
--out, `<out>_episodes/<cell>_seed<k>.json`) as it finishes, and a finished one is not run again, so an
interrupted run resumes. The summary (--out) has the closed-loop results' format: `cells`, each with n,
counts, rates, Wilson 95 % intervals, peak RCM, energy figures and its per-episode records, plus `note`
(checkpoint, seeds, the machine's load). With --trace-seed, that seed is also traced in every cell at
10 Hz (`traces` in the summary): per arm the executor's trocar target against the tip the arm reached
(roll, depression, heading, depth), and the times chunks were adopted — where an approach stalls.

Not run at scale here (each 15 s policy episode takes minutes of CPU): the closed-loop comparison of
issue 21 is this one command on a machine with the time for 16 seeds × the cells.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import os
import pathlib
import sys
import time

# Each cell: (inference delay, arm response) of station.latency_faithful (None: off), executor
# overrides, inpaint, which checkpoint ("main", "rtc", "relabel").
CELLS = {
    "instant": (None, {}, False, "main"),
    "inference_only": ((True, False), {}, False, "main"),
    "arm_only": ((False, True), {}, False, "main"),
    "both": ((True, True), {}, False, "main"),
    "both_umi": ((True, True), {"timing": "anchor"}, False, "main"),
    "both_umi_lag": ((True, True), {"timing": "anchor", "lead_lag": True}, False, "main"),
    "both_umi_preempt": ((True, True), {"timing": "anchor", "preempt": True}, False, "main"),
    "both_inpaint": ((True, True), {}, True, "main"),
    "both_umi_inpaint": ((True, True), {"timing": "anchor"}, True, "main"),
    "both_rtc": ((True, True), {}, True, "rtc"),
    "both_relabelled": ((True, True), {}, False, "relabel"),
}


def cell_scenario(base, cell: str, checkpoints: dict, inference_ms=None):
    """The scenario of one cell: `base` (a SimStation scenario) driven by the cell's checkpoint with the
    oracle phase, its latency halves and execution options, checked as a scenario file would be."""
    from lapdrake.scenario import validate_scenario

    latency, executor, inpaint, which = CELLS[cell]
    s = copy.deepcopy(base)
    s.control.driver, s.control.phase_source = "policy", "oracle"
    s.control.policy_checkpoint = str(pathlib.Path(checkpoints[which]).resolve())
    lf = s.station.latency_faithful
    lf.enabled = latency is not None
    if latency is not None:
        lf.inference_delay, lf.arm_response = latency
        if inference_ms:
            lf.inference_ms = [float(v) for v in inference_ms]
    s.control.executor = dataclasses.replace(s.control.executor, **executor)
    s.control.policy_inpaint = bool(inpaint)
    return validate_scenario(s)


def run_cell_episode(scenario, seed: int, duration_s: float, trace: bool) -> dict:
    """One episode's record; with `trace`, also its 10 Hz trace (record["trace"])."""
    from lapdrake.builder import build_diagram
    from lapdrake.simulation import simulate_built

    built = build_diagram(scenario, seed=seed)
    if not trace:
        return simulate_built(built, seed, duration_s)
    samples = []
    context = built.diagram.CreateDefaultContext()
    record = simulate_built(built, seed, duration_s, context=context, progress=_tracer(built, context, samples))
    record["trace"] = _trace_arrays(samples)
    return record


def _tracer(built, context, samples: list):
    """A progress callback (called every 0.1 s of simulated time) that samples the stall diagnosis."""
    from lapdrake.contract import ARMS
    from lapdrake.geometry import trocar_from_tip_pose

    s = built.systems
    executor, policy = s["chunk_executor"], s["policy"]

    def sample(t):
        ex_context = executor.GetMyContextFromRoot(context)
        steps = executor.executed_steps(ex_context)
        row = {"t": float(t), "anchor_s": None if steps is None else float(steps[0]),
               "steps": None if steps is None else steps[1]}
        chunk = policy.GetOutputPort("action_chunk").Eval(policy.GetMyContextFromRoot(context))
        row["published_anchor_s"] = float(chunk.anchor_time_s) if chunk.valid else None
        for arm in ARMS:
            ik = s[f"{arm}_rcm_ik"]
            X_WE = ik.GetOutputPort("tip_pose").Eval(ik.GetMyContextFromRoot(context))
            target = executor.GetOutputPort(f"{arm}_trocar_target").Eval(ex_context)
            reached = trocar_from_tip_pose(built.rig.trocars[arm], X_WE).as_array()
            row[arm] = {"target": [float(v) for v in target], "reached": [float(v) for v in reached]}
        samples.append(row)

    return sample


def _trace_arrays(samples: list) -> dict:
    """The trace as JSON-ready lists, with the adoption times (each new executed chunk's first sample)."""
    adoptions, last = [], None
    for row in samples:
        if row["anchor_s"] is not None and row["anchor_s"] != last:
            adoptions.append({"t": row["t"], "anchor_s": row["anchor_s"]})
            last = row["anchor_s"]
    return {"samples": samples, "adoptions": adoptions}


def _parse_seeds(text: str) -> list[int]:
    seeds = []
    for part in text.split(","):
        lo, _, hi = part.partition("-")
        seeds += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    return seeds


def _load() -> dict:
    with open("/proc/loadavg") as f:
        return {"loadavg": f.read().split()[:3], "cpus": os.cpu_count()}


def summarize(records: dict, note: dict) -> dict:
    from lapdrake.evaluation.stats import closed_loop_extras, protocol_statistics

    cells = {}
    for cell, episodes in records.items():
        episodes = sorted(episodes, key=lambda e: e["seed"])
        plain = [{k: v for k, v in e.items() if k != "trace"} for e in episodes]
        cells[cell] = {**protocol_statistics(plain), **closed_loop_extras(plain), "episodes": plain}
    traces = {cell: e["trace"] for cell, episodes in records.items() for e in episodes if "trace" in e}
    return {"note": note, "cells": cells, **({"traces": traces} if traces else {})}


def main(argv=None) -> int:
    from lapdrake.scenario import ScenarioError, load_scenario

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--rtc-checkpoint", default=None)
    parser.add_argument("--relabel-checkpoint", default=None)
    parser.add_argument("--scenario", default=None, help="default diagrams/sim.yaml")
    parser.add_argument("--seeds", default="0-15")
    parser.add_argument("--cells", default=None, help=f"comma-separated subset of {', '.join(CELLS)}")
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--inference-ms", type=float, nargs=2, default=None, metavar=("P50", "P95"))
    parser.add_argument("--trace-seed", type=int, default=None)
    parser.add_argument("--out", required=True)
    parser.add_argument("--records", default=None)
    args = parser.parse_args(argv)

    checkpoints = {"main": args.checkpoint, "rtc": args.rtc_checkpoint, "relabel": args.relabel_checkpoint}
    for name, path in checkpoints.items():
        if path is not None and not pathlib.Path(path).is_file():
            print(f"bench_latency_execution: --{name}-checkpoint {path}: no such file", file=sys.stderr)
            return 2
    wanted = args.cells.split(",") if args.cells else [c for c in CELLS if checkpoints[CELLS[c][3]]]
    unknown = [c for c in wanted if c not in CELLS]
    missing = [c for c in wanted if c in CELLS and not checkpoints[CELLS[c][3]]]
    if unknown or missing:
        print(f"bench_latency_execution: --cells: unknown {unknown}, or needing a checkpoint not given {missing}",
              file=sys.stderr)
        return 2
    try:
        base = load_scenario(args.scenario)
        scenarios = {c: cell_scenario(base, c, checkpoints, args.inference_ms) for c in wanted}
    except (ScenarioError, AttributeError) as e:
        print(f"bench_latency_execution: {e}", file=sys.stderr)
        return 2
    seeds = _parse_seeds(args.seeds)
    out = pathlib.Path(args.out)
    records_dir = pathlib.Path(args.records) if args.records else out.with_name(out.stem + "_episodes")
    records_dir.mkdir(parents=True, exist_ok=True)

    from lapdrake.atomic_files import write_text_atomically
    from lapdrake.tasks import Cluster, TaskFailed, run_tasks

    records = {c: [] for c in wanted}
    tasks = []
    for cell in wanted:
        for seed in seeds:
            path = records_dir / f"{cell}_seed{seed}.json"
            if path.is_file():
                records[cell].append(json.loads(path.read_text()))
            else:
                tasks.append((cell, seed, path))
    wall0 = time.perf_counter()
    arguments = [(scenarios[c], s, args.duration, s == args.trace_seed) for c, s, _ in tasks]
    for i, result in run_tasks(run_cell_episode, arguments, Cluster(workers=args.workers)):
        cell, seed, path = tasks[i]
        if isinstance(result, TaskFailed):
            print(f"{cell} seed {seed}: failed: {result.message}", file=sys.stderr)
            continue
        write_text_atomically(path, json.dumps(result, indent=1))
        records[cell].append(result)
        print(f"{cell} seed {seed}: {result['stages']} peak RCM {result['max_rcm_error_mm']}", flush=True)
    note = {"checkpoint": str(pathlib.Path(args.checkpoint).resolve()), "checkpoints": checkpoints,
            "seeds": seeds, "duration_s": args.duration, "phase": "oracle", "workers": args.workers,
            "wall_s_this_run": time.perf_counter() - wall0, "machine": _load(),
            "cells": {c: {"latency_faithful": CELLS[c][0], "executor": CELLS[c][1], "inpaint": CELLS[c][2]}
                      for c in wanted}}
    write_text_atomically(out, json.dumps(summarize(records, note), indent=1))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
