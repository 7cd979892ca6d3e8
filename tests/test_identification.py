"""Latency identification: the firmware model's latencies come out of the swept-sine fit as in the paper."""

import numpy as np
import pytest

from lapdrake.logger.identification import (
    FrequencyResponse, endoscope_lag_s, fit_delay_lag, frequency_response, identify_logger)
from lapdrake.logger.params import load_logger_params, replace
from lapdrake.logger.protocol import protocol_segments

# Paper Sec. III-B targets and the tolerances (ms unless noted). Attitude is a range; the
# tolerance applies outside it.
TARGETS = {
    "exvivo": {"attitude": ((24, 26), 3), "depth": ((349, 349), 20), "jaw": ((79, 79), 8),
               "endoscope": ((42, 42), 5)},
    "invivo": {"attitude": ((3, 9), 3), "depth": ((57, 63), 8), "jaw": ((43, 43), 8),
               "endoscope": ((55, 55), 5)},
}


@pytest.fixture(scope="module", params=["exvivo", "invivo"])
def identified(request):
    return request.param, identify_logger(request.param, seed=0)


def _within(value, target):
    (lo, hi), tol = target
    return lo - tol <= value <= hi + tol


def test_fitted_latencies_match_the_paper(identified):
    generation, result = identified
    report = result.report()
    for channel in ("attitude", "depth", "jaw"):
        total = report["channels"][channel]["L_plus_T_ms"]
        assert _within(total, TARGETS[generation][channel]), (channel, total)
    assert _within(report["endoscope_ms"], TARGETS[generation]["endoscope"]), report["endoscope_ms"]


def test_exvivo_depth_is_a_first_order_lag_with_the_papers_gain(identified):
    generation, result = identified
    depth = result.report()["channels"]["depth"]
    if generation == "exvivo":
        assert depth["T_ms"] >= 0.85 * depth["L_plus_T_ms"]          # paper: 93 % lag
        assert abs(depth["gain_at_1hz"] - 0.42) <= 0.05
    else:
        assert depth["gain_at_1hz"] > 0.9                             # a 40 ms average barely attenuates


def test_depth_calibration_measures_the_tof_offset(identified):
    # The firmware ranges carry a fixed offset (ex vivo +4 mm, in vivo −3 mm) and unit gain; the
    # identified line depth = g·(ℓ − range) + b must undo it. The ±20 mm sweep about 120 mm leaves g and
    # b correlated (0.5 % of gain trades for 0.6 mm of offset), so each is checked loosely and the
    # calibrated depth itself tightly across the sweep (ToF noise 1–1.5 mm per range, thousands of ranges).
    generation, result = identified
    params = load_logger_params(generation=generation)
    table = result.latency_table()
    assert abs(table.depth_gain - 1.0) < 0.01
    assert abs(table.depth_offset_m - params.tof.range_offset_m) < 0.001
    true_depth = np.array([0.10, 0.12, 0.14])
    ranges = params.shaft_length_m - true_depth + params.tof.range_offset_m
    np.testing.assert_allclose(table.depth_m(ranges, params.shaft_length_m), true_depth, atol=3e-4)


def test_attitude_and_jaw_delays_do_not_depend_on_frequency(identified):
    # "Only insertion depth is frequency dependent" (Fig. 3 caption): measured phase delays of attitude
    # and jaw stay within 5 ms across the sweep (1 ms of that is the IMU report phase).
    _, result = identified
    for channel in ("attitude", "jaw"):
        delay = result.channels[channel].response.delay_s
        assert np.ptp(delay) < 0.005, (channel, delay)


def test_depth_lag_follows_the_ema_coefficient():
    # T = −P/ln(1−α) for an EMA updated every ranging period P (sample and hold included). The fit
    # splits a few ms of hold between L and T, hence 8 %.
    base = load_logger_params(generation="exvivo")
    P = base.tof.ranging_period_s
    for alpha in (0.1, 0.2):
        params = replace(base, "tof.ema_alpha", alpha)
        fit = identify_logger("exvivo", seed=1, params=params, endoscope=False).channels["depth"].fit
        theory = -P / np.log(1 - alpha)
        assert abs(fit.T_s - theory) < 0.08 * theory, (alpha, fit.T_s, theory)


def test_pure_delay_is_identified_as_L_with_no_lag():
    segments, _ = protocol_segments()
    t = np.arange(0.0, segments[-1].t_end_s + 1.0, 0.005)
    u = np.zeros_like(t)
    for s in segments:
        m = (t >= s.t_start_s - 1.0) & (t < s.t_end_s + 0.5)
        u[m] = np.sin(2 * np.pi * s.frequency_hz * t[m])
    rng = np.random.default_rng(0)
    t_meas = np.sort(rng.uniform(t[0], t[-1], int(60 * t[-1])))  # ~60 Hz, irregular
    y = np.interp(t_meas - 0.030, t, u) + 0.01 * rng.standard_normal(len(t_meas))
    fit = fit_delay_lag(frequency_response(t, u, t_meas, y, segments))
    # Below ωT ≈ 0.1 the phase only sees L + T; the split rests on the (down-weighted) gain and the
    # cubic phase term, which 1 % noise blurs by a millisecond or two. L + T itself is sharp.
    assert abs(fit.L_s + fit.T_s - 0.030) < 0.0005
    assert abs(fit.L_s - 0.030) < 0.002
    assert fit.T_s < 0.002
    assert abs(fit.gain - 1.0) < 0.02


def test_first_order_lag_response_is_fitted_exactly():
    f = np.array([0.2, 0.5, 1.0, 2.0, 3.0])
    w = 2 * np.pi * f
    G = 0.97 * np.exp(-1j * w * 0.02) / (1 + 1j * w * 0.3)
    fit = fit_delay_lag(FrequencyResponse(f, G, ("x",) * len(f)))
    assert abs(fit.L_s - 0.02) < 1e-4 and abs(fit.T_s - 0.3) < 1e-4 and abs(fit.gain - 0.97) < 1e-4


def test_endoscope_lag_from_arrays():
    # Motion bursts seen by the gyro now and by the image 37 ms later, sampled at different rates.
    rng = np.random.default_rng(3)
    t_fine = np.arange(0.0, 30.0, 0.001)
    bursts = np.zeros_like(t_fine)
    for start in np.cumsum(rng.uniform(0.4, 1.2, 40)):
        bursts += np.exp(-0.5 * ((t_fine - start) / 0.12) ** 2) * rng.uniform(0.5, 1.5)
    gyro_t = np.arange(0.0, 30.0, 1 / 60)
    gyro = np.interp(gyro_t, t_fine, bursts) + 0.02 * rng.standard_normal(len(gyro_t))
    frame_t = np.arange(0.0, 30.0, 1 / 30) + 0.01
    motion = np.interp(frame_t - 0.037, t_fine, bursts) ** 1.5 + 0.02 * rng.standard_normal(len(frame_t))
    assert abs(endoscope_lag_s(frame_t, motion, gyro_t, gyro) - 0.037) < 0.003


def test_fr3_ground_truth_follows_the_sweep_through_the_trocar():
    # A few seconds of the FR3-in-the-loop truth: the measured tip follows the commanded sweep with the
    # arm's tracking lag (≈ 50–65 ms here), so after shifting by it the error is small.
    from lapdrake.identify import fr3_protocol_timing, fr3_swept_sine_ground_truth
    from lapdrake.logger.protocol import SweepProtocol, commanded_motion

    t, coords, jaw = fr3_swept_sine_ground_truth("invivo", 0, duration_s=3.0)
    assert np.allclose(np.diff(t), 0.005)  # published at 200 Hz
    protocol = fr3_protocol_timing(SweepProtocol())
    shift = 0.06
    x = commanded_motion(protocol, 0, t - shift)
    moving = t > 1.0
    # Depression and depth are the commanded ones up to the lag (heading/roll nominal differ by frame).
    assert np.max(np.abs(coords[moving, 1] - (x[moving, 1] - protocol.nominal[1] + coords[0, 1]))) < 0.02
    assert np.max(np.abs(coords[moving, 3] - (x[moving, 3] - protocol.nominal[3] + coords[0, 3]))) < 0.003


def test_a_recorded_session_identifies_like_the_live_protocol(tmp_path):
    """`identify --record` then `identify --from-log`: the same fit from what a lab would record."""
    import json

    from lapdrake.cli import main
    from lapdrake.logger.sweep_recording import identify_recording

    sweep = tmp_path / "sweep.mcap"
    live_report, log_report = tmp_path / "live.json", tmp_path / "log.json"
    assert main(["identify", "--logger", "invivo", "--truth", "kinematic", "--quiet", "--record", str(sweep),
                 "--report", str(live_report)]) == 0
    assert main(["identify", "--from-log", str(sweep), "--report", str(log_report)]) == 0
    live, log = json.loads(live_report.read_text()), json.loads(log_report.read_text())
    for name in ("attitude", "depth", "jaw"):
        for key in ("L_ms", "T_ms", "gain_at_1hz"):
            # the same samples; only the nanosecond log times differ
            assert log["channels"][name][key] == pytest.approx(live["channels"][name][key], abs=0.05)
    assert log["depth_offset_m"] == pytest.approx(live["depth_offset_m"], abs=1e-5)
    # the recording films the session's own free motion (PNG frames), the live run a hand-held one
    assert abs(log["endoscope_ms"] - 55.0) <= 5.0
    assert identify_recording(sweep).generation == "invivo"


def test_from_log_rejects_a_file_that_is_not_a_session(tmp_path, capsys):
    from lapdrake.cli import main
    from lapdrake.recording.mcap_writer import McapWriter

    plain = tmp_path / "plain.mcap"
    with McapWriter(plain) as w:
        w.write_log("hello", 1.0)
    assert main(["identify", "--from-log", str(plain)]) == 2   # an input error (lapdrake.cli exit-status policy)
    assert "not a swept-sine session" in capsys.readouterr().err
    assert main(["identify"]) == 2
