"""`lapdrake identify`: per-channel logger latency by the swept-sine protocol (paper Sec. III-B).

    lapdrake identify --logger exvivo|invivo [--truth fr3|kinematic] [--out latency.yaml]
                      [--plot bode.png] [--report r.json] [--seed N] [--record SWEEP.mcap]
    lapdrake identify --from-log SWEEP.mcap [--out ...] [--plot ...] [--report ...]

Ground truth: by default a simulated FR3 (rigid plant, RcmDifferentialIK, 1 kHz) drives the grasper
through its trocar along the sweep and its measured tip pose at 200 Hz is the truth
(`lapdrake.logger.fr3_truth`); `--truth kinematic` uses the commanded sweep itself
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

import numpy as np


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
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def identify(generation: str, truth: str = "fr3", seed: int = 0, progress: bool = True,
             record_path: Path | None = None):
    """Runs the protocol with the chosen ground truth; returns a LoggerIdentification."""
    from lapdrake.logger.identification import identify_logger
    from lapdrake.logger.protocol import SweepProtocol, protocol_segments, swept_sine_ground_truth

    protocol = SweepProtocol()
    kinematic = swept_sine_ground_truth(generation, seed, protocol)
    _, free = protocol_segments(protocol)
    hand_held = (*kinematic, free)
    if truth == "kinematic":
        ground_truth, truth_protocol = kinematic, protocol
    else:
        from lapdrake.logger.fr3_truth import fr3_protocol_timing, fr3_swept_sine_ground_truth
        ground_truth = fr3_swept_sine_ground_truth(generation, seed, protocol, progress=progress)
        truth_protocol = fr3_protocol_timing(protocol)
    raw = {}
    result = identify_logger(generation, seed, ground_truth=ground_truth, protocol=truth_protocol,
                             truth_source=truth, endoscope_motion=hand_held, progress=progress, raw_out=raw)
    if record_path is not None:
        _record_session(record_path, generation, truth, seed, ground_truth, truth_protocol, raw)
    return result


def _record_session(path, generation, truth, seed, ground_truth, protocol, raw):
    """The simulated session as a lab records it; its endoscope frames film the free motion."""
    from lapdrake.logger.endoscope import simulate_endoscope_motion
    from lapdrake.logger.fr3_truth import ARM
    from lapdrake.logger.params import load_logger_params
    from lapdrake.logger.protocol import protocol_segments
    from lapdrake.logger.sweep_recording import write_sweep_recording

    params = load_logger_params(generation=generation)
    t, coords, jaw = (np.asarray(a, float) for a in ground_truth)
    segments, (free0, free1) = protocol_segments(protocol)
    window = (t > free0 - 0.5) & (t < free1 + 0.5)
    images = []
    stamps, _, _ = simulate_endoscope_motion(t[window], coords[window], jaw[window], params.endoscope, seed + 1,
                                             frames_out=images)
    write_sweep_recording(path, generation=generation, arm=ARM, shaft_length_m=params.shaft_length_m,
                          imu_mount_roll_rad=params.imu.mount_roll_rad, t=t, coords=coords, jaw=jaw, raw=raw,
                          segments=segments, calibration_max_hz=protocol.velocity_knee_hz,
                          free_motion_s=(free0, free1), truth_source=truth, frames=(stamps, images))


def run(args) -> int:
    from lapdrake.latency import save_latency_table
    from lapdrake.logger.plots import plot_latency

    if (args.logger is None) == (args.from_log is None):
        print("identify: give exactly one of --logger (simulate the protocol) and --from-log (a recording)",
              file=sys.stderr)
        return 2
    if args.from_log is not None:
        from lapdrake.logger.sweep_recording import SweepRecordingError, identify_recording
        try:
            result = identify_recording(args.from_log)
        except SweepRecordingError as e:
            print(f"identify: {e}", file=sys.stderr)
            return 1
    else:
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
        args.report.write_text(json.dumps(report, indent=2))
    if args.plot is not None:
        plot_latency(result, args.plot)
    return 0


if __name__ == "__main__":
    import argparse
    p = argparse.ArgumentParser()
    add_arguments(p)
    sys.exit(run(p.parse_args()))
