"""Logger firmware described in data (issue 24, item 3): the station's decoder reads a YAML firmware
description (UUIDs, packet fields, scales, counter and clock widths, clock units); lapdrake's own is the
default and ships as package data; the fuzzed decoder runs on every shipped description."""

import time

import numpy as np
import pytest
from hypothesis import given, settings

from lapdrake.logger.ble_fake import FakeBleTransport, FakePeripheral, firmware_payloads
from lapdrake.logger.ble_link import DEFAULT_CHARACTERISTIC_UUID, BleLoggerThread, LinkParams, LoggerLink, wait_until
from lapdrake.logger.ble_packet import PACKET_SIZE, PacketDecoder, encode_packet
from lapdrake.logger.firmware_description import (DEFAULT_FIRMWARE, FirmwareDescriptionError, load_firmware,
                                                  shipped_firmware_descriptions)
from lapdrake.resources import diagram_file
from logger_packets import decode_stream, packet_streams, sample_imu

SHIPPED = shipped_firmware_descriptions()


def test_lapdrake_s_own_firmware_is_the_default_and_ships_as_package_data():
    assert DEFAULT_FIRMWARE in SHIPPED and len(SHIPPED) >= 2, SHIPPED
    assert diagram_file(DEFAULT_FIRMWARE).is_file()
    own = load_firmware("")
    assert own is load_firmware(DEFAULT_FIRMWARE)
    assert own.size == PACKET_SIZE == 40 and own.firmware.characteristic_uuid == DEFAULT_CHARACTERISTIC_UUID
    assert PacketDecoder().layout is own


@pytest.mark.parametrize("name", SHIPPED)
def test_a_packet_round_trips_within_its_described_quanta(name):
    layout = load_firmware(name)
    fw = layout.firmware
    data = encode_packet(7, 12.345678, sample_imu(), 0.1234, np.array([0.42, 2300.0]), layout)
    assert len(data) == layout.size
    p = PacketDecoder(layout).decode(data)
    assert p.seq == 7 and abs(p.board_time_s - 12.345678) <= fw.clock_unit_s
    for i, q in enumerate(("qw", "qx", "qy", "qz", "gx", "gy", "gz", "ax", "ay", "az")):
        field = layout.field(q)
        tolerance = 1e-6 if field.type == "f32" else 0.5 * abs(field.scale) + 1e-12
        assert abs(p.imu[i] - sample_imu()[i]) <= tolerance, (q, p.imu[i])
    assert abs(p.range_m - 0.1234) <= 0.5 * layout.field("range").scale + 1e-12
    assert p.hall[1] == 2300
    if layout.field("jaw_aperture") is not None:
        assert abs(p.hall[0] - 0.42) <= layout.field("jaw_aperture").scale
    else:
        assert np.isnan(p.hall[0])  # this firmware sends no aperture: "no sample", never a made-up value
    missing = PacketDecoder(layout).decode(encode_packet(0, 0.0, sample_imu(), np.nan, np.array([np.nan, np.nan]), layout))
    assert np.isnan(missing.range_m) and np.all(np.isnan(missing.hall))


@pytest.mark.parametrize("name", SHIPPED)
def test_the_board_clock_and_the_counter_unwrap_at_their_described_widths(name):
    layout = load_firmware(name)
    fw = layout.firmware
    d = PacketDecoder(layout)
    wrap_s = (1 << fw.clock_bits) * fw.clock_unit_s
    period = 0.01
    times = wrap_s - 0.05 + period * np.arange(10)
    seqs = (1 << fw.sequence_bits) - 5 + np.arange(10)  # the counter wraps too
    out = [d.decode(encode_packet(int(s), float(t), sample_imu(), 0.1, np.array([0.5, 2000]), layout))
           for s, t in zip(seqs, times)]
    assert all(p is not None for p in out), d.dropped
    np.testing.assert_allclose(np.diff([p.board_time_s for p in out]), period, atol=2 * fw.clock_unit_s)
    assert [p.seq for p in out] == [int(s) % (1 << fw.sequence_bits) for s in seqs]


@pytest.mark.parametrize("name", SHIPPED)
def test_the_decoder_never_raises_and_counts_every_packet_it_drops_on_every_shipped_description(name):
    layout = load_firmware(name)

    @settings(max_examples=150, deadline=None)
    @given(packet_streams(layout.size))
    def fuzz(items):
        d = PacketDecoder(layout)
        n = decode_stream(d, items, layout)
        assert d.accepted + sum(d.dropped.values()) == n

    fuzz()


def test_a_logger_link_reads_another_firmware_through_its_description_and_its_characteristic():
    layout = load_firmware("logger_firmware_example_compact.yaml")
    offsets, payloads = firmware_payloads("invivo", 2.0, seed=3, layout=layout)
    assert all(len(p) == layout.size for p in payloads)

    def run(params):
        peripheral = FakePeripheral("AA:BB:CC:00:00:07", "lab-logger", offsets, payloads,
                                    characteristic_uuid=layout.firmware.characteristic_uuid)
        link = LoggerLink(params, FakeBleTransport([peripheral]), time.monotonic)
        thread = BleLoggerThread({"left": link}).start()
        try:
            wait_until(lambda: link.decoder.accepted > 100 or link.last_error, 10.0)
        finally:
            thread.stop()
        return link

    link = run(LinkParams(address="AA:BB:CC:00:00:07", layout=layout))
    assert link.decoder.accepted > 100 and sum(link.decoder.dropped.values()) == 0, link.stats()
    samples = link.drain()
    depth = np.array([s.packet.range_m for s in samples])
    assert np.all(np.isfinite(depth[-50:])) and np.all(np.isnan([s.packet.hall[0] for s in samples]))
    # lapdrake's own layout reads none of it (and subscribes to a characteristic this firmware lacks).
    wrong = run(LinkParams(address="AA:BB:CC:00:00:07"))
    assert wrong.decoder.accepted == 0 and "characteristic" in wrong.last_error, wrong.stats()


def _description(tmp_path, text):
    path = tmp_path / "ours.yaml"
    path.write_text(text)
    return str(path)


def test_a_wrong_description_names_its_file_and_key(tmp_path):
    own = diagram_file(DEFAULT_FIRMWARE).read_text()
    cases = {
        own.replace("sequence_bits: 16", "sequence_bits: 20"): "sequence_bits",
        own.replace("{name: qz, type: i16", "{name: qq, type: i16"): "fields[7].name",
        own.replace("{name: seq, type: u16}", "{name: seq, type: u24}"): "fields[2].type",
        own.replace("    - {name: crc, type: u16}\n", ""): "crc",
        own.replace("clock_unit_s: 1.0e-6", "clock_unit_s: 0.0"): "clock_unit_s",
        own.replace("byte_order: little", "byte_order: middle"): "byte_order",
        own.replace("  crc: crc16_ccitt_false", "  crc: crc16_ccitt_false\n  mtu: 247"): "mtu",
    }
    for text, key in cases.items():
        path = _description(tmp_path, text)
        with pytest.raises(FirmwareDescriptionError) as e:
            load_firmware(path)
        assert path in str(e.value) and key in str(e.value), str(e.value)


def test_the_hardware_station_refuses_a_missing_description_in_one_line(tmp_path):
    from lapdrake.scenario import ScenarioError, load_scenario
    from lapdrake.stations.hardware_station import make_hardware_io
    from lapdrake.stations.rig import resolve_rig
    scenario = load_scenario(diagram_file("hardware.yaml"))
    scenario.station.logger_firmware = str(tmp_path / "nothing.yaml")
    with pytest.raises(ScenarioError, match="station.logger_firmware.*nothing.yaml"):
        make_hardware_io(scenario.station, resolve_rig(scenario.rig))
