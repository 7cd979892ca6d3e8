"""The in-vivo logger's BLE notification: one packet per firmware main-loop iteration (the one layout).

Every notification of the logger's notify characteristic carries exactly one packet, little-endian,
40 bytes (it needs an ATT MTU of at least 43; the nRF52840 negotiates 247):

| offset | type | field | unit / scaling |
|---|---|---|---|
| 0 | u8 | magic | 0xA5 |
| 1 | u8 | version | 1 |
| 2 | u16 | seq | main-loop counter mod 2^16 (duplicates and loss are found from it) |
| 4 | u32 | board_time_us | board clock, µs mod 2^32 (wraps every 71.6 min; unwrapped by the decoder) |
| 8 | 4 × i16 | quaternion w x y z | Q14 (the BNO085 rotation vector's own fixed point) |
| 16 | 3 × i16 | gyro x y z, board frame | Q9 rad/s (BNO085 calibrated gyroscope) |
| 22 | 3 × i16 | accel x y z, board frame | Q8 m/s² (BNO085 accelerometer) |
| 28 | u16 | ToF range | 0.1 mm; 0xFFFF: no range yet |
| 30 | u16 | Hall raw ADC count | counts (the firmware's window mean, rounded); 0xFFFF: no sample yet |
| 32 | u16 | jaw aperture | 1/65534 of full travel (0 closed … 65534 open); 0xFFFF: no sample yet |
| 34 | u16 | flags | bit 0: ToF valid, bit 1: Hall valid (the rest reserved, 0) |
| 36 | u16 | reserved | 0 |
| 38 | u16 | crc | CRC-16/CCITT-FALSE over bytes 0 … 37 |

This table is lapdrake's own firmware; it is *data*, not code: diagrams/logger_firmware_lapdrake_v1.yaml
describes it (lapdrake.logger.firmware_description), and a lab whose firmware sends another layout
describes that instead (`station.logger_firmware`). `encode_packet` writes a packet of a described
layout (the simulated peripherals, lapdrake.logger.ble_fake and the sim-driver's, send the firmware
model's packets through it); `PacketDecoder` reads it on the host: it checks length, magic, version and
CRC (where the layout has them), drops a packet whose sequence number it has just seen (some bleak
releases deliver a notification twice after a reconnect), unwraps the board clock at its described
width and tick, and counts every packet it drops by reason. It never raises on bad input.
"""

from __future__ import annotations

import collections
import dataclasses
import struct

import numpy as np

MAGIC = 0xA5          # lapdrake's own firmware (diagrams/logger_firmware_lapdrake_v1.yaml)
VERSION = 1
PACKET_SIZE = 40      # lapdrake's own layout; another description's is its PacketLayout.size
NONE_U16 = 0xFFFF
# How many recent sequence numbers count as "just seen" (a duplicate arrives within a few packets);
# never more than a quarter of the counter's range (a short counter comes round again soon).
DUPLICATE_WINDOW = 64


def default_layout():
    """The checked layout of lapdrake's own firmware (the default description)."""
    from lapdrake.logger.firmware_description import load_firmware
    return load_firmware("")


def crc16_ccitt(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF), as the nRF SDK's crc16_compute."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


@dataclasses.dataclass(frozen=True)
class LoggerPacket:
    """One decoded packet: board time (s, unwrapped), imu (10,), range_m (NaN: none), hall (aperture,
    raw_adc) (NaN: none), and the sequence number."""

    seq: int
    board_time_s: float
    imu: np.ndarray
    range_m: float
    hall: np.ndarray


def _type_range(type_name: str):
    from lapdrake.logger.firmware_description import TYPES
    code = TYPES[type_name]
    bits = 8 * struct.calcsize(code)
    return (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if code.islower() else (0, (1 << bits) - 1)


def _raw(field, x: float):
    """The raw value a field sends for the physical value x (NaN: its `none`, else 0)."""
    if field.type == "f32":
        return float(x / field.scale) if np.isfinite(x) else (float("nan") if field.none is None else float(field.none))
    lo, hi = _type_range(field.type)
    if not np.isfinite(x):
        return int(field.none) if field.none is not None else 0
    if field.none == hi:
        hi -= 1
    elif field.none == lo:
        lo += 1
    return int(np.clip(np.round(x / field.scale), lo, hi))


def encode_packet(seq: int, board_time_s: float, imu, range_m: float, hall, layout=None) -> bytes:
    """The notification payload of one firmware packet (imu: qw qx qy qz gx gy gz ax ay az; hall:
    aperture 0…1, raw ADC) in `layout` (a firmware_description.PacketLayout; None: lapdrake's own)."""
    layout = layout or default_layout()
    fw = layout.firmware
    imu = np.asarray(imu, float)
    hall = np.asarray(hall, float)
    if not np.all(np.isfinite(hall)):
        hall = np.full(2, np.nan)  # the Hall channel's aperture and count come together or not at all
    physical = dict(zip(("qw", "qx", "qy", "qz", "gx", "gy", "gz", "ax", "ay", "az"), imu))
    physical.update(range=range_m, jaw_aperture=float(np.clip(hall[0], 0.0, 1.0)) if np.isfinite(hall[0])
                    else np.nan, hall_adc=hall[1])
    raw, flags = [], 0
    for f in fw.fields:
        if f.name in ("magic", "version"):
            raw.append(int(f.value))
        elif f.name == "seq":
            raw.append(int(seq) % (1 << fw.sequence_bits))
        elif f.name == "board_time":
            raw.append(int(round(board_time_s / fw.clock_unit_s)) % (1 << fw.clock_bits))
        elif f.name in ("flags", "reserved", "crc"):
            raw.append(0)
        else:
            x = float(physical[f.name])
            if np.isfinite(x) and f.valid_bit is not None:
                flags |= 1 << f.valid_bit
            raw.append(_raw(f, x))
    if "flags" in layout.index:
        raw[layout.index["flags"]] = flags
    data = layout.struct.pack(*raw)
    if fw.crc == "none":
        return data
    return data[:-2] + _CRC[fw.byte_order].pack(crc16_ccitt(data[:-2]))


_CRC = {"little": struct.Struct("<H"), "big": struct.Struct(">H")}
DROP_REASONS = ("length", "magic", "version", "crc", "duplicate")


class PacketDecoder:
    """Host-side reader of one logger's notifications (one per connection history, not thread-safe).

    `decode(data)` returns a LoggerPacket or None; `dropped` counts the None results by reason
    (DROP_REASONS). A duplicate is a sequence number among the last DUPLICATE_WINDOW accepted ones.
    The board clock is unwrapped against the previous accepted packet (a step back of less than half
    the wrap is a reordered packet, kept at its earlier time). `layout`: the firmware's
    (firmware_description.PacketLayout; None: lapdrake's own).
    """

    def __init__(self, layout=None):
        self.layout = layout or default_layout()
        fw = self.layout.firmware
        self.dropped = {reason: 0 for reason in DROP_REASONS}
        self.accepted = 0
        self._seq_mod, self._time_mod, self._tick_s = 1 << fw.sequence_bits, 1 << fw.clock_bits, fw.clock_unit_s
        self._recent = collections.deque(maxlen=max(1, min(DUPLICATE_WINDOW, self._seq_mod // 4)))
        self._recent_set: set = set()
        self._wraps = 0
        self._last_raw: int | None = None
        index = self.layout.index
        self._checks = [(index[n], self.layout.firmware.fields[index[n]].value, n)
                        for n in ("magic", "version") if n in index]
        self._values = [(n, index[n], fw.fields[index[n]]) for n in
                        ("qw", "qx", "qy", "qz", "gx", "gy", "gz", "ax", "ay", "az", "range", "jaw_aperture",
                         "hall_adc") if n in index]
        self._flags = index.get("flags")

    def _drop(self, reason: str):
        self.dropped[reason] += 1
        return None

    def _value(self, field, raw, flags) -> float:
        if field.none is not None and raw == field.none:
            return np.nan
        if field.valid_bit is not None and not (flags >> field.valid_bit) & 1:
            return np.nan
        x = float(raw) * field.scale
        return x if np.isfinite(x) else np.nan

    def decode(self, data) -> LoggerPacket | None:
        try:
            data = bytes(data)
        except (TypeError, ValueError):
            return self._drop("length")
        layout, fw = self.layout, self.layout.firmware
        if len(data) != layout.size:
            return self._drop("length")
        try:
            f = layout.struct.unpack(data)
        except struct.error:
            return self._drop("length")
        for i, value, name in self._checks:
            if f[i] != value:
                return self._drop(name)
        if fw.crc != "none" and crc16_ccitt(data[:-2]) != f[-1]:
            return self._drop("crc")
        seq = int(f[layout.index["seq"]]) % self._seq_mod
        raw_t = int(f[layout.index["board_time"]]) % self._time_mod
        if seq in self._recent_set:
            return self._drop("duplicate")
        if len(self._recent) == self._recent.maxlen:
            self._recent_set.discard(self._recent[0])
        self._recent.append(seq)
        self._recent_set.add(seq)
        mod = self._time_mod
        if self._last_raw is None or (raw_t - self._last_raw) % mod < mod // 2:
            if self._last_raw is not None and raw_t < self._last_raw:
                self._wraps += 1          # forward across the wrap
            self._last_raw = raw_t
            ticks = raw_t + self._wraps * mod
        else:                             # reordered: older than the newest packet
            ticks = raw_t + (self._wraps - (raw_t > self._last_raw)) * mod
        flags = int(f[self._flags]) if self._flags is not None else 0
        values = {name: self._value(field, f[i], flags) for name, i, field in self._values}
        imu = np.array([values.get(n, np.nan) for n in ("qw", "qx", "qy", "qz", "gx", "gy", "gz", "ax", "ay", "az")])
        hall = np.array([values.get("jaw_aperture", np.nan), values.get("hall_adc", np.nan)])
        self.accepted += 1
        return LoggerPacket(seq, ticks * self._tick_s, imu, values.get("range", np.nan), hall)
