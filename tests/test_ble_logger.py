"""The loggers over BLE: the one packet layout, the decoder under bad input, and the connection loop
through a transport at bleak's interface that replays the firmware model (no adapter here)."""

import time

import numpy as np
from hypothesis import given, settings

from lapdrake.logger.ble_fake import FakeBleTransport, FakePeripheral, firmware_payloads
from lapdrake.logger.ble_link import BleLoggerThread, LinkParams, LoggerLink, wait_until
from lapdrake.logger.ble_packet import PACKET_SIZE, PacketDecoder, encode_packet
from logger_packets import decode_stream, packet_streams, sample_imu


def test_a_packet_round_trips_within_its_fixed_point_quanta():
    data = encode_packet(7, 12.345678, sample_imu(), 0.1234, np.array([0.42, 2300.0]))
    assert len(data) == PACKET_SIZE
    p = PacketDecoder().decode(data)
    assert p.seq == 7 and abs(p.board_time_s - 12.345678) < 1e-6
    # Q14 quaternion, Q9 gyro, Q8 accel: half a quantum each.
    np.testing.assert_allclose(p.imu[:4], sample_imu()[:4], atol=0.5 / 2 ** 14)
    np.testing.assert_allclose(p.imu[4:7], sample_imu()[4:7], atol=0.5 / 2 ** 9)
    np.testing.assert_allclose(p.imu[7:], sample_imu()[7:], atol=0.5 / 2 ** 8)
    assert abs(p.range_m - 0.1234) <= 0.5e-4 and abs(p.hall[0] - 0.42) < 1e-4 and p.hall[1] == 2300


def test_values_that_do_not_exist_yet_decode_as_nan():
    p = PacketDecoder().decode(encode_packet(0, 0.0, sample_imu(), np.nan, np.array([np.nan, np.nan])))
    assert np.isnan(p.range_m) and np.all(np.isnan(p.hall))


def test_duplicates_are_dropped_by_sequence_number_and_counted():
    d = PacketDecoder()
    a = encode_packet(1, 0.01, sample_imu(), 0.1, np.array([0.5, 2000]))
    b = encode_packet(2, 0.02, sample_imu(), 0.1, np.array([0.5, 2000]))
    assert [d.decode(x) is not None for x in (a, a, b, b, a)] == [True, False, True, False, False]
    assert d.dropped["duplicate"] == 3 and d.accepted == 2


def test_the_board_clock_is_unwrapped_across_its_32_bit_microsecond_wrap():
    d = PacketDecoder()
    wrap_s = 2 ** 32 * 1e-6
    times = [wrap_s - 0.02, wrap_s - 0.01, wrap_s + 0.0, wrap_s + 0.01]
    out = [d.decode(encode_packet(i, t, sample_imu(), 0.1, np.array([0.5, 2000]))).board_time_s for i, t in enumerate(times)]
    np.testing.assert_allclose(np.diff(out), 0.01, atol=2e-6)


@settings(max_examples=200, deadline=None)
@given(packet_streams(PACKET_SIZE))
def test_the_decoder_never_raises_and_counts_every_packet_it_drops(items):
    d = PacketDecoder()
    n = decode_stream(d, items)
    assert d.accepted + sum(d.dropped.values()) == n


def _link(offsets, payloads, **peripheral):
    p = FakePeripheral("AA:BB:CC:00:00:01", "lapdrake-left", offsets, payloads)
    for k, v in peripheral.items():
        setattr(p, k, v)
    link = LoggerLink(LinkParams(address="AA:BB:CC:00:00:01", backoff_initial_s=0.02), FakeBleTransport([p]),
                      time.monotonic)
    return p, link


def test_a_logger_reconnects_after_a_disconnect_resumes_and_reports_the_gap():
    offsets, payloads = firmware_payloads("invivo", duration_s=3.0)
    p, link = _link(offsets, payloads, duplicate_after_reconnect=True)
    thread = BleLoggerThread({"left": link}).start()
    try:
        assert wait_until(lambda: link.decoder.accepted > 30, 3.0)
        thread.call(p.drop_connection)
        assert wait_until(lambda: link.connects == 2 and link.gaps_s, 3.0)
        before = link.decoder.accepted
        assert wait_until(lambda: link.decoder.accepted > before + 30, 3.0)
    finally:
        thread.stop()
    samples = link.drain()
    seqs = [s.packet.seq for s in samples]
    assert len(seqs) == len(set(seqs))                       # every duplicate delivery dropped
    assert link.decoder.dropped["duplicate"] > 20            # after the reconnect each came twice
    assert 0.0 < link.gaps_s[0] < 1.0 and link.callback_errors == 0
    # The lower-envelope map never places a sample after its receipt, and removes arrival jitter (the
    # bound leaves room for a loaded 2-core machine's scheduling: 12 ms seen at load 6, 1-3 ms quiet).
    lag = np.array([s.receive_s - s.host_s for s in samples])
    assert np.all(lag >= 0.0) and np.median(lag[-50:]) < 0.03


def test_a_logger_that_cannot_be_found_is_retried_with_backoff():
    offsets, payloads = firmware_payloads("invivo", duration_s=1.0)
    p, link = _link(offsets, payloads, available=False)
    thread = BleLoggerThread({"left": link}).start()
    try:
        assert wait_until(lambda: "not found" in link.last_error, 2.0)
        p.available = True
        assert wait_until(lambda: link.decoder.accepted > 5, 3.0)
    finally:
        thread.stop()
