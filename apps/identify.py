"""`lapdrake identify`: per-channel logger latency by the swept-sine protocol (paper Sec. III-B).

    lapdrake identify --logger exvivo|invivo [--truth fr3|kinematic] [--out latency.yaml]
                      [--plot bode.png] [--report r.json] [--seed N] [--record SWEEP.mcap]
    lapdrake identify --from-log SWEEP.mcap [--out ...] [--plot ...] [--report ...]

Ground truth: by default a simulated FR3 (rigid plant, RcmDifferentialIK, 1 kHz) drives the grasper
through its trocar along the sweep and its measured tip pose at 200 Hz is the truth
(`lapdrake.identify`); `--truth kinematic` uses the commanded sweep itself
(`lapdrake.logger.protocol.swept_sine_ground_truth`). The endoscope latency is cross-correlated on
hand-held-like free motion (the kinematic free-motion segment), as the paper pooled demonstrations.

Writes the latency table (`--out`, read by `lapdrake.latency.load_latency_table`; with the depth
calibration `depth_gain`, `depth_offset_m` the same run measures), the Fig. 3 plot (`--plot`) and a JSON
report (`--report`: `channels` → attitude/depth/jaw → L_ms, T_ms, L_plus_T_ms, gain_at_1hz;
`endoscope_ms`; `depth_gain`, `depth_offset_m`; `truth_source`).

`--record` also writes the session as a lab would record it (robot ground truth, the raw logger streams
as received, the endoscope frames of the free motion; lapdrake.logger.sweep_recording), and
`--from-log` identifies from such a recording instead of simulating: the same fit, so a lab can
identify its own loggers from a session recorded with its robot.
"""

import json
import sys
from pathlib import Path

from lapdrake import arguments
from lapdrake.atomic_files import write_text_atomically


def add_arguments(parser) -> None:
    parser.add_argument("--logger", choices=("exvivo", "invivo"), default=None,
                        help="logger generation (simulated protocol)")
    parser.add_argument("--from-log", type=Path, default=None, metavar="SWEEP.mcap",
                        help="identify from a recorded swept-sine session instead of simulating one")
    parser.add_argument("--record", type=Path, default=None, metavar="SWEEP.mcap",
                        help="also write the simulated session as a recording --from-log reads")
    parser.add_argument("--truth", choices=("fr3", "kinematic"), default="fr3",
                        help="ground-truth source (default: simulated FR3 in the loop)")
    parser.add_argument("--out", type=Path, default=None, help="latency table YAML to write")
    parser.add_argument("--plot", type=Path, default=None, help="delay/gain vs frequency PNG to write")
    parser.add_argument("--report", type=Path, default=None, help="JSON report to write")
    parser.add_argument("--seed", type=arguments.non_negative_int, default=0)
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args) -> int:
    from lapdrake.latency import save_latency_table
    from lapdrake.logger.plots import plot_latency

    if (args.logger is None) == (args.from_log is None):
        print("lapdrake identify: give exactly one of --logger (simulate the protocol) and --from-log (a recording)",
              file=sys.stderr)
        return 2
    if args.from_log is not None:
        from lapdrake.logger.sweep_recording import SweepRecordingError, identify_recording
        try:
            result = identify_recording(args.from_log)
        except SweepRecordingError as e:  # not a swept-sine recording: an input error
            print(f"lapdrake identify: {e}", file=sys.stderr)
            return 2
    else:
        from lapdrake.identify import identify
        result = identify(args.logger, args.truth, args.seed, progress=not args.quiet, record_path=args.record)
    report = result.report()
    lines = [f"{result.generation} logger, {report['truth_source']} ground truth:"]
    for name, c in report["channels"].items():
        lines.append(f"  {name:9s} L = {c['L_ms']:6.1f} ms  T = {c['T_ms']:6.1f} ms  "
                     f"L+T = {c['L_plus_T_ms']:6.1f} ms  gain(1 Hz) = {c['gain_at_1hz']:.3f}")
    lines.append(f"  endoscope {report['endoscope_ms']:6.1f} ms")
    lines.append(f"  depth calibration: depth = {report['depth_gain']:.4f} · (ℓ − range) "
                 f"{1e3 * report['depth_offset_m']:+.2f} mm")
    print("\n".join(lines))
    if args.out is not None:
        save_latency_table(result.latency_table(), args.out)
    if args.report is not None:
        write_text_atomically(args.report, json.dumps(report, indent=2))
    if args.plot is not None:
        plot_latency(result, args.plot)
    return 0


if __name__ == "__main__":
    import argparse
    p = argparse.ArgumentParser()
    add_arguments(p)
    sys.exit(run(p.parse_args()))
