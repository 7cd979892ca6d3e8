"""Simulated instrument-state logger firmware: sensors, firmware loop and link, vectorised (docs/design.md §3).

The latency of each channel is not a parameter here: it emerges from the parts, as on the real board.

Timeline (all firmware events run on the board clock, which has an offset and a drift against the host):

- **Main loop** every 1/`link.rate_hz` (ex vivo 60 Hz, in vivo the BLE notification rate). Each
  iteration reads the newest of each sensor and emits one packet stamped with the board time.
- **ToF** ranges back to back every `tof.ranging_period_s`, integrating over `tof.timing_budget_s`, so a
  range describes the middle of its integration window (budget/2 old when ready). The loop reads the
  newest finished range at its next iteration and passes it through the firmware filter. Between reads
  the filter output is held and re-sent, which adds half a ranging period on average (sample and hold).
  Ex vivo: EMA α = 0.1 per 34 ms range, a first-order lag of T = −P/ln(1−α) ≈ 323 ms, plus the
  integration and read/hold delays (≈ 17 + 17 ms) and the USB transfer. In vivo: a five-range moving
  average, (5−1)/2·20 ms = 40 ms, plus 10 ms integration and 10 ms sample and hold.
- **IMU** (BNO085 rotation vector) publishes every `imu.report_period_s` an attitude that is
  `imu.fusion_delay_s` old; the loop sends the newest report (half a report period older on average).
- **Hall** jaw: an ADC timer samples the WSH137 at 200 Hz into a ring buffer; the loop sends the mean of
  the last `hall.window_samples` counts, whose group delay is (N−1)/2 ADC periods (ex vivo 30 samples:
  72.5 ms; in vivo 16: 37.5 ms), plus half an ADC period of hold and the link: ≈ 79 / 43 ms.
- **Link**: USB (the host polls each 1 ms frame) or BLE (a notification waits for the next connection
  event and is resent after a CRC failure); the host adds one-sided scheduling jitter and stamps the
  packet on arrival, in order. Some packets are lost.

Noise is derived deterministically from each event's index (counter-based), so running the same
firmware offline in one call or online in 5 ms chunks gives the same samples.

`simulate_logger` is the offline entry point; `advance` is the chunked core used by the Drake system
`lapdrake.systems.sim.instrument_logger_model.InstrumentLoggerModel`.
"""

import dataclasses
import functools
import math

import numpy as np
from scipy.spatial.transform import Rotation

from lapdrake.contract import ImmutableValue, LOGGER_CHANNELS, LoggerChannelSamples
from lapdrake.logger.params import LoggerParams

GRAVITY_M_S2 = 9.81
_BLOCK = 512          # counter-based noise: one generator per (seed, stream, index // _BLOCK).
_INDEX_BIAS = 1 << 20  # keeps indices of events before the first loop iteration non-negative.
_GYRO_DIFF_S = 0.001   # central difference for the board's angular velocity.
_TOF_INTEGRATION_POINTS = 5

# Noise streams.
_S_ATT, _S_GYRO, _S_ACC, _S_TOF, _S_HALL, _S_JIT, _S_LOSS, _S_RETX, _S_CAM = range(9)


@functools.lru_cache(maxsize=512)
def _noise_block(seed: int, stream: int, block: int, kind: str, parameter: float) -> np.ndarray:
    """One block of draws: a fixed function of its key. Cached because a live logger asks for one or
    two indices at a time and a generator costs more to seed than its whole block costs to draw."""
    g = np.random.default_rng([seed, stream, block])
    if kind == "normal":
        values = g.standard_normal((_BLOCK, int(parameter)))
    elif kind == "uniform":
        values = g.random(_BLOCK)
    else:
        values = g.gamma(parameter, 1.0, _BLOCK)
    values.setflags(write=False)
    return values


def _noise_blocks(seed, stream, idx, kind, parameter=0.0):
    idx = np.asarray(idx, dtype=np.int64) + _INDEX_BIAS
    blocks = idx // _BLOCK
    if len(blocks) and blocks.min() == blocks.max():  # the live case: every index in one block
        b = int(blocks[0])
        return _noise_block(int(seed), stream, b, kind, parameter)[idx - b * _BLOCK]
    unique = np.unique(blocks)
    shape = _noise_block(int(seed), stream, 0, kind, parameter).shape[1:]
    out = np.empty((len(idx),) + shape)
    for b in unique:
        m = blocks == b
        out[m] = _noise_block(int(seed), stream, int(b), kind, parameter)[idx[m] - b * _BLOCK]
    return out


def counter_normal(seed, stream, idx, width=1):
    """Standard normal draws (len(idx), width), a fixed function of (seed, stream, index)."""
    return _noise_blocks(seed, stream, idx, "normal", float(width))


def counter_uniform(seed, stream, idx):
    return _noise_blocks(seed, stream, idx, "uniform")


def counter_gamma(seed, stream, idx, shape):
    return _noise_blocks(seed, stream, idx, "gamma", float(shape))


# ---- ground truth ----------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Truth(ImmutableValue):
    """The true instrument state against host time: trocar coordinates (roll unwrapped) and jaw 0..1."""

    t: np.ndarray
    roll: np.ndarray
    depression: np.ndarray
    heading: np.ndarray
    depth: np.ndarray
    jaw: np.ndarray

    FIELDS = ("roll", "depression", "heading", "depth", "jaw")

    def at(self, name: str, t) -> np.ndarray:
        return np.interp(t, self.t, getattr(self, name))

    def appended(self, t: float, state, keep_s: float) -> "Truth":
        """A copy with one sample appended (roll unwrapped against the previous one), trimmed to keep_s."""
        state = np.asarray(state, float)
        roll = state[0]
        if len(self.t):
            prev = self.roll[-1]
            roll = prev + (roll - prev + np.pi) % (2 * np.pi) - np.pi
        values = [roll, *state[1:5]]
        first = int(np.searchsorted(self.t, t - keep_s))  # t increases: the first sample at ≥ t − keep_s
        return Truth(np.concatenate((self.t[first:], (t,))),
                     *[np.concatenate((getattr(self, f)[first:], (v,))) for f, v in zip(self.FIELDS, values)])

    @staticmethod
    def empty() -> "Truth":
        return Truth(*[np.zeros(0)] * 6)


# geometry.rotations_from_trocar factors as R_WE = Rz(heading) · C · Rx(depression) · Rz(roll), with C the
# constant tip frame at zero heading and depression (x = +y_W, y = +z_W, z = +x_W). Composing unit
# quaternions is what makes the logger model cheap per update (from_matrix costs ~150 µs a call).
_Q_C = Rotation.from_matrix([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]).as_quat()  # x y z w


def _quaternion_product(a, b):
    """Hamilton products of scalar-last quaternion arrays (..., 4) (broadcast together)."""
    if a.shape != b.shape:
        a, b = np.broadcast_arrays(np.asarray(a, float), np.asarray(b, float))
    ax, ay, az, aw = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bx, by, bz, bw = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(a.shape)
    out[..., 0] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 1] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 2] = aw * bz + ax * by - ay * bx + az * bw
    out[..., 3] = aw * bw - ax * bx - ay * by - az * bz
    return out


def _cross(a, b) -> np.ndarray:
    """a × b for (..., 3) arrays (np.cross costs ~40 µs a call in its axis handling)."""
    a, b = np.broadcast_arrays(a, b)
    out = np.empty(a.shape)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _z_quaternions(angle) -> np.ndarray:
    """Unit quaternions (..., 4), scalar last, of rotations by `angle` about z."""
    angle = np.asarray(angle, float)
    out = np.zeros(angle.shape + (4,))
    out[..., 2], out[..., 3] = np.sin(angle / 2), np.cos(angle / 2)
    return out


def _quaternion_conjugate(q) -> np.ndarray:
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def _quaternion_rotate(q, v) -> np.ndarray:
    """R(q) v for unit quaternions q (..., 4) and vectors v (..., 3): v + 2w(u×v) + 2u×(u×v)."""
    u, w = q[..., :3], q[..., 3:]
    uv = _cross(u, v)
    return v + 2.0 * (w * uv + _cross(u, uv))


def _quaternion_rotvec(q) -> np.ndarray:
    """Rotation vectors (..., 3) of unit quaternions, the angle in [0, π] (scipy's as_rotvec)."""
    q = q * np.where(q[..., 3:] < 0, -1.0, 1.0)
    u, w = q[..., :3], q[..., 3]
    s = np.linalg.norm(u, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    # angle/sin(angle/2) → 2 as the angle → 0 (its series to second order there).
    scale = np.where(s > 1e-6, angle / np.maximum(s, 1e-300), 2.0 + angle ** 2 / 12.0)
    return scale[..., None] * u


def _rotvec_quaternions(v) -> np.ndarray:
    """Unit quaternions (..., 4), scalar last, of rotation vectors v (..., 3)."""
    angle = np.linalg.norm(v, axis=-1)
    # sin(angle/2)/angle → 1/2 as the angle → 0.
    scale = np.where(angle > 1e-6, np.sin(angle / 2) / np.maximum(angle, 1e-300), 0.5 - angle ** 2 / 48.0)
    return np.concatenate([scale[..., None] * v, np.cos(angle / 2)[..., None]], axis=-1)


def trocar_quaternions(roll, depression, heading) -> np.ndarray:
    """Unit quaternions (..., 4), scalar last, of R_WE for arrays of trocar angles."""
    roll, depression, heading = np.broadcast_arrays(*(np.asarray(a, float) for a in (roll, depression, heading)))
    q_d = np.zeros(depression.shape + (4,))
    q_d[..., 0], q_d[..., 3] = np.sin(depression / 2), np.cos(depression / 2)
    q_h = _z_quaternions(heading)
    return _quaternion_product(_quaternion_product(q_h, np.broadcast_to(_Q_C, q_h.shape)),
                               _quaternion_product(q_d, _z_quaternions(roll)))


def rotations_from_trocar(roll, depression, heading) -> Rotation:
    """R_WE of the tip frame for arrays of trocar angles (geometry.rotations_from_trocar as a Rotation)."""
    q = trocar_quaternions(roll, depression, heading)
    return Rotation.from_quat(q.reshape(-1, 4) if q.ndim > 1 else q)


def board_quaternions(truth: Truth, t, imu_params) -> np.ndarray:
    """Unit quaternions (n, 4), scalar last, of R_WB of the board at host times t: the tip frame turned
    by the mount roll, heading drifted (drift · R_WE · R_EB)."""
    t = np.asarray(t, float)
    # Rotations about one axis add: the drift joins the heading and the mount roll joins the roll
    # (R_WE = Rz(heading) C Rx(depression) Rz(roll)), so R_WB is trocar_quaternions of the sums.
    return trocar_quaternions(truth.at("roll", t) + imu_params.mount_roll_rad, truth.at("depression", t),
                              truth.at("heading", t) + imu_params.heading_drift_rad_s * t)


def board_rotations(truth: Truth, t, imu_params) -> Rotation:
    """R_WB of the board at host times t (board_quaternions as a Rotation)."""
    return Rotation.from_quat(board_quaternions(truth, t, imu_params))


# ---- Hall sensor ----------------------------------------------------------------------------------

def hall_volts(aperture, hall) -> np.ndarray:
    """WSH137 output for a jaw aperture (before noise and ADC)."""
    gap = hall.gap_closed_m + np.asarray(aperture, float) * hall.travel_m
    field = hall.field_closed_gauss * (hall.gap_closed_m / gap) ** 3
    return hall.supply_v / 2 + hall.sensitivity_v_per_gauss * field


def hall_counts(volts, hall) -> np.ndarray:
    full = 2 ** hall.adc_bits - 1
    return np.clip(np.round(np.asarray(volts) / hall.supply_v * full), 0, full)


def hall_aperture_from_counts(counts, hall) -> np.ndarray:
    """The firmware's inversion of the field model (its calibration), clipped to 0..1."""
    volts = np.asarray(counts, float) / (2 ** hall.adc_bits - 1) * hall.supply_v
    field = np.maximum((volts - hall.supply_v / 2) / hall.sensitivity_v_per_gauss, 1e-3)
    gap = hall.gap_closed_m * np.cbrt(hall.field_closed_gauss / field)
    return np.clip((gap - hall.gap_closed_m) / hall.travel_m, 0.0, 1.0)


# ---- firmware state and the chunked core ----------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class FirmwareState(ImmutableValue):
    """Everything the firmware and link carry from one chunk to the next (board-clock phases fixed)."""

    seed: int
    tick0_board_s: float      # board time of main-loop iteration 0
    tof0_board_s: float       # board time at which range 0 starts integrating
    imu0_board_s: float       # board time of IMU report 0
    adc0_board_s: float       # board time of ADC sample 0
    ce0_board_s: float        # board time of BLE connection event 0
    next_tick: int = 0
    last_tof_read: int = -(1 << 30)
    tof_memory: tuple = ()    # EMA: (y,); moving average: the last N−1 ranges
    tof_output: float = float("nan")
    next_adc: int = 0
    hall_memory: tuple = ()   # the last window−1 ADC counts
    hall_output: float = float("nan")
    last_host_s: float = -np.inf


def board_time(params: LoggerParams, t_host):
    c = params.clock
    return c.offset_s + (1.0 + c.drift_ppm * 1e-6) * np.asarray(t_host, float)


def host_time_of_board(params: LoggerParams, b):
    c = params.clock
    return (np.asarray(b, float) - c.offset_s) / (1.0 + c.drift_ppm * 1e-6)


def _host_time_of_board_scalar(clock, b: float) -> float:
    """host_time_of_board of one float, in Python floats (the live path's; the same arithmetic)."""
    return (b - clock.offset_s) / (1.0 + clock.drift_ppm * 1e-6)


def initial_state(params: LoggerParams, seed: int, t_start_s: float) -> FirmwareState:
    """Board boot at host time t_start_s with random phases of the loop, ranging, hub, ADC and radio."""
    g = np.random.default_rng([int(seed), 99])
    b0 = float(board_time(params, t_start_s))
    u = g.random(5)
    return FirmwareState(
        seed=int(seed),
        tick0_board_s=b0 + u[0] / params.link.rate_hz,
        tof0_board_s=b0 + u[1] * params.tof.ranging_period_s,
        imu0_board_s=b0 + u[2] * params.imu.report_period_s,
        adc0_board_s=b0 + u[3] / params.hall.sample_rate_hz,
        ce0_board_s=b0 + u[4] * params.link.frame_s)


@dataclasses.dataclass(frozen=True)
class Packets(ImmutableValue):
    """What arrived at the host from one chunk: one row per delivered packet, in arrival order."""

    host_s: np.ndarray
    board_s: np.ndarray
    imu: np.ndarray       # (n, 10) qw qx qy qz gx gy gz ax ay az
    tof: np.ndarray       # (n, 1) range_m (NaN before the first range)
    hall: np.ndarray      # (n, 2) aperture, raw_adc (NaN before the first ADC sample)

    def __len__(self):
        return len(self.host_s)

    def samples(self) -> dict:
        """A dict of contract.LoggerChannelSamples.

        A value that does not exist yet is not published: ToF rows before the first range and Hall rows
        before the first ADC sample (a first loop iteration can come before the ADC timer's first tick)
        are left out.
        """
        tof_ok = np.isfinite(self.tof[:, 0])
        hall_ok = np.all(np.isfinite(self.hall), axis=1)
        return {
            "imu": LoggerChannelSamples(self.host_s, self.board_s, self.imu),
            "tof": LoggerChannelSamples(self.host_s[tof_ok], self.board_s[tof_ok], self.tof[tof_ok]),
            "hall": LoggerChannelSamples(self.host_s[hall_ok], self.board_s[hall_ok], self.hall[hall_ok]),
        }


def empty_packets() -> Packets:
    """No packets (the arrays of each field, zero rows)."""
    return Packets(np.zeros(0), np.zeros(0), np.zeros((0, 10)), np.zeros((0, 1)), np.zeros((0, 2)))


_NO_PACKETS = empty_packets()


def _imu_values(params, state, truth, b_tick):
    # Quaternion arrays rather than scipy Rotations: the live logger runs this for one or two reports
    # per update, where each Rotation call's overhead (~20 µs) was most of the logger's cost.
    imu = params.imu
    j = np.floor((b_tick - imu.read_time_s - state.imu0_board_s) / imu.report_period_s).astype(np.int64)
    t_att = host_time_of_board(params, state.imu0_board_s + j * imu.report_period_s) - imu.fusion_delay_s
    h = _GYRO_DIFF_S
    n = len(j)
    # One call for the report instants and the central-difference instants around them.
    q_all = board_quaternions(truth, np.concatenate([t_att, t_att + h, t_att - h]), imu)
    q_WB, q_plus, q_minus = q_all[:n], q_all[n:2 * n], q_all[2 * n:]
    noise = _rotvec_quaternions(imu.attitude_noise_std_rad * counter_normal(state.seed, _S_ATT, j, 3))
    q_xyzw = _quaternion_product(q_WB, noise)
    q = np.column_stack([q_xyzw[:, 3], q_xyzw[:, :3]])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    if imu.quaternion_quantum > 0:
        q = np.round(q / imu.quaternion_quantum) * imu.quaternion_quantum
    w_W = _quaternion_rotvec(_quaternion_product(q_plus, _quaternion_conjugate(q_minus))) / (2 * h)
    q_BW = _quaternion_conjugate(q_WB)
    w_B = _quaternion_rotate(q_BW, w_W) + imu.gyro_noise_std_rad_s * counter_normal(state.seed, _S_GYRO, j, 3)
    f_B = _quaternion_rotate(q_BW, np.tile([0.0, 0.0, GRAVITY_M_S2], (n, 1)))
    f_B += imu.accel_noise_std_m_s2 * counter_normal(state.seed, _S_ACC, j, 3)
    return np.column_stack([q, w_B, f_B])


# ---- the live case: one loop iteration in Python floats ----------------------------------------
# The Drake system advances the firmware every 5 ms, one main-loop iteration at a time; there the
# vectorised _imu_values costs ~100 numpy calls on one-element arrays. `_imu_row` is the same
# arithmetic in the same order on floats (its results equal _imu_values' to rounding: numpy's
# transcendentals on one-element arrays differ from its own on longer ones by an ulp too).

def _q_product(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz)


def _v_cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _q_rotate(q, v):
    u, w = q[:3], q[3]
    uv = _v_cross(u, v)
    uuv = _v_cross(u, uv)
    return tuple(v[i] + 2.0 * (w * uv[i] + uuv[i]) for i in range(3))


_Q_C_TUPLE = tuple(float(x) for x in _Q_C)


def _trocar_quaternion(roll, depression, heading):
    q_d = (math.sin(depression / 2), 0.0, 0.0, math.cos(depression / 2))
    q_h = (0.0, 0.0, math.sin(heading / 2), math.cos(heading / 2))
    q_r = (0.0, 0.0, math.sin(roll / 2), math.cos(roll / 2))
    return _q_product(_q_product(q_h, _Q_C_TUPLE), _q_product(q_d, q_r))


def _noise_at(seed, stream, index, kind: str, parameter: float = 0.0):
    """The draw of event `index` (one row of its block: an array for "normal", else a float)."""
    i = int(index) + _INDEX_BIAS
    block = i // _BLOCK
    return _noise_block(int(seed), stream, block, kind, parameter)[i - block * _BLOCK]


def _noise_row(seed, stream, index, width):
    return _noise_at(seed, stream, index, "normal", float(width)).tolist()


def _imu_row(params, state, truth, b_tick: float) -> list:
    """_imu_values for one loop iteration at board time b_tick, as a list of 10 floats."""
    imu = params.imu
    j = math.floor((b_tick - imu.read_time_s - state.imu0_board_s) / imu.report_period_s)
    t_att = _host_time_of_board_scalar(params.clock, state.imu0_board_s + j * imu.report_period_s) \
        - imu.fusion_delay_s
    h = _GYRO_DIFF_S
    t = np.array([t_att, t_att + h, t_att - h])
    roll = (np.interp(t, truth.t, truth.roll) + imu.mount_roll_rad).tolist()
    depression = np.interp(t, truth.t, truth.depression).tolist()
    heading = (np.interp(t, truth.t, truth.heading) + imu.heading_drift_rad_s * t).tolist()
    q_WB, q_plus, q_minus = (_trocar_quaternion(roll[i], depression[i], heading[i]) for i in range(3))
    v = [imu.attitude_noise_std_rad * x for x in _noise_row(state.seed, _S_ATT, j, 3)]
    angle = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    scale = math.sin(angle / 2) / max(angle, 1e-300) if angle > 1e-6 else 0.5 - angle ** 2 / 48.0
    q_xyzw = _q_product(q_WB, (scale * v[0], scale * v[1], scale * v[2], math.cos(angle / 2)))
    q = [q_xyzw[3], q_xyzw[0], q_xyzw[1], q_xyzw[2]]
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    q = [x / norm for x in q]
    if q[0] < 0:
        q = [-x for x in q]
    if imu.quaternion_quantum > 0:
        quantum = imu.quaternion_quantum
        q = [round(x / quantum) * quantum for x in q]
    # Angular velocity from the central difference (_quaternion_rotvec of q_plus · q_minus*).
    r = _q_product(q_plus, (-q_minus[0], -q_minus[1], -q_minus[2], q_minus[3]))
    if r[3] < 0:
        r = tuple(-x for x in r)
    s = math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2])
    angle = 2.0 * math.atan2(s, r[3])
    scale = angle / max(s, 1e-300) if s > 1e-6 else 2.0 + angle ** 2 / 12.0
    w_W = tuple(scale * x / (2 * h) for x in r[:3])
    q_BW = (-q_WB[0], -q_WB[1], -q_WB[2], q_WB[3])
    gyro = _noise_row(state.seed, _S_GYRO, j, 3)
    w_B = [a + imu.gyro_noise_std_rad_s * n for a, n in zip(_q_rotate(q_BW, w_W), gyro)]
    accel = _noise_row(state.seed, _S_ACC, j, 3)
    f_B = [a + imu.accel_noise_std_m_s2 * n for a, n in zip(_q_rotate(q_BW, (0.0, 0.0, GRAVITY_M_S2)), accel)]
    return q + w_B + f_B


def _tof_one(params, state, truth, b_tick: float):
    """_tof_values for one loop iteration: (the ToF value, the state updates)."""
    tof = params.tof
    P = tof.ranging_period_s
    m = math.floor((b_tick - tof.read_time_s - state.tof0_board_s - tof.timing_budget_s) / P)
    if not m > state.last_tof_read:  # no new range: the filter output is held
        return state.tof_output, dict(last_tof_read=max(state.last_tof_read, m))
    frac = (np.arange(_TOF_INTEGRATION_POINTS) + 0.5) / _TOF_INTEGRATION_POINTS
    b_int = state.tof0_board_s + m * P + frac * tof.timing_budget_s
    depth = float(truth.at("depth", host_time_of_board(params, b_int)).mean())
    r = tof.range_scale * (params.shaft_length_m - depth) + tof.range_offset_m
    r = r + tof.noise_std_m * _noise_row(state.seed, _S_TOF, m, 1)[0]
    if tof.quantum_m > 0:
        r = round(r / tof.quantum_m) * tof.quantum_m
    memory = state.tof_memory
    if tof.filter == "ema":
        a = tof.ema_alpha
        y_prev = memory[0] if memory else r
        y = (1.0 - a) * y_prev + a * r
        memory = (y,)
    elif tof.filter == "moving_average":
        n = int(tof.moving_average_samples)
        hist = memory + (r,)
        c = [0.0]
        for x in hist:
            c.append(c[-1] + x)
        end = len(hist)
        start = max(end - n, 0)
        y = (c[end] - c[start]) / (end - start)
        memory = tuple(hist[-(n - 1):]) if n > 1 else ()
    elif tof.filter == "none":
        y, memory = r, ()
    else:
        raise ValueError(f"unknown ToF firmware filter {tof.filter!r}")
    return y, dict(last_tof_read=m, tof_memory=memory, tof_output=y)


def _hall_one(params, state, truth, b_tick: float):
    """_hall_values for one loop iteration: ((1, 2) values, the state updates). The window mean is a sum
    of integer counts, exact in floats, so summing the window equals the cumulative-sum difference."""
    hall = params.hall
    fs = hall.sample_rate_hz
    n_last = math.floor((b_tick - state.adc0_board_s) * fs)
    if n_last < state.next_adc:  # no ADC sample since the last iteration: the mean is held
        return np.column_stack([hall_aperture_from_counts([state.hall_output], hall), [state.hall_output]]), {}
    n = np.arange(state.next_adc, n_last + 1)
    t_adc = host_time_of_board(params, state.adc0_board_s + n / fs)
    volts = hall_volts(truth.at("jaw", t_adc), hall)
    volts = volts + hall.noise_std_v * counter_normal(state.seed, _S_HALL, n)[:, 0]
    N = int(hall.window_samples)
    hist = tuple(state.hall_memory) + tuple(hall_counts(volts, hall).tolist())
    window = hist[-N:]
    mean = sum(window) / len(window)
    values = np.column_stack([hall_aperture_from_counts([mean], hall), [mean]])
    return values, dict(next_adc=n_last + 1, hall_memory=hist[-(N - 1):] if N > 1 else (), hall_output=mean)


def _tof_filter(tof, memory, x):
    """Runs the firmware filter over new ranges x; returns (outputs, new memory)."""
    if len(x) == 0:
        return np.zeros(0), memory
    if tof.filter == "ema":
        a = tof.ema_alpha
        y_prev = memory[0] if memory else x[0]  # the firmware seeds the EMA with its first range.
        # Imported here: scipy.signal takes ~2 s to import on the loaded machine, the first build_diagram
        # of every Ray worker paid it, and only the ex-vivo logger's EMA filter needs it.
        from scipy.signal import lfilter

        y, _ = lfilter([a], [1.0, -(1.0 - a)], x, zi=[(1.0 - a) * y_prev])
        return y, (float(y[-1]),)
    if tof.filter == "moving_average":
        n = int(tof.moving_average_samples)
        hist = np.concatenate([np.asarray(memory, float), x])
        c = np.concatenate([[0.0], np.cumsum(hist)])
        end = np.arange(len(memory) + 1, len(hist) + 1)
        start = np.maximum(end - n, 0)
        y = (c[end] - c[start]) / (end - start)
        return y, tuple(hist[-(n - 1):]) if n > 1 else ()
    if tof.filter == "none":
        return np.asarray(x, float), ()
    raise ValueError(f"unknown ToF firmware filter {tof.filter!r}")


def _tof_values(params, state, truth, b_tick):
    tof = params.tof
    P = tof.ranging_period_s
    m = np.floor((b_tick - tof.read_time_s - state.tof0_board_s - tof.timing_budget_s) / P
                 ).astype(np.int64)
    newest = np.maximum.accumulate(np.concatenate([[state.last_tof_read], m]))
    is_read = m > newest[:-1]
    reads = m[is_read]
    # The range integrates the true board-to-trocar distance over its timing budget.
    frac = (np.arange(_TOF_INTEGRATION_POINTS) + 0.5) / _TOF_INTEGRATION_POINTS
    b_int = state.tof0_board_s + reads[:, None] * P + frac[None, :] * tof.timing_budget_s
    depth = truth.at("depth", host_time_of_board(params, b_int)).mean(axis=1) if len(reads) else np.zeros(0)
    r_true = params.shaft_length_m - depth
    r = tof.range_scale * r_true + tof.range_offset_m
    r = r + tof.noise_std_m * counter_normal(state.seed, _S_TOF, reads)[:, 0]
    if tof.quantum_m > 0:
        r = np.round(r / tof.quantum_m) * tof.quantum_m
    y, memory = _tof_filter(tof, state.tof_memory, r)
    idx = np.cumsum(is_read) - 1
    out = np.where(idx >= 0, y[np.maximum(idx, 0)] if len(y) else state.tof_output, state.tof_output)
    last_read = int(newest[-1]) if len(m) else state.last_tof_read
    output = float(y[-1]) if len(y) else state.tof_output
    return out[:, None], dict(last_tof_read=last_read, tof_memory=memory, tof_output=output)


def _hall_values(params, state, truth, b_tick):
    hall = params.hall
    fs = hall.sample_rate_hz
    n_tick = np.floor((b_tick - state.adc0_board_s) * fs).astype(np.int64)
    n_last = int(n_tick[-1])
    n = np.arange(state.next_adc, n_last + 1)
    t_adc = host_time_of_board(params, state.adc0_board_s + n / fs)
    volts = hall_volts(truth.at("jaw", t_adc), hall)
    volts = volts + hall.noise_std_v * counter_normal(state.seed, _S_HALL, n)[:, 0]
    counts = hall_counts(volts, hall)
    N = int(hall.window_samples)
    hist = np.concatenate([np.asarray(state.hall_memory, float), counts])
    c = np.concatenate([[0.0], np.cumsum(hist)])
    end = np.arange(len(state.hall_memory) + 1, len(hist) + 1)
    start = np.maximum(end - N, 0)
    mean_counts = (c[end] - c[start]) / np.maximum(end - start, 1)
    k = n_tick - state.next_adc  # index into this chunk's new samples
    out = np.where(k >= 0, mean_counts[np.clip(k, 0, max(len(n) - 1, 0))] if len(n) else
                   state.hall_output, state.hall_output)
    values = np.column_stack([hall_aperture_from_counts(out, hall), out])
    updates = dict(next_adc=max(state.next_adc, n_last + 1),
                   hall_memory=tuple(hist[-(N - 1):]) if N > 1 else (),
                   hall_output=float(mean_counts[-1]) if len(n) else state.hall_output)
    return values, updates


def _arrivals(params, state, ticks, b_tick, t_tick):
    link = params.link
    if link.kind == "usb":
        leave = np.ceil(t_tick / link.frame_s) * link.frame_s
    elif link.kind == "ble":
        n = np.ceil((b_tick - state.ce0_board_s) / link.frame_s)
        if link.retransmit_probability > 0:
            u = counter_uniform(state.seed, _S_RETX, ticks)
            n = n + np.floor(np.log(np.maximum(u, 1e-300)) / np.log(link.retransmit_probability))
        leave = host_time_of_board(params, state.ce0_board_s + n * link.frame_s)
    else:
        raise ValueError(f"unknown link kind {link.kind!r}")
    jitter = counter_gamma(state.seed, _S_JIT, ticks, link.jitter_shape) * (link.jitter_mean_s /
                                                                           link.jitter_shape)
    arrive = leave + link.min_delay_s + jitter
    delivered = counter_uniform(state.seed, _S_LOSS, ticks) >= link.loss_probability
    return arrive, delivered


def _uniform_one(seed, stream, index) -> float:
    return float(_noise_at(seed, stream, index, "uniform"))


def _advance_one(params, state, truth, tick: int, b_tick: float) -> tuple[FirmwareState, Packets]:
    """advance for exactly one loop iteration (the live case), in Python floats: the same numbers."""
    imu = _imu_row(params, state, truth, b_tick)
    tof, tof_updates = _tof_one(params, state, truth, b_tick)
    hall, hall_updates = _hall_one(params, state, truth, b_tick)
    link, c = params.link, params.clock
    if link.kind == "usb":
        t_tick = _host_time_of_board_scalar(c, b_tick)
        leave = math.ceil(t_tick / link.frame_s) * link.frame_s
    elif link.kind == "ble":
        n = math.ceil((b_tick - state.ce0_board_s) / link.frame_s)
        if link.retransmit_probability > 0:
            u = _uniform_one(state.seed, _S_RETX, tick)
            # numpy's log on arrays, as _arrivals takes it (math.log can differ from it in the last bit).
            logs = np.log([max(u, 1e-300), link.retransmit_probability]).tolist()
            n = n + math.floor(logs[0] / logs[1])
        leave = _host_time_of_board_scalar(c, state.ce0_board_s + n * link.frame_s)
    else:
        raise ValueError(f"unknown link kind {link.kind!r}")
    gamma = float(_noise_at(state.seed, _S_JIT, tick, "gamma", float(link.jitter_shape)))
    arrive = leave + link.min_delay_s + gamma * (link.jitter_mean_s / link.jitter_shape)
    delivered = _uniform_one(state.seed, _S_LOSS, tick) >= link.loss_probability
    last_host = max(state.last_host_s, arrive) if delivered else state.last_host_s
    new_state = dataclasses.replace(state, next_tick=tick + 1, **tof_updates, **hall_updates,
                                    last_host_s=last_host)
    if not delivered:
        return new_state, _NO_PACKETS
    return new_state, Packets(np.array([last_host]), np.array([b_tick]), np.array([imu]),
                              np.array([[tof]]), hall)


def advance(params: LoggerParams, state: FirmwareState, truth: Truth, t_until_s: float
            ) -> tuple[FirmwareState, Packets]:
    """Runs every main-loop iteration with host time ≤ t_until_s not yet run.

    `truth` must cover the lookback of those iterations (a few ranging periods). Returns the new state
    and the packets those iterations send, with their host arrival stamps (which may lie after
    t_until_s; the caller delivers them when their time comes).
    """
    P = 1.0 / params.link.rate_hz
    last = int(np.floor((float(board_time(params, t_until_s)) - state.tick0_board_s) / P))
    ticks = np.arange(state.next_tick, last + 1, dtype=np.int64)
    if len(ticks) == 0:
        return state, _NO_PACKETS
    b_tick = state.tick0_board_s + ticks * P
    if len(ticks) == 1:
        return _advance_one(params, state, truth, int(ticks[0]), float(b_tick[0]))
    t_tick = host_time_of_board(params, b_tick)
    imu = _imu_values(params, state, truth, b_tick)
    tof, tof_updates = _tof_values(params, state, truth, b_tick)
    hall, hall_updates = _hall_values(params, state, truth, b_tick)
    arrive, delivered = _arrivals(params, state, ticks, b_tick, t_tick)
    host = np.maximum.accumulate(np.concatenate([[state.last_host_s], arrive[delivered]]))[1:]
    new_state = dataclasses.replace(
        state, next_tick=int(ticks[-1]) + 1, **tof_updates, **hall_updates,
        last_host_s=float(host[-1]) if len(host) else state.last_host_s)
    packets = Packets(host, b_tick[delivered], imu[delivered], tof[delivered], hall[delivered])
    return new_state, packets


# Longest look back into the truth that one loop iteration needs (ToF integration + IMU report).
def lookback_s(params: LoggerParams) -> float:
    return (params.tof.timing_budget_s + 2 * params.tof.ranging_period_s + params.imu.report_period_s
            + params.imu.fusion_delay_s + 2 / params.link.rate_hz + 0.02)


def simulate_logger(t_truth, roll, depression, heading, depth, jaw, params: LoggerParams,
                    rng: np.random.Generator) -> dict:
    """Runs the logger over a whole ground-truth recording (host time t_truth, seconds).

    roll, depression, heading (rad), depth (m, trocar to tip) and jaw (0..1) are sampled at t_truth;
    roll may be wrapped or unwrapped. Returns {"imu", "tof", "hall"} → contract.LoggerChannelSamples,
    stamped with host arrival time and board time. The board boots at t_truth[0] with random phases
    drawn from rng; sensor noise, jitter and loss follow from one seed drawn from rng.
    """
    t = np.asarray(t_truth, float)
    truth = Truth(t, np.unwrap(np.asarray(roll, float)), *(np.asarray(a, float) for a in
                                                            (depression, heading, depth, jaw)))
    seed = int(rng.integers(0, 2 ** 31 - 1))
    state = initial_state(params, seed, t[0])
    _, packets = advance(params, state, truth, t[-1])
    return packets.samples()


def channel_width(name: str) -> int:
    return len(LOGGER_CHANNELS[name])
