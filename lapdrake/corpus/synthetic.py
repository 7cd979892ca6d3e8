"""Synthetic episodes with known truth, for tests and benchmarks of the corpus and compensation code.

A stand-in logger, not the firmware model (lapdrake.logger.firmware simulates the firmware itself):
each channel samples the true trocar state on its own clock, delays it by a transport delay L, the depth
channel goes through the firmware's filter (ex vivo: EMA α = 0.1 over 34 ms VL53L0X ranges, T ≈ 323 ms;
in vivo: an EMA equivalent to T = 40 ms), and every sample reaches the host with one-sided jitter.
Ex-vivo channels share 60 Hz rows (as the USB logger logs them); in-vivo channels arrive on their own.
Either way a sample is stamped by the board when it is taken and its value is L old: the latency lies in
the value, not in the transport, so a board clock mapped to host time (the released in-vivo layout's
`timestamp`) keeps it, as the firmware model does.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.math import RotationMatrix

from lapdrake.contract import ARMS, PHASES, LoggerChannelSamples
from lapdrake.corpus.episode import Episode
from lapdrake.geometry import rotation_from_trocar


@dataclasses.dataclass(frozen=True)
class StandinLogger:
    generation: str = "invivo"
    row_period_s: float | None = None  # Ex vivo: all channels on shared rows at this period.
    imu_period_s: float = 1 / 120
    tof_period_s: float = 0.010  # ranging period
    tof_alpha: float = 0.221  # EMA coefficient per range (T = −period / ln(1 − α))
    hall_period_s: float = 1 / 100
    attitude_L_s: float = 0.006
    depth_L_s: float = 0.020
    jaw_L_s: float = 0.043
    endoscope_L_s: float = 0.055
    fps: float = 30.0
    tof_noise_m: float = 0.001
    tof_quantum_m: float = 0.001
    attitude_noise_rad: float = 0.001
    jitter_mean_s: float = 0.001
    loss_probability: float = 0.0
    imu_mount_roll_rad: float = 0.0
    shaft_length_m: float = 0.30
    clock_offset_s: float = 12.5
    clock_drift_ppm: float = 20.0
    hall_adc_open: float = 2600.0
    hall_adc_closed: float = 900.0


EXVIVO_STANDIN = StandinLogger(
    generation="exvivo", row_period_s=1 / 60, tof_period_s=0.034, tof_alpha=0.1, attitude_L_s=0.025,
    depth_L_s=0.024, jaw_L_s=0.079, endoscope_L_s=0.042, imu_mount_roll_rad=np.pi)
INVIVO_STANDIN = StandinLogger()
STANDINS = {"exvivo": EXVIVO_STANDIN, "invivo": INVIVO_STANDIN}


@dataclasses.dataclass(frozen=True)
class Truth:
    """The true motion: tip_state(t) (N, 2, 4) per arm roll, depression, heading, depth; jaw(t) (N, 2)."""

    t0: float
    duration_s: float
    coefficients: np.ndarray  # (2 arms, 4 coords, K) amplitude, frequency, phase per term
    mean: np.ndarray  # (2, 4)
    jaw_close_s: np.ndarray  # (2,) host time each jaw starts closing
    jaw_close_duration_s: float = 0.4

    def tip_state(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, float))[:, None, None, None]
        amp, freq, phase = self.coefficients[..., 0], self.coefficients[..., 1], self.coefficients[..., 2]
        return self.mean + np.sum(amp * np.sin(2 * np.pi * freq * (t - self.t0) + phase), axis=-1)

    def jaw(self, t) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, float))[:, None]
        closing = np.clip((t - self.jaw_close_s) / self.jaw_close_duration_s, 0.0, 1.0)
        return 1.0 - 0.95 * closing


def make_truth(duration_s: float, seed: int = 0, t0: float = 1000.0, band_hz=(0.1, 1.2),
               jaw_close_s=None) -> Truth:
    """Free motion: per coordinate a sum of sines in `band_hz` with surgeon-like amplitudes."""
    rng = np.random.default_rng(seed)
    k = 6
    span = np.array([0.5, 0.12, 0.2, 0.02])  # rad, rad, rad, m: total amplitude per coordinate
    freq = rng.uniform(*band_hz, size=(2, 4, k))
    amp = span[None, :, None] * rng.uniform(0.3, 1.0, size=(2, 4, k)) / k * 2 / (1 + freq)
    phase = rng.uniform(0, 2 * np.pi, size=(2, 4, k))
    mean = np.array([[0.3, 0.55, 0.5, 0.10], [-0.4, 0.6, -0.5, 0.09]])
    if jaw_close_s is None:
        jaw_close_s = t0 + np.array([0.25, 0.7]) * duration_s
    return Truth(t0, duration_s, np.stack([amp, freq, phase], axis=-1), mean, np.asarray(jaw_close_s, float))


def _quaternions(tip_state: np.ndarray, mount_roll_rad: float, noise_rad: float, rng) -> np.ndarray:
    R_BE_inv = RotationMatrix.MakeZRotation(mount_roll_rad)  # R_WB = R_WE · RotZ(mount)
    out = np.empty((len(tip_state), 4))
    for i, (roll, depression, heading, _) in enumerate(tip_state):
        R_WB = rotation_from_trocar(roll, depression, heading).multiply(R_BE_inv)
        if noise_rad > 0:
            R_WB = R_WB.multiply(RotationMatrix.MakeXRotation(rng.normal(0, noise_rad))).multiply(
                RotationMatrix.MakeYRotation(rng.normal(0, noise_rad)))
        q = R_WB.ToQuaternion()
        out[i] = q.w(), q.x(), q.y(), q.z()
    return out


def _ema_ranges(truth: Truth, arm: int, p: StandinLogger, t_start: float, t_end: float, rng):
    """Range times and filtered ranges (the firmware's EMA output after each range)."""
    r_t = np.arange(t_start - 3.0, t_end, p.tof_period_s)
    depth = truth.tip_state(r_t)[:, arm, 3]
    ranges = p.shaft_length_m - depth + rng.normal(0, p.tof_noise_m, len(r_t))
    if p.tof_quantum_m > 0:
        ranges = np.round(ranges / p.tof_quantum_m) * p.tof_quantum_m
    filtered = np.empty_like(ranges)
    y = ranges[0]
    for i, r in enumerate(ranges):
        y += p.tof_alpha * (r - y)
        filtered[i] = y
    return r_t, filtered


def simulate_standin(truth: Truth, p: StandinLogger, seed: int = 0, t_end: float | None = None) -> dict:
    """arm -> channel -> LoggerChannelSamples of the stand-in logger watching `truth` (anything with
    t0, duration_s, tip_state(t) and jaw(t) as Truth has)."""
    rng = np.random.default_rng(seed + 1)
    t_start = truth.t0
    t_end = truth.t0 + truth.duration_s if t_end is None else t_end
    loggers = {}

    def board(s):
        return p.clock_offset_s + (1 + 1e-6 * p.clock_drift_ppm) * (s - truth.t0)

    def keep(n):
        return rng.random(n) >= p.loss_probability

    def jitter(n):
        return rng.exponential(p.jitter_mean_s, n) if p.jitter_mean_s > 0 else np.zeros(n)

    for a, arm in enumerate(ARMS):
        r_t, filtered = _ema_ranges(truth, a, p, t_start, t_end, rng)
        if p.row_period_s:
            s = np.arange(t_start, t_end, p.row_period_s)
            s = s[keep(len(s))]
            host = s + jitter(len(s))
            times = {"imu": (s, host), "tof": (s, host), "hall": (s, host)}
            delay = {"imu": p.attitude_L_s, "tof": p.depth_L_s, "hall": p.jaw_L_s}
        else:
            times, delay = {}, {}
            for channel, period, L in (("imu", p.imu_period_s, p.attitude_L_s),
                                       ("tof", p.tof_period_s, p.depth_L_s),
                                       ("hall", p.hall_period_s, p.jaw_L_s)):
                s = np.arange(t_start + rng.uniform(0, period), t_end, period)
                s = s[keep(len(s))]
                times[channel] = (s, s + jitter(len(s)))
                delay[channel] = L
        # Values as of (sample time − row delay): the row logger carries each channel's own latency.
        s, host = times["imu"]
        q = _quaternions(truth.tip_state(s - delay["imu"])[:, a], p.imu_mount_roll_rad,
                         p.attitude_noise_rad, rng)
        imu = np.column_stack([q, np.zeros((len(s), 6))])
        imu[:, 9] = 9.81
        s_tof, host_tof = times["tof"]
        i = np.clip(np.searchsorted(r_t, s_tof - delay["tof"], side="right") - 1, 0, None)
        tof = filtered[i][:, None]
        s_hall, host_hall = times["hall"]
        aperture = truth.jaw(s_hall - delay["hall"])[:, a]
        raw = np.rint(p.hall_adc_closed + aperture * (p.hall_adc_open - p.hall_adc_closed)
                      + rng.normal(0, 3, len(s_hall)))
        aperture = np.clip((raw - p.hall_adc_closed) / (p.hall_adc_open - p.hall_adc_closed), 0, 1)
        loggers[arm] = {
            "imu": LoggerChannelSamples(host, board(s), imu),
            "tof": LoggerChannelSamples(host_tof, board(s_tof), tof),
            "hall": LoggerChannelSamples(host_hall, board(s_hall), np.column_stack([aperture, raw])),
        }
    return loggers


def capture_times(truth: Truth, p: StandinLogger) -> np.ndarray:
    """True capture times of the endoscope frames over the truth's span."""
    return np.arange(truth.t0, truth.t0 + truth.duration_s, 1.0 / p.fps)


def make_episode(generation: str = "invivo", duration_s: float = 10.0, seed: int = 0, name: str = "ep0000",
                 p: StandinLogger | None = None) -> tuple[Episode, Truth]:
    """A labelled synthetic episode: phases in equal-ish parts, the grasper closing late in the grasp
    approach, the dissector in the cut approach, the pedal pressed in the cut (in vivo)."""
    p = p or STANDINS[generation]
    t0 = 1000.0 + 100.0 * seed
    b = t0 + np.array([0.0, 0.3, 0.5, 0.8, 1.0]) * duration_s
    truth = make_truth(duration_s, seed, t0,
                       jaw_close_s=[b[1] - 0.6, b[2] + 0.6 * (b[3] - b[2])])
    loggers = simulate_standin(truth, p, seed)
    frames = capture_times(truth, p) + p.endoscope_L_s
    pedal_t = np.array([b[3] + 0.2, b[3] + 1.0]) if generation == "invivo" else np.zeros(0)
    pedal_p = np.array([True, False]) if generation == "invivo" else np.zeros(0, bool)
    episode = Episode(
        name=name, generation=generation, loggers=loggers, frame_times_s=frames,
        pedal_times_s=pedal_t, pedal_pressed=pedal_p, phase_boundaries_s=b,
        metadata={"shaft_length_m": {arm: p.shaft_length_m for arm in ARMS},
                  "imu_mount_roll_rad": p.imu_mount_roll_rad,
                  "board_ids": {"left": "G7", "right": "D3"}, "fps": p.fps, "repairs": []})
    assert len(b) == len(PHASES) + 1
    return episode, truth


def synthetic_frames(n: int, height: int = 192, width: int = 320):
    """Frames whose mean brightness encodes the frame index (8 levels apart, mod 256)."""
    for i in range(n):
        yield np.full((height, width, 3), (8 * i) % 256, np.uint8)
