"""Logger packets for the decoder's tests (tests/test_ble_logger.py, tests/test_hardware_firmware.py):
a sample IMU reading, and the bad input the fuzzed decoder is given, in any packet layout."""

import numpy as np
from hypothesis import strategies as st

from lapdrake.logger.ble_packet import encode_packet


def sample_imu():
    """qw qx qy qz (a unit quaternion), gyro (rad/s), accel (m/s²): one reading inside every range."""
    return np.array([0.5, 0.5, -0.5, 0.5, 0.1, -0.2, 0.3, 1.0, -2.0, 9.81])


def packet_streams(size: int):
    """Lists of what a notification may carry for a layout of `size` bytes: bytes (noise, truncated,
    oversized), (seq, index, flip) (a valid packet with one byte's bits flipped), or seq (a valid
    packet), in any order."""
    return st.lists(st.one_of(
        st.binary(max_size=2 * size),
        st.tuples(st.integers(0, 2 ** 16 - 1), st.integers(0, size - 1), st.integers(1, 255)),
        st.integers(0, 2 ** 16 - 1)), max_size=40)


def decode_stream(decoder, items, layout=None) -> int:
    """Decodes every item of a `packet_streams` list in `layout` (None: lapdrake's own); whatever gets
    through must be a packet of finite time and the right shapes. Returns how many were decoded."""
    n = 0
    for item in items:
        if isinstance(item, bytes):
            data = item
        elif isinstance(item, tuple):
            seq, index, flip = item
            data = bytearray(encode_packet(seq, seq * 0.005, sample_imu(), 0.1, np.array([0.5, 2000]), layout))
            data[index] ^= flip
        else:
            data = encode_packet(item, item * 0.005, sample_imu(), 0.1, np.array([0.5, 2000]), layout)
        p = decoder.decode(data)
        n += 1
        if p is not None:
            assert np.isfinite(p.board_time_s) and p.imu.shape == (10,) and p.hall.shape == (2,)
    return n
