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

`encode_packet` writes it (the simulated peripheral, lapdrake.logger.ble_fake, sends the firmware
model's packets through it); `PacketDecoder` reads it on the host: it checks length, magic, version and
CRC, drops a packet whose sequence number it has just seen (some bleak releases deliver a notification
twice after a reconnect), unwraps the board clock, and counts every packet it drops by reason. It never
raises on bad input.
"""

from __future__ import annotations

import collections
import dataclasses
import struct

import numpy as np

MAGIC = 0xA5
VERSION = 1
_LAYOUT = struct.Struct("<BBHI4h3h3hHHHHH")  # everything before the CRC
_CRC = struct.Struct("<H")
PACKET_SIZE = _LAYOUT.size + _CRC.size
assert PACKET_SIZE == 40
NONE_U16 = 0xFFFF
_Q14, _Q9, _Q8 = 2.0 ** 14, 2.0 ** 9, 2.0 ** 8
_APERTURE_FULL = 65534.0
_SEQ_MOD, _TIME_MOD = 1 << 16, 1 << 32
# How many recent sequence numbers count as "just seen" (a duplicate arrives within a few packets).
DUPLICATE_WINDOW = 64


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


def _i16(x: float) -> int:
    return int(np.clip(np.round(x), -32768, 32767))


def _u16(x: float, scale: float) -> int:
    if not np.isfinite(x):
        return NONE_U16
    return int(np.clip(np.round(x * scale), 0, NONE_U16 - 1))


def encode_packet(seq: int, board_time_s: float, imu, range_m: float, hall) -> bytes:
    """The notification payload of one firmware packet (imu: qw qx qy qz gx gy gz ax ay az)."""
    imu = np.asarray(imu, float)
    hall = np.asarray(hall, float)
    tof_ok, hall_ok = bool(np.isfinite(range_m)), bool(np.all(np.isfinite(hall)))
    body = _LAYOUT.pack(
        MAGIC, VERSION, int(seq) % _SEQ_MOD, int(round(board_time_s * 1e6)) % _TIME_MOD,
        *(_i16(v * _Q14) for v in imu[0:4]), *(_i16(v * _Q9) for v in imu[4:7]),
        *(_i16(v * _Q8) for v in imu[7:10]),
        _u16(range_m, 1e4), _u16(hall[1], 1.0) if hall_ok else NONE_U16,
        _u16(np.clip(hall[0], 0.0, 1.0), _APERTURE_FULL) if hall_ok else NONE_U16,
        int(tof_ok) | (int(hall_ok) << 1), 0)
    return body + _CRC.pack(crc16_ccitt(body))


DROP_REASONS = ("length", "magic", "version", "crc", "duplicate")


class PacketDecoder:
    """Host-side reader of one logger's notifications (one per connection history, not thread-safe).

    `decode(data)` returns a LoggerPacket or None; `dropped` counts the None results by reason
    (DROP_REASONS). A duplicate is a sequence number among the last DUPLICATE_WINDOW accepted ones.
    The board clock is unwrapped against the previous accepted packet (a step back of less than half
    the wrap is a reordered packet, kept at its earlier time).
    """

    def __init__(self):
        self.dropped = {reason: 0 for reason in DROP_REASONS}
        self.accepted = 0
        self._recent = collections.deque(maxlen=DUPLICATE_WINDOW)
        self._recent_set: set = set()
        self._wraps = 0
        self._last_raw_us: int | None = None

    def _drop(self, reason: str):
        self.dropped[reason] += 1
        return None

    def decode(self, data) -> LoggerPacket | None:
        try:
            data = bytes(data)
        except (TypeError, ValueError):
            return self._drop("length")
        if len(data) != PACKET_SIZE:
            return self._drop("length")
        if data[0] != MAGIC:
            return self._drop("magic")
        if data[1] != VERSION:
            return self._drop("version")
        if crc16_ccitt(data[:-2]) != _CRC.unpack_from(data, PACKET_SIZE - 2)[0]:
            return self._drop("crc")
        f = _LAYOUT.unpack_from(data)
        seq, raw_us = f[2], f[3]
        if seq in self._recent_set:
            return self._drop("duplicate")
        if len(self._recent) == self._recent.maxlen:
            self._recent_set.discard(self._recent[0])
        self._recent.append(seq)
        self._recent_set.add(seq)
        if self._last_raw_us is None or (raw_us - self._last_raw_us) % _TIME_MOD < _TIME_MOD // 2:
            if self._last_raw_us is not None and raw_us < self._last_raw_us:
                self._wraps += 1          # forward across the wrap
            self._last_raw_us = raw_us
            board_us = raw_us + self._wraps * _TIME_MOD
        else:                             # reordered: older than the newest packet
            board_us = raw_us + (self._wraps - (raw_us > self._last_raw_us)) * _TIME_MOD
        imu = np.array([*(v / _Q14 for v in f[4:8]), *(v / _Q9 for v in f[8:11]),
                        *(v / _Q8 for v in f[11:14])])
        tof_raw, adc_raw, aperture_raw, flags = f[14], f[15], f[16], f[17]
        range_m = tof_raw / 1e4 if (flags & 1 and tof_raw != NONE_U16) else np.nan
        hall_ok = bool(flags & 2) and adc_raw != NONE_U16 and aperture_raw != NONE_U16
        hall = (np.array([aperture_raw / _APERTURE_FULL, float(adc_raw)]) if hall_ok
                else np.full(2, np.nan))
        self.accepted += 1
        return LoggerPacket(seq, board_us * 1e-6, imu, range_m, hall)
