"""Compensation through the released layouts: does writing and reading the published files change it?

Simulates scripted demonstrations (`lapdrake demos`, the firmware logger model under the whole diagram),
writes them in the released layout and reads them back, then compensates each arm at every endoscope
frame (corpus.align, the shipped latency table) twice: on the episode as recorded (host receive times)
and on the episode as read from the files (in vivo: the boards' clocks mapped as the release maps them,
`timestamp`; ex vivo: the logged host time). Errors against the simulator's true depth and roll at the
frames' capture times; depth after removing the mean offset (the ToF's uncalibrated range offset).

Usage: python benchmarks/bench_corpus_layout.py [--layout invivo] [--episodes 3] [--duration 6] [--out r.json]
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from lapdrake.contract import ARMS
from lapdrake.corpus.align import align_arm
from lapdrake.corpus.discover import load_episode
from lapdrake.demos import INVIVO_BATCH, generate_demos
from lapdrake.geometry import wrap_angle
from lapdrake.latency import default_latency_table
from lapdrake.scenario import load_scenario


def errors(episode, rec, table, latency_s):
    out = {}
    capture = episode.frame_times_s - latency_s
    for arm in ARMS:
        track = align_arm(episode.loggers[arm], episode.frame_times_s, table, episode.shaft_length_m(arm),
                          episode.imu_mount_roll_rad)
        ok = track.valid & (capture > rec.truth_time_s[0] + 1.0)  # after the ToF filter settles
        truth = np.stack([np.interp(capture, rec.truth_time_s, rec.truth_state[arm][:, k]) for k in (0, 3)], 1)
        depth = track.tip_state[ok, 3] - truth[ok, 1]
        roll = wrap_angle(track.tip_state[ok, 0] - truth[ok, 0])
        out[arm] = {"depth_rms_mm": float(np.std(depth) * 1e3),
                    "roll_rms_deg": float(np.degrees(np.sqrt(np.mean((roll - roll.mean()) ** 2)))),
                    "frames": int(ok.sum())}
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--layout", default="invivo", choices=("invivo", "exvivo"))
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--duration", type=float, default=6.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    scenario = load_scenario()
    table = default_latency_table(args.layout)
    latency_s = scenario.station.camera.capture_latency_ms / 1e3
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        recordings = []
        t0 = time.perf_counter()
        generate_demos(scenario, Path(tmp), args.episodes, args.layout, args.seed, args.duration,
                       progress=False, on_recorded=recordings.append)
        for rec in recordings:
            path = Path(tmp) / INVIVO_BATCH / rec.episode.name if args.layout == "invivo" else Path(tmp)
            released = load_episode(path, rec.episode.name)
            rows.append({"episode": rec.episode.name,
                         "as_recorded": errors(rec.episode, rec, table, latency_s),
                         "as_released": errors(released, rec, table, latency_s)})
    summary = {}
    for way in ("as_recorded", "as_released"):
        for arm in ARMS:
            for key in ("depth_rms_mm", "roll_rms_deg"):
                summary[f"{way}.{arm}.{key}"] = float(np.median([r[way][arm][key] for r in rows]))
    result = {"layout": args.layout, "episodes": len(rows), "duration_s": args.duration,
              "wall_s": time.perf_counter() - t0, "loadavg": open("/proc/loadavg").read().split()[:3],
              "median": summary, "per_episode": rows}
    print(json.dumps(result["median"], indent=1))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
