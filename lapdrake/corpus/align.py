"""Per-channel latency matching onto the endoscope clock: the one code path of live and offline use.

`align_arm` takes one arm's logger samples and a set of image stamps and returns, per image, the arm's
trocar state (roll, depression, heading, depth) and jaw aperture as they were when the image was taken.
The LatencyCompensator system calls it with one image stamp on the station's bounded buffers; replay
export calls it with every stamp of an episode at once. Both see the same numbers.

Rule (UMI's sample-ahead rule, signs in lapdrake.latency): a channel is read at host time
`t_img + shift_s` with `shift_s = (L + T − L_endoscope) / 1000`, by linear interpolation between samples
(attitude by normalised linear interpolation of the quaternion) and holding the first/last sample
outside the samples' span.

Optional lag inversion (beyond the paper): a channel with a first-order lag T (the firmware EMA) is
first de-lagged sample by sample, x̂_k = y_{k−1} + (y_k − y_{k−1}) / α with α = 1 − exp(−Δ/T) for the
filter's update period Δ (the mean board-clock step between distinct values, so a 60 Hz log of a
30 Hz filter is handled), then regularised by a zero-phase Gaussian smoother of width σ (the inversion
amplifies sensor noise by about 1/α; a causal low-pass would bring back a lag, the Gaussian only waits
2σ for later samples), and finally shifted by `L − L_endoscope` only. Δ is estimated from the samples
given (a live buffer or a whole episode), so live and offline inverted depth agree to ~0.1 mm, not bit
for bit as in shift mode.

Attitude convention: the IMU quaternion (w, x, y, z) is R_WB of the board frame B, gravity-referenced,
with B's z axis down the shaft toward the tip. The tip frame E is B turned by −imu_mount_roll_rad about
the shaft (the ex-vivo board is mounted rotated by π), so roll_E = roll_B − imu_mount_roll_rad; depression
and heading follow geometry.trocar_from_rotations. Depth d = g·(ℓ − r) + b with ℓ the board-to-tip shaft
length, r the ToF range and (g, b) the table's depth calibration (LatencyTable.depth_m; identity for a
table without one).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.ndimage import gaussian_filter1d

from lapdrake.contract import LoggerChannelSamples
from lapdrake.geometry import trocar_from_rotations, wrap_angle
from lapdrake.latency import LatencyTable

# The columns of each channel's value vector that compensation reads.
CHANNEL_COLUMNS = {"imu": slice(0, 4), "tof": slice(0, 1), "hall": slice(0, 1)}
# Channels an observation cannot do without (the jaw is not an observation, docs/design.md §2).
OBSERVATION_CHANNELS = ("imu", "tof")


@dataclasses.dataclass(frozen=True)
class AlignParams:
    """How channels are matched.

    invert_lag: undo each channel's first-order lag (T > 0) before shifting by L (else shift by L + T).
    smoothing_s: σ of the zero-phase Gaussian that regularises an inverted channel, seconds.
    """

    invert_lag: bool = False
    smoothing_s: float = 0.08  # beat the shift at 0.3–1 Hz free motion (benchmarks/bench_compensation.py)


@dataclasses.dataclass(frozen=True)
class ArmTrack:
    """One arm's state at N image stamps.

    tip_state: (N, 4) roll, depression, heading (rad), depth (m).
    jaw: (N,) aperture 0 closed ... 1 open.
    reached: (N,) every observation channel has samples up to its query time (plus the smoother's
        support when inverted): nothing is held past the newest sample. What a live system waits for.
    valid: (N,) every observation channel has samples on both sides of its query time.
    """

    tip_state: np.ndarray
    jaw: np.ndarray
    reached: np.ndarray
    valid: np.ndarray


def query_shift_s(table: LatencyTable, channel: str, params: AlignParams) -> float:
    """Offset from an image stamp to the host time at which a channel's processed samples are read."""
    return table.shift_s(channel, invert_lag=_inverts(table, channel, params))


def lookahead_s(table: LatencyTable, channel: str, params: AlignParams) -> float:
    """How far past its query time a channel needs samples (the inverted channel's smoother support)."""
    return _SUPPORT_SIGMAS * params.smoothing_s if _inverts(table, channel, params) else 0.0


_SUPPORT_SIGMAS = 2.0  # Gaussian kernel truncated at ±2σ.


def reached_mask(channels: dict, t_image_s: np.ndarray, table: LatencyTable,
                 params: AlignParams = AlignParams()) -> np.ndarray:
    """ArmTrack.reached without aligning anything: which image stamps every observation channel covers."""
    reached = np.ones(len(t_image_s), bool)
    for channel in OBSERVATION_CHANNELS:
        samples = channels[channel]
        if len(samples) == 0:
            return np.zeros(len(t_image_s), bool)
        offset = query_shift_s(table, channel, params) + lookahead_s(table, channel, params)
        reached &= np.asarray(t_image_s) + offset <= samples.host_time_s[-1]
    return reached


def _inverts(table: LatencyTable, channel: str, params: AlignParams) -> bool:
    return params.invert_lag and table.channel(channel).T_ms > 0


def continuous_quaternions(q: np.ndarray) -> np.ndarray:
    """Flips quaternion signs so consecutive quaternions lie in the same hemisphere."""
    if len(q) < 2:
        return q
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    sign = np.concatenate([[1.0], np.cumprod(np.where(dots < 0, -1.0, 1.0))])
    return q * sign[:, None]


def interpolate(t_s: np.ndarray, values: np.ndarray, t_query_s: np.ndarray) -> np.ndarray:
    """Linear interpolation of each column of values (N, k) at t_query (M,), holding the end samples."""
    if len(t_s) == 0:
        return np.full((len(t_query_s), values.shape[1]), np.nan)
    return np.column_stack([np.interp(t_query_s, t_s, values[:, j]) for j in range(values.shape[1])])


def invert_first_order_lag(host_time_s: np.ndarray, step_time_s: np.ndarray, values: np.ndarray,
                           T_s: float, smoothing_s: float) -> tuple[np.ndarray, np.ndarray]:
    """De-lags samples of a first-order-lag channel (see the module docstring).

    host_time_s places the samples; step_time_s (board clock, free of arrival jitter) gives the
    filter's update period. Returns the host times and values of the distinct updates, de-lagged and
    smoothed.
    """
    if len(values) < 2 or T_s <= 0:
        return host_time_s, values
    changed = np.concatenate([[True], np.any(values[1:] != values[:-1], axis=1)])
    t, s, y = host_time_s[changed], step_time_s[changed], values[changed]
    if len(y) < 2:
        return t, y
    steps = np.diff(s if np.all(np.isfinite(s)) else t)
    steps = steps[steps > 0]
    if len(steps) == 0:
        return t, y
    # Mean step between distinct values, leaving out merged steps (a value that repeated at rest): on a
    # log sampled faster than the filter the steps alternate (33 / 50 ms rows for a 34 ms filter).
    period_s = float(np.mean(steps[steps < 2.0 * np.median(steps)]))
    alpha = 1.0 - np.exp(-period_s / T_s)
    x = np.empty_like(y)
    x[0] = y[0]
    x[1:] = y[:-1] + (y[1:] - y[:-1]) / alpha
    if smoothing_s > 0:
        x = gaussian_filter1d(x, smoothing_s / period_s, axis=0, mode="nearest", truncate=_SUPPORT_SIGMAS)
    return t, x


def read_channel(samples: LoggerChannelSamples, channel: str, t_image_s: np.ndarray,
                 table: LatencyTable, params: AlignParams) -> tuple[np.ndarray, np.ndarray]:
    """A channel's compensated value columns at image stamps, and each stamp's query host time."""
    values = np.asarray(samples.values, float)[:, CHANNEL_COLUMNS[channel]]
    t = np.asarray(samples.host_time_s, float)
    if channel == "imu":
        values = continuous_quaternions(values)
    if _inverts(table, channel, params):
        t, values = invert_first_order_lag(t, np.asarray(samples.board_time_s, float), values,
                                           table.channel(channel).T_ms / 1000.0, params.smoothing_s)
    t_query = np.asarray(t_image_s, float) + query_shift_s(table, channel, params)
    out = interpolate(t, values, t_query)
    if channel == "imu":
        out /= np.linalg.norm(out, axis=1, keepdims=True)
    return out, t_query


def trocar_angles_from_quaternions(q_WB: np.ndarray, imu_mount_roll_rad: float = 0.0) -> np.ndarray:
    """(N, 3) roll, depression, heading of the tip frame from board quaternions (N, 4) w, x, y, z.

    geometry.trocar_from_rotations of R_WB (the mount roll turns about the shaft, so only roll changes:
    roll_E = roll_B − imu_mount_roll_rad). The quaternions must be unit (NaN rows give NaN angles).
    """
    w, x, y, z = np.asarray(q_WB, float).T
    R_WB = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1)], axis=-2)
    roll_B, depression, heading = trocar_from_rotations(R_WB)
    return np.column_stack([wrap_angle(roll_B - imu_mount_roll_rad), depression, heading])


def align_arm(channels: dict, t_image_s, table: LatencyTable, shaft_length_m: float,
              imu_mount_roll_rad: float = 0.0, params: AlignParams = AlignParams()) -> ArmTrack:
    """One arm's latency-matched state at image stamps t_image_s (host clock). See the module docstring."""
    t_image_s = np.atleast_1d(np.asarray(t_image_s, float))
    valid = np.ones(len(t_image_s), bool)
    read = {}
    for channel in ("imu", "tof", "hall"):
        samples = channels[channel]
        read[channel], t_query = read_channel(samples, channel, t_image_s, table, params)
        if channel in OBSERVATION_CHANNELS and len(samples):
            valid &= t_query >= samples.host_time_s[0]
    reached = reached_mask(channels, t_image_s, table, params)
    valid &= reached
    angles = trocar_angles_from_quaternions(read["imu"], imu_mount_roll_rad)
    depth = table.depth_m(read["tof"][:, 0], shaft_length_m)
    valid &= np.all(np.isfinite(angles), axis=1) & np.isfinite(depth)
    return ArmTrack(tip_state=np.column_stack([angles, depth]), jaw=read["hall"][:, 0],
                    reached=reached, valid=valid)


def observation_from_tip_state(tip_state: np.ndarray, d_max_m: float) -> np.ndarray:
    """Per-arm [cos ρ, sin ρ, θ, d/d_max] (..., 4) from tip states (..., 4) (contract.OBS_FIELDS)."""
    roll, depression, depth = tip_state[..., 0], tip_state[..., 1], tip_state[..., 3]
    return np.stack([np.cos(roll), np.sin(roll), depression, depth / d_max_m], axis=-1)
