"""Dynamic error of the latency-matched channels against ground truth during free motion (paper III-B).

Truth: band-limited random free motion of one instrument through its trocar (filtered noise, surgeon-like
amplitudes). Logger: lapdrake.logger.firmware.simulate_logger with the ex-vivo (or --generation)
parameters when that module is importable, else the stand-in of lapdrake.corpus.synthetic (EMA α = 0.1
every 34 ms + delays); the output says which. Endoscope frames at 30 Hz, stamped their capture latency
after capture (ex vivo ≈ 42 ms). Each frame's channels are read three ways through lapdrake.corpus.align
(the compensator's code path):

- none:   every channel at the image stamp (no rewinding),
- shift:  UMI's sample-ahead rule with the shipped table (ex vivo −17 / +307 / +37 ms),
- invert: the firmware EMA inverted, smoothed by a zero-phase Gaussian σ, then shifted by L only.

Errors against the truth at the capture time: depth after fitting out a fixed gain and offset (as the
paper does for the ToF), roll and depression after removing the mean. Medians over seeds.

Usage: python benchmarks/bench_compensation.py [--generation exvivo] [--seeds 5] [--duration 60]
       [--band 0.3 0.5 1.0] [--sigmas 0.05 0.08 0.12]
"""

import argparse
import time

import numpy as np
from scipy.signal import butter, sosfiltfilt

from lapdrake.corpus.align import AlignParams, align_arm
from lapdrake.geometry import wrap_angle
from lapdrake.latency import LatencyTable, default_latency_table

TRUTH_RATE_HZ = 1000.0
FPS = 30.0
# Free-motion amplitudes (std): roll 20°, depression 6°, heading 10°, depth 15 mm.
STD = {"roll": np.radians(20), "depression": np.radians(6), "heading": np.radians(10), "depth": 0.015}
MEAN = {"roll": 0.3, "depression": 0.6, "heading": 0.2, "depth": 0.10}


def free_motion(duration_s: float, band_hz: float, seed: int):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / TRUTH_RATE_HZ)
    sos = butter(2, band_hz, fs=TRUTH_RATE_HZ, output="sos")
    out = {}
    for name in ("roll", "depression", "heading", "depth"):
        x = sosfiltfilt(sos, rng.normal(size=len(t)))
        out[name] = MEAN[name] + STD[name] * x / np.std(x)
    jaw = 0.5 + 0.5 * np.sin(2 * np.pi * 0.3 * t)
    return t, out, jaw


def logger_samples(t, truth, jaw, seed, generation, standin=False):
    """(channels, shaft length, endoscope capture latency s, IMU mount roll, which model)."""
    simulate_logger = None
    if not standin:
        try:
            from lapdrake.logger.firmware import simulate_logger
            from lapdrake.logger.params import load_logger_params
        except ImportError:
            pass
    if simulate_logger is not None:
        params = load_logger_params(generation=generation)
        channels = simulate_logger(t, truth["roll"], truth["depression"], truth["heading"], truth["depth"],
                                   jaw, params, np.random.default_rng(seed))
        cam = params.endoscope
        latency = cam.exposure_s / 2 + cam.buffered_frames / cam.frame_rate_hz + cam.transfer_s
        return (channels, params.shaft_length_m, latency, params.imu.mount_roll_rad,
                f"lapdrake.logger.firmware.simulate_logger ({generation})")
    from lapdrake.corpus.synthetic import STANDINS, simulate_standin
    p = STANDINS[generation]

    class SampledTruth:  # the stand-in samples truth through tip_state(t) / jaw(t), both arms
        t0, duration_s = t[0], t[-1] - t[0]

        @staticmethod
        def tip_state(tq):
            coords = [np.interp(tq, t, truth[k]) for k in ("roll", "depression", "heading", "depth")]
            return np.repeat(np.stack(coords, axis=-1)[:, None, :], 2, axis=1)

        @staticmethod
        def jaw(tq):
            return np.repeat(np.interp(tq, t, jaw)[:, None], 2, axis=1)

    channels = simulate_standin(SampledTruth, p, seed)["left"]
    return (channels, p.shaft_length_m, p.endoscope_L_s, p.imu_mount_roll_rad,
            f"stand-in logger of lapdrake.corpus.synthetic ({generation}: EMA + delays)")


def errors(track, truth_at_capture):
    depth_est, depth_true = track.tip_state[:, 3], truth_at_capture["depth"]
    A = np.column_stack([depth_est, np.ones_like(depth_est)])
    coef, *_ = np.linalg.lstsq(A, depth_true, rcond=None)
    depth_err = A @ coef - depth_true
    roll_err = wrap_angle(track.tip_state[:, 0] - truth_at_capture["roll"])
    dep_err = track.tip_state[:, 1] - truth_at_capture["depression"]
    rms = lambda e: float(np.sqrt(np.mean((e - e.mean()) ** 2)))  # noqa: E731
    return {"depth_mm": 1000 * rms(depth_err), "roll_deg": np.degrees(rms(roll_err)),
            "depression_deg": np.degrees(rms(dep_err))}


def run_seed(seed, duration_s, band_hz, taus, generation, standin):
    t, truth, jaw = free_motion(duration_s, band_hz, seed)
    channels, shaft_m, cam_latency_s, mount, model = logger_samples(t, truth, jaw, seed, generation, standin)
    table = default_latency_table(generation)
    capture = np.arange(2.0, duration_s - 1.0, 1.0 / FPS)
    t_img = capture + cam_latency_s
    truth_cap = {k: np.interp(capture, t, v) for k, v in truth.items()}
    results = {}
    methods = {"none": (LatencyTable(), AlignParams()), "shift": (table, AlignParams())}
    methods.update({f"invert σ={tau * 1000:.0f}ms": (table, AlignParams(True, tau)) for tau in taus})
    for name, (table, align) in methods.items():
        track = align_arm(channels, t_img, table, shaft_m, mount, align)
        assert track.valid.all()
        results[name] = errors(track, truth_cap)
    return results, model


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--generation", default="exvivo", choices=("exvivo", "invivo"))
    parser.add_argument("--standin", action="store_true", help="use the stand-in logger even if the firmware model exists")
    parser.add_argument("--band", type=float, nargs="+", default=[0.3, 0.5, 1.0],
                        help="free-motion bandwidth(s), Hz (2nd-order low-pass of white noise)")
    parser.add_argument("--sigmas", dest="taus", type=float, nargs="+", default=[0.05, AlignParams().smoothing_s, 0.12],
                        help="Gaussian smoothing σ of the inverted depth, s")
    args = parser.parse_args(argv)
    start = time.perf_counter()
    for band in args.band:
        per_seed = []
        for seed in range(args.seeds):
            results, model = run_seed(seed, args.duration, band, args.taus, args.generation, args.standin)
            per_seed.append(results)
        print(f"\nlogger model: {model}; free motion band {band} Hz; {args.seeds} seeds × {args.duration:.0f} s;"
              f" table diagrams/latency_{args.generation}.yaml")
        print(f"{'method':<20}{'depth mm':>10}{'Δ':>8}{'roll °':>10}{'Δ':>8}{'depression °':>14}{'Δ':>8}")
        base = {k: np.median([r["none"][k] for r in per_seed]) for k in per_seed[0]["none"]}
        for method in per_seed[0]:
            med = {k: np.median([r[method][k] for r in per_seed]) for k in base}
            print(f"{method:<20}" + "".join(
                f"{med[k]:>{w}.3f}{100 * (med[k] / base[k] - 1):>+7.1f}%"
                for k, w in (("depth_mm", 10), ("roll_deg", 10), ("depression_deg", 14))))
        depth = {m: np.median([r[m]["depth_mm"] for r in per_seed]) for m in per_seed[0]}
        default = f"invert σ={AlignParams().smoothing_s * 1000:.0f}ms"
        print(f"targets: shift depth −{100 * (1 - depth['shift'] / depth['none']):.1f} % (≥ 40 %: "
              f"{'met' if depth['shift'] <= 0.6 * depth['none'] else 'MISSED'}); default inversion "
              f"{depth.get(default, np.nan):.3f} vs shift {depth['shift']:.3f} mm "
              f"({'beats' if depth.get(default, np.inf) < depth['shift'] else 'DOES NOT beat'} the shift)")
    print(f"\n({time.perf_counter() - start:.1f} s; paper ex vivo: depth 2.69 → 1.36 mm (−49.5 %), roll −28 %,"
          " depression +2 %)")


if __name__ == "__main__":
    main()
