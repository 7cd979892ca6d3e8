"""A policy episode with the endoscope rendered on read against rendered at every capture, interleaved.

    python benchmarks/bench_render_on_read.py [--policy CKPT.pt] [--seeds 0] [--repeats 2] [--duration 6]
        [--out benchmarks/results/render_on_read_policy_6s.json]

Issue 23, item 5. Without `--policy` a tiny checkpoint is trained for one step on a small synthetic
corpus (tests/conftest.py's `tiny_checkpoint`: real weights, a small encoder) in a temporary folder.
For every repeat and seed, `station.camera.render_on_read` false then true on even repeats, true then
false on odd ones (ABBA), each a fresh subprocess of this interpreter on this checkout: the default
scenario with the policy driving (oracle phase, on-demand inference). Each row: AdvanceTo wall, real-time
factor, CPU time, /proc/loadavg before and after, frames captured, frames rendered (eager: every capture;
on read: the renderer's count), inferences, and the scored outcome. The summary: the speed-up (median
over seeds of the per-seed ratio of median walls, eager / on read) and whether the outcomes agree
(stages, stage times, grasp depth, energy exactly; peak RCM to 1e-9 mm).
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

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
from bench_speedup import _differences, _load, write_result  # noqa: E402

_EPISODE = r"""
import json, sys, time
from lapdrake.builder import build_diagram
from lapdrake.scenario import DEFAULT_SCENARIO, load_scenario
from lapdrake.simulation import simulate_built
seed, duration, policy, on_read = int(sys.argv[1]), float(sys.argv[2]), sys.argv[3], sys.argv[4] == "1"
scenario = load_scenario(DEFAULT_SCENARIO)
scenario.control.driver, scenario.control.policy_checkpoint = "policy", policy
scenario.control.phase_source = "oracle"
scenario.station.camera.render_on_read = on_read
built = build_diagram(scenario, seed=seed)
system = built.systems["policy"]
inferences = []
infer = system._infer
def counting_infer(request):  # instrumentation only: the system runs unchanged
    inferences.append(request.anchor_time_s)
    return infer(request)
system._infer = counting_infer
cpu0 = time.process_time()
r = simulate_built(built, seed, duration)
capture = built.systems["station"].GetSubsystemByName("endoscope_capture")
frames = int(round(r["sim_s"] * 30.0)) + 1  # the 30 Hz captures from t = 0
renders = capture.renderer.render_count if capture.renderer is not None else frames
print("RESULT " + json.dumps({
    "sim_s": r["sim_s"], "wall_s": r["wall_s"], "rtf": r["realtime_factor"], "cpu_s": time.process_time() - cpu0,
    "frames_captured": frames, "frames_rendered": renders, "inferences": len(inferences),
    "outcome": {k: r[k] for k in ("stages", "stage_times_s", "trocar_violation", "max_rcm_error_mm",
                                  "grasp_depth_mm", "energy", "ended_by")}}))
"""


def _tiny_checkpoint(folder: Path) -> Path:
    from lapdrake.learning.synthetic import tiny_config, write_corpus
    from lapdrake.learning.train import train_policy
    write_corpus(folder / "data", num_episodes=2, num_frames=24)
    train_policy(folder / "data", tiny_config(), folder / "ckpt.pt", steps=1, progress=False, log=lambda *_: None)
    return folder / "ckpt.pt"


def _run(*args) -> dict:
    load0, t0 = _load(), time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _EPISODE, *map(str, args)], cwd=REPO,
                          env=dict(os.environ, PYTHONPATH=str(REPO)), capture_output=True, text=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"run failed:\n{proc.stderr[-2000:]}")
    out = json.loads(lines[-1][len("RESULT "):])
    out.update(process_s=time.perf_counter() - t0, load_before=load0, load_after=_load())
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--policy", type=Path, default=None, help="checkpoint (default: a tiny one, trained here)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--duration", type=float, default=6.0)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "render_on_read_policy_6s.json")
    args = parser.parse_args(argv)
    if args.policy is not None and not args.policy.is_file():
        print(f"--policy {args.policy}: no such checkpoint", file=sys.stderr)
        return 2
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        policy = args.policy.resolve() if args.policy else _tiny_checkpoint(Path(tmp))
        for repeat in range(args.repeats):
            for seed in args.seeds:
                for on_read in ((False, True) if repeat % 2 == 0 else (True, False)):
                    row = _run(seed, args.duration, policy, "1" if on_read else "0")
                    row.update(label="on_read" if on_read else "eager", seed=seed, repeat=repeat)
                    rows.append(row)
                    print(f"seed {seed} r{repeat} {row['label']:8s} wall {row['wall_s']:6.1f} s rtf {row['rtf']:.3f} "
                          f"rendered {row['frames_rendered']}/{row['frames_captured']} inferences {row['inferences']} "
                          f"load {row['load_before'][0]:.2f}->{row['load_after'][0]:.2f}", flush=True)

    def walls(label, s):
        return [r["wall_s"] for r in rows if r["label"] == label and r["seed"] == s]

    differences = []
    for s in args.seeds:
        runs = [r for r in rows if r["seed"] == s]
        ref = runs[0]["outcome"]
        for r in runs[1:]:
            out = dict(r["outcome"], max_rcm_error_mm=None)
            differences += [f"seed {s} {r['label']} r{r['repeat']}: {d}"
                            for d in _differences(dict(ref, max_rcm_error_mm=None), out)]
            differences += [f"seed {s} {r['label']} r{r['repeat']}: rcm {arm}"
                            for arm, v in r["outcome"]["max_rcm_error_mm"].items()
                            if abs(v - ref["max_rcm_error_mm"][arm]) > 1e-9]
    per_seed = {str(s): statistics.median(walls("eager", s)) / statistics.median(walls("on_read", s))
                for s in args.seeds}
    summary = {"speedup": statistics.median(per_seed.values()), "speedup_per_seed": per_seed,
               "median_wall_s": {k: statistics.median(r["wall_s"] for r in rows if r["label"] == k)
                                 for k in ("eager", "on_read")},
               "median_rtf": {k: statistics.median(r["rtf"] for r in rows if r["label"] == k)
                              for k in ("eager", "on_read")},
               "frames_rendered": {k: sorted({r["frames_rendered"] for r in rows if r["label"] == k})
                                   for k in ("eager", "on_read")},
               "inferences": sorted({r["inferences"] for r in rows}),
               "outcomes_identical": not differences, "differences": differences}
    result = {"policy": "tiny (trained here, 1 step)" if args.policy is None else str(args.policy),
              "seeds": args.seeds, "repeats": args.repeats, "duration_s": args.duration, "nproc": os.cpu_count(),
              "summary": summary, "rows": rows}
    write_result(args.out, result, summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
