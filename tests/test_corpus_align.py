"""The per-channel alignment core (lapdrake.corpus.align) and the export's chunk labels."""

import dataclasses

import numpy as np
import pytest
from pydrake.math import RotationMatrix

from lapdrake.contract import LoggerChannelSamples
from lapdrake.corpus.align import (AlignParams, align_arm, invert_first_order_lag, query_shift_s,
                                   trocar_angles_from_quaternions)
from lapdrake.corpus.export import chunk_deltas
from lapdrake.geometry import (TrocarCoordinates, rotation_from_trocar, tip_deltas_in_anchor_frame,
                               tip_pose_from_trocar, trocar_from_rotation, wrap_angle)
from lapdrake.latency import EXVIVO, LatencyTable

FPS = 30.0
SHAFT_M = 0.30


def _quaternion(roll, depression, heading, mount=0.0):
    q = rotation_from_trocar(roll, depression, heading).multiply(RotationMatrix.MakeZRotation(mount)).ToQuaternion()
    return [q.w(), q.x(), q.y(), q.z()]


def _delayed_step_channels(step_s, delay_s, roll=(0.0, 0.6), depth=(0.05, 0.10), jaw=(1.0, 0.0),
                           rate_hz=1000.0, t0=100.0, t1=103.0):
    """Channels whose value steps at true time step_s and reaches the host delay_s[channel] later."""
    channels = {}
    for name, before_after in (("imu", roll), ("tof", depth), ("hall", jaw)):
        host = np.arange(t0, t1, 1.0 / rate_hz)
        after = host - delay_s[name] >= step_s
        v = np.where(after, before_after[1], before_after[0])
        if name == "imu":
            values = np.array([_quaternion(r, 0.5, 0.2) + [0] * 6 for r in (before_after)])[after.astype(int)]
        elif name == "tof":
            values = (SHAFT_M - v)[:, None]
        else:
            values = np.column_stack([v, 1000 + 1000 * v])
        channels[name] = LoggerChannelSamples(host, host - t0, values)
    return channels


def test_exvivo_shifts_relative_to_image_match_the_paper():
    # Paper Sec. III-B: -17, +307, +37 ms for attitude, depth, jaw relative to the image.
    shifts_ms = [1000 * query_shift_s(EXVIVO, c, AlignParams()) for c in ("imu", "tof", "hall")]
    np.testing.assert_allclose(shifts_ms, [-17.0, 307.0, 37.0], atol=1e-9)
    # Lag inversion leaves only L to shift over (its smoother is zero-phase).
    inv = AlignParams(invert_lag=True)
    assert 1000 * query_shift_s(EXVIVO, "tof", inv) == pytest.approx(24.0 - 42.0)
    assert 1000 * query_shift_s(EXVIVO, "imu", inv) == pytest.approx(-17.0)  # T = 0: shift as before


@pytest.mark.parametrize("channel", ["imu", "tof", "hall"])
def test_delayed_step_lands_on_the_first_image_captured_after_it(channel):
    # Each channel's step reaches the host L + T late (ex-vivo), each image L_endoscope late. The step
    # happens 15 ms after frame 30 is captured: compensated, it first shows in frame 31.
    capture = 100.5 + np.arange(60) / FPS
    step_s = capture[30] + 0.015
    delay = {c: EXVIVO.channel(c).total_ms / 1000 for c in ("imu", "tof", "hall")}
    channels = _delayed_step_channels(step_s, delay)
    t_image = capture + EXVIVO.endoscope_ms / 1000
    track = align_arm(channels, t_image, EXVIVO, SHAFT_M)
    signal = {"imu": track.tip_state[:, 0], "tof": track.tip_state[:, 3], "hall": -track.jaw}[channel]
    midpoint = 0.5 * (signal[0] + signal[-1])
    first = int(np.argmax(signal > midpoint))
    assert first == 31
    assert np.all(signal[:31] < midpoint) and np.all(signal[31:] > midpoint)
    # Uncompensated (no shifts) the step lands where the raw delays put it: depth 9 frames late, jaw 1
    # late, attitude 1 early (its 25 ms is shorter than the endoscope's 42 ms).
    raw = align_arm(channels, t_image, LatencyTable(), SHAFT_M)
    raw_signal = {"imu": raw.tip_state[:, 0], "tof": raw.tip_state[:, 3], "hall": -raw.jaw}[channel]
    expected_late = int(np.ceil((capture[30] + 0.015 + delay[channel] - t_image[0]) * FPS))
    assert int(np.argmax(raw_signal > midpoint)) == expected_late
    assert expected_late == {"imu": 30, "tof": 40, "hall": 32}[channel]


def test_quaternion_angles_match_geometry_and_undo_the_mount_roll():
    rng = np.random.default_rng(3)
    for _ in range(20):
        roll, depression, heading = rng.uniform(-3, 3), rng.uniform(-1.3, 1.3), rng.uniform(-3, 3)
        for mount in (0.0, np.pi):
            q = np.array([_quaternion(roll, depression, heading, mount)])
            got = trocar_angles_from_quaternions(q, mount)[0]
            ref = trocar_from_rotation(rotation_from_trocar(roll, depression, heading))
            np.testing.assert_allclose(wrap_angle(got - np.array(ref)), 0.0, atol=1e-9)


def test_depth_is_shaft_length_minus_range_and_validity_marks_the_span():
    channels = _delayed_step_channels(101.0, {"imu": 0.0, "tof": 0.0, "hall": 0.0}, t0=100.0, t1=102.0)
    track = align_arm(channels, [99.0, 100.5, 103.0], LatencyTable(), SHAFT_M)
    np.testing.assert_allclose(track.tip_state[1, 3], 0.05)
    assert track.valid.tolist() == [False, True, False]
    assert track.reached.tolist() == [True, True, False]


def test_lag_inversion_undoes_a_firmware_ema_on_a_60hz_log_of_a_30hz_filter():
    # A depth ramp through the ex-vivo EMA (alpha 0.1 every 34 ms, logged at 60 Hz with repeats).
    period, alpha = 0.034, 0.1
    ranges_t = np.arange(0.0, 6.0, period)
    truth = 0.10 + 0.02 * np.sin(2 * np.pi * 0.5 * ranges_t)
    y = np.empty_like(truth)
    state = truth[0]
    for i, x in enumerate(truth):
        state += alpha * (x - state)
        y[i] = state
    log_t = np.arange(0.0, 6.0, 1 / 60)
    logged = y[np.searchsorted(ranges_t, log_t, side="right") - 1][:, None]
    T_s = -period / np.log(1 - alpha)
    t, x = invert_first_order_lag(log_t, log_t, logged, T_s, smoothing_s=0.0)
    # Each distinct logged value is placed at the first row that carries it; there it is the truth.
    source = np.searchsorted(ranges_t, t, side="right") - 1
    np.testing.assert_allclose(x[1:, 0], truth[source[1:]], atol=1e-12)  # noise-free: exact
    assert np.sqrt(np.mean((logged[:, 0] - truth[np.searchsorted(ranges_t, log_t, "right") - 1]) ** 2)) > 5e-3


def test_chunk_deltas_equal_geometry_tip_deltas_in_anchor_frame():
    rng = np.random.default_rng(5)
    tip_state = np.stack([rng.uniform(-3, 3, (4, 16)), rng.uniform(-1.2, 1.2, (4, 16)),
                          rng.uniform(-3, 3, (4, 16)), rng.uniform(0.0, 0.2, (4, 16))], axis=-1)
    got = chunk_deltas(tip_state)
    origin = np.zeros(3)
    for k in range(4):
        X_anchor = tip_pose_from_trocar(origin, TrocarCoordinates.from_array(tip_state[k, 0]))
        p_WE = np.array([tip_pose_from_trocar(origin, TrocarCoordinates.from_array(s)).translation()
                         for s in tip_state[k]])
        ref = tip_deltas_in_anchor_frame(X_anchor, p_WE, tip_state[k, :, 0], tip_state[k, 0, 0])
        np.testing.assert_allclose(got[k], ref, atol=1e-12)


def test_lag_inversion_beats_the_shift_on_ex_vivo_depth():
    from lapdrake.corpus.synthetic import EXVIVO_STANDIN, make_episode
    episode, truth = make_episode("exvivo", duration_s=12.0, seed=21)
    t_img = episode.frame_times_s
    true_depth = truth.tip_state(t_img - EXVIVO_STANDIN.endoscope_L_s)[:, 0, 3]
    # The stand-in's ToF has no range offset, so the shipped table's depth calibration (which removes
    # the firmware logger's +4 mm) is left out: only the latencies are under test here.
    table = dataclasses.replace(EXVIVO, depth_gain=1.0, depth_offset_m=0.0)
    rms = {}
    for name, table, params in (("none", LatencyTable(), AlignParams()), ("shift", table, AlignParams()),
                                ("invert", table, AlignParams(invert_lag=True))):
        track = align_arm(episode.loggers["left"], t_img, table, SHAFT_M, np.pi, params)
        ok = track.valid
        rms[name] = np.sqrt(np.mean((track.tip_state[ok, 3] - true_depth[ok]) ** 2))
    assert rms["shift"] < 0.8 * rms["none"]
    assert rms["invert"] < 0.5 * rms["shift"]


def test_export_depth_calibration_removes_a_tof_range_offset():
    # A logger whose ranges read 4 mm long (the ex-vivo firmware's offset): uncalibrated, exported depth
    # sits 4 mm short of the truth; with the table's calibration the bias is gone. What remains is the
    # compensated channel's dynamic error, zero-mean over an episode (0.5 mm allows for it).
    from lapdrake.corpus.export import export_arrays
    from lapdrake.corpus.synthetic import INVIVO_STANDIN, make_episode
    from lapdrake.latency import INVIVO
    episode, truth = make_episode("invivo", duration_s=12.0, seed=4)
    offset_m = 0.004
    loggers = {arm: {**channels, "tof": LoggerChannelSamples(
        channels["tof"].host_time_s, channels["tof"].board_time_s, channels["tof"].values + offset_m)}
        for arm, channels in episode.loggers.items()}
    episode = dataclasses.replace(episode, loggers=loggers)
    t_img = episode.frame_times_s
    true_depth = truth.tip_state(t_img - INVIVO_STANDIN.endoscope_L_s)[:, :, 3]
    uncalibrated = dataclasses.replace(INVIVO, depth_gain=1.0, depth_offset_m=0.0)
    bias = {}
    for name, table in (("uncalibrated", uncalibrated),
                        ("calibrated", dataclasses.replace(uncalibrated, depth_offset_m=offset_m))):
        arrays = export_arrays(episode, table)
        ok = arrays["valid"]
        bias[name] = np.mean(arrays["tip_state"][ok, :, 3] - true_depth[ok])
    assert abs(bias["uncalibrated"] + offset_m) < 0.0005
    assert abs(bias["calibrated"]) < 0.0005
