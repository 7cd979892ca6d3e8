"""Board → host clock mapping by lower-envelope regression (paper Sec. III-A, "Synchronization")."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from lapdrake.logger.clock import least_squares_fit, lower_envelope_fit, map_samples
from lapdrake.logger.firmware import simulate_logger
from lapdrake.logger.params import load_logger_params


def _stamps(rng, n=3000, rate=1 + 40e-6, offset=-1000.0123, jitter_mean=0.005):
    board = np.sort(rng.uniform(1000.0, 1120.0, n))
    host = rate * board + offset + rng.exponential(jitter_mean, n)
    return board, host, rate, offset


def test_lower_envelope_recovers_offset_where_least_squares_is_biased():
    board, host, rate, offset = _stamps(np.random.default_rng(0))
    true = rate * board + offset
    envelope = lower_envelope_fit(board, host)
    ls = least_squares_fit(board, host)
    # One-sided exponential jitter of mean 5 ms: least squares absorbs the mean into the offset ...
    assert abs(np.mean(ls.to_host(board) - true)) > 4e-3
    # ... the envelope sits on the fastest packets: with 3000 packets the smallest jitter near each end
    # is a few µs, far inside the 1 ms requirement.
    assert np.max(np.abs(envelope.to_host(board) - true)) < 1e-3
    assert abs(envelope.drift_ppm - 40.0) < 1.0


def test_envelope_lies_under_every_stamp():
    board, host, *_ = _stamps(np.random.default_rng(1), n=500)
    envelope = lower_envelope_fit(board, host)
    assert np.min(host - envelope.to_host(board)) > -1e-7  # LP feasibility tolerance, 0.1 µs


def test_firmware_stamps_map_within_a_millisecond():
    # The simulated logger's own stamps: BLE connection events, retransmissions and host jitter.
    params = load_logger_params(generation="invivo")
    t = np.arange(0.0, 60.0, 0.005)
    z = np.zeros_like(t)
    s = simulate_logger(t, z, z + 0.6, z, z + 0.12, z + 0.5, params, np.random.default_rng(2))["imu"]
    clock = lower_envelope_fit(s.board_time_s, s.host_time_s)
    mapped = map_samples(s, clock)
    # The envelope's reference is the packet's departure plus the minimum transport (1.2 ms air time +
    # host stack); the true departure of loop iteration k is its board time mapped by the true clock.
    c = params.clock
    departure = (s.board_time_s - c.offset_s) / (1 + c.drift_ppm * 1e-6)
    offset = mapped.host_time_s - departure
    assert np.ptp(offset) < 1e-4  # one line: drift removed to 0.1 ms over a minute
    assert 0.0 <= np.median(offset) - params.link.min_delay_s < 1e-3
    assert abs(clock.drift_ppm + c.drift_ppm) < 1.0  # host per board second: 1/(1 + drift)


@settings(max_examples=40, deadline=None)
@given(drift_ppm=st.floats(-200, 200), offset_s=st.floats(-1e4, 1e4), jitter_s=st.floats(1e-5, 0.05),
       n=st.integers(10, 400), seed=st.integers(0, 2 ** 16))
def test_envelope_is_exact_when_the_fastest_packets_bracket_the_data(drift_ppm, offset_s, jitter_s, n, seed):
    # If one packet near each end arrived with zero jitter, the true line is feasible and touches the
    # data at both ends; no other feasible line is higher at the mean board time, so the LP returns it.
    rng = np.random.default_rng(seed)
    board = np.sort(rng.uniform(0.0, 300.0, n))
    jitter = rng.exponential(jitter_s, n)
    jitter[0] = jitter[-1] = 0.0
    rate = 1 + drift_ppm * 1e-6
    host = rate * board + offset_s + jitter
    envelope = lower_envelope_fit(board, host)
    assert np.max(np.abs(envelope.to_host(board) - (rate * board + offset_s))) < 1e-6
    assert np.min(host - envelope.to_host(board)) > -1e-6
