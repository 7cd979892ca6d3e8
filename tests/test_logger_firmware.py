"""The logger firmware model: latencies emerge from the firmware, quirks and stamps are as documented."""

import dataclasses

import numpy as np
import pytest

from lapdrake.logger import decode, firmware
from lapdrake.logger.params import dump_logger_params, load_logger_params, replace
from lapdrake.logger.clock import lower_envelope_fit, map_samples

RATE = 200.0


def _run(params, x, t, seed=0):
    return firmware.simulate_logger(t, *x, params, np.random.default_rng(seed))


def _still(t):
    z = np.zeros_like(t)
    return [z, z + 0.6, z, z + 0.12, z + 0.5]


@pytest.mark.parametrize("generation", ["exvivo", "invivo"])
def test_generation_yaml_loads_and_round_trips(generation):
    p = load_logger_params(generation=generation)
    assert p.generation == generation
    assert load_logger_params(data=dump_logger_params(p)) == p
    with pytest.raises(RuntimeError, match="unknown to the schema"):
        load_logger_params(data="tof: {ema_alfa: 0.2}\n")
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.tof.ema_alpha = 0.3


def _depth_step(generation, duration_s, step_s):
    """A noise-free logger of `generation` under a 10 mm insertion step (0.12 → 0.13 m at `step_s`):
    its parameters, its ToF samples and the depth they decode to."""
    p = load_logger_params(generation=generation)
    p = replace(replace(p, "tof.noise_std_m", 0.0), "tof.quantum_m", 0.0)
    t = np.arange(0.0, duration_s, 1 / RATE)
    x = _still(t)
    x[3] = np.where(t >= step_s, 0.13, 0.12)
    tof = _run(p, x, t)["tof"]
    return p, tof, decode.depth_from_range(tof.values[:, 0], p.shaft_length_m, p.tof.range_offset_m)


def test_exvivo_depth_step_response_is_the_firmware_ema():
    # A 10 mm depth step: the EMA (α = 0.1 per 34 ms range) reaches 63 % after ≈ −P/ln(1−α) ≈ 323 ms
    # plus the integration/read/transport delays (≈ 20 ms); one range period of slack for the phases.
    p, tof, depth = _depth_step("exvivo", 5.0, 2.0)
    t63 = tof.host_time_s[np.argmax(depth >= 0.12 + 0.0063)] - 2.0
    T = -p.tof.ranging_period_s / np.log(1 - p.tof.ema_alpha)
    assert abs(t63 - (T + 0.02)) < p.tof.ranging_period_s


def test_invivo_depth_moving_average_settles_after_five_ranges():
    _, tof, depth = _depth_step("invivo", 3.0, 1.0)
    settled = tof.host_time_s[np.argmax(depth >= 0.13 - 1e-9)] - 1.0
    # 5 ranges of 20 ms + integration (20 ms) + read, hold and link: 100–150 ms.
    assert 0.10 < settled < 0.15


def test_tof_reports_whole_millimetres():
    p = load_logger_params(generation="invivo")
    p = replace(replace(p, "tof.filter", "none"), "link.loss_probability", 0.0)
    t = np.arange(0.0, 2.0, 1 / RATE)
    r = _run(p, _still(t), t)["tof"].values[:, 0]
    assert np.allclose(r * 1000, np.round(r * 1000), atol=1e-9)
    assert 0.5e-3 < np.std(r) < 2e-3  # 1 mm noise, quantised


def test_exvivo_quaternion_carries_the_upside_down_mount_and_readers_undo_it():
    p = load_logger_params(generation="exvivo")
    t = np.arange(0.0, 3.0, 1 / RATE)
    x = _still(t)
    x[0] = np.full_like(t, 0.2)
    imu = _run(p, x, t)["imu"]
    roll, depression, _ = decode.trocar_angles_from_quaternions(imu.values[:, :4], p.imu.mount_roll_rad)
    naive, _, _ = decode.trocar_angles_from_quaternions(imu.values[:, :4], 0.0)
    assert np.allclose(roll, 0.2, atol=0.01) and np.allclose(depression, 0.6, atol=0.01)
    assert np.allclose(np.abs(_wrap(naive - 0.2)), np.pi, atol=0.01)
    # At rest the accelerometer reads +g along the board's "up": the board z axis is the shaft.
    f = imu.values[:, 7:10]
    assert np.allclose(np.linalg.norm(f, axis=1), firmware.GRAVITY_M_S2, atol=0.3)


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def test_host_stamps_are_in_order_and_only_ever_late():
    p = load_logger_params(generation="invivo")
    t = np.arange(0.0, 30.0, 1 / RATE)
    s = _run(p, _still(t), t)["imu"]
    assert np.all(np.diff(s.host_time_s) >= 0)
    departure = firmware.host_time_of_board(p, s.board_time_s)
    assert np.min(s.host_time_s - departure) >= p.link.min_delay_s
    # Packet loss: about 0.5 % of the 100 Hz notifications never arrive.
    expected = (t[-1] - t[0]) * p.link.rate_hz
    assert 0.98 * expected < len(s) < 0.999 * expected


def test_heading_drifts_but_roll_and_depression_do_not():
    p = load_logger_params(generation="invivo")
    t = np.arange(0.0, 20.0, 1 / RATE)
    imu = _run(p, _still(t), t)["imu"]
    roll, depression, heading = decode.trocar_angles_from_quaternions(imu.values[:, :4])
    assert abs(np.unwrap(heading)[-1] - np.unwrap(heading)[0] - 20 * p.imu.heading_drift_rad_s) < 0.01
    assert np.ptp(roll) < 0.02 and np.ptp(depression) < 0.02


def test_jaw_delay_emerges_from_the_adc_averaging_window():
    # A jaw ramp: the reported aperture lags by the ring buffer's group delay (N−1)/2 ADC periods plus
    # half an ADC period of hold and the link (≈ 2–4 ms).
    t = np.arange(0.0, 4.0, 1 / RATE)
    for generation, window in [("exvivo", 30), ("invivo", 16)]:
        p = load_logger_params(generation=generation)
        assert p.hall.window_samples == window
        x = _still(t)
        x[4] = 0.2 + 0.15 * t
        raw = _run(p, x, t)["hall"]
        hall = map_samples(raw, lower_envelope_fit(raw.board_time_s, raw.host_time_s))
        steady = hall.host_time_s > 1.0
        delay = np.median(hall.host_time_s[steady] - (hall.values[steady, 0] - 0.2) / 0.15)
        group = (window - 1) / 2 / p.hall.sample_rate_hz
        assert group + 0.001 < delay < group + 0.008


def test_same_seed_same_samples_other_seed_other_noise():
    p = load_logger_params(generation="exvivo")
    t = np.arange(0.0, 2.0, 1 / RATE)
    a, b, c = (_run(p, _still(t), t, seed) for seed in (5, 5, 6))
    assert np.array_equal(a["imu"].values, b["imu"].values)
    assert not np.array_equal(a["imu"].values, c["imu"].values)


def test_chunked_firmware_equals_one_call():
    # The Drake system runs the firmware in 5 ms chunks; noise indexed by event keeps it identical.
    p = load_logger_params(generation="invivo")
    t = np.arange(0.0, 2.0, 1 / RATE)
    truth = firmware.Truth(t, *[np.sin(k * t) * 0.1 + 0.3 for k in range(1, 6)])
    state = firmware.initial_state(p, 11, 0.0)
    _, whole = firmware.advance(p, state, truth, 1.9)
    chunks = []
    for t_until in np.arange(0.005, 1.9001, 0.005):
        state, packets = firmware.advance(p, state, truth, t_until)
        chunks.append(packets)
    assert np.array_equal(np.concatenate([c.board_s for c in chunks]), whole.board_s)
    assert np.allclose(np.concatenate([c.tof for c in chunks]), whole.tof, equal_nan=True)
    assert np.allclose(np.concatenate([c.hall for c in chunks]), whole.hall)
    assert np.allclose(np.concatenate([c.imu for c in chunks]), whole.imu)


@pytest.mark.parametrize("generation, seed", [("exvivo", 6), ("invivo", 4), ("invivo", 6)])
def test_no_channel_publishes_a_value_before_its_sensor_has_one(generation, seed):
    # These boot phases put the first main-loop iteration before the ADC timer's first sample: the
    # firmware's Hall mean is still empty (NaN) then, as the ToF output is before the first range.
    p = load_logger_params(generation=generation)
    t = np.arange(0.0, 1.0, 1 / RATE)
    truth = firmware.Truth(t, *_still(t))
    state = firmware.initial_state(p, seed, 0.0)
    _, packets = firmware.advance(p, state, truth, 0.9)
    assert np.isnan(packets.hall[0]).all()  # the start-up case the seeds were picked for
    published = packets.samples()
    for name, samples in published.items():
        assert len(samples) > 0 and np.all(np.isfinite(samples.values)), name
    # Only the rows without a value are left out; the first Hall row follows the first ADC sample.
    assert len(published["hall"]) == len(packets) - 1
    first_adc = firmware.host_time_of_board(p, state.adc0_board_s)
    assert published["hall"].host_time_s[0] > first_adc
