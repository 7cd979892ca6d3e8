"""Per-channel latency identification against a robot ground truth (paper Sec. III-B, docs/design.md §4).

For every excitation frequency of the swept-sine protocol the complex response G(jω) of a channel is
the ratio of the phasors of its samples and of the ground truth, each obtained by least-squares
projection of the steady window on [1, t, cos ωt, sin ωt] (the samples may be irregular in time). Over
frequency we then fit

    H(jω) = K e^(−jωL) / (1 + jωT),   L, T ≥ 0,

by nonlinear least squares on the wrapped phase error and the (down-weighted) log-gain error. L is the transport delay, T the
first-order lag, L + T the low-frequency delay; a channel with T ≈ 0 is corrected by a time shift, one
with large T is not.

The depth channel's static calibration (the ToF's fixed gain and offset, `fit_depth_calibration`) comes
from the same run: the truth depth is passed through the fitted delay and lag and the logged ℓ − range
regressed on it over the steady windows; inverting that line gives depth ≈ gain · (ℓ − range) + offset.

The endoscope's latency comes from cross-correlating image motion energy with the IMU's angular speed
(`endoscope_lag_s`); that lag is relative to the IMU, so the IMU's own latency is added back.

`identify_logger` runs the whole protocol for a logger generation.
"""

import dataclasses

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from lapdrake.logger import decode
from lapdrake.logger.clock import lower_envelope_fit, map_samples
from lapdrake.logger.protocol import SweepProtocol, protocol_segments

CHANNELS = ("attitude", "depth", "jaw")

# Weight of log-gain against phase residuals (rad) in the fit. The delay is what compensation uses, and a
# boxcar or sample-and-hold in the firmware droops the gain a little without any phase lag; weighting gain
# fully would turn that droop into a spurious T. A true first-order lag shows in the phase anyway.
GAIN_WEIGHT = 0.3


# ---- per-frequency response -------------------------------------------------------------------------

def sinusoid_phasor(t, y, frequency_hz: float) -> complex:
    """Phasor c − j·s of y ≈ c0 + c1·(t − t̄) + c·cos ωt + s·sin ωt (least squares, irregular t)."""
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    w = 2 * np.pi * frequency_hz
    A = np.column_stack([np.ones_like(t), t - t.mean(), np.cos(w * t), np.sin(w * t)])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    return complex(coef[2], -coef[3])


@dataclasses.dataclass(frozen=True)
class FrequencyResponse:
    """Measured complex responses of one channel: one point per (axis, frequency)."""

    frequency_hz: np.ndarray
    response: np.ndarray   # complex
    axis: tuple            # which truth axis each point compares (e.g. "roll", "depression")

    @property
    def gain(self) -> np.ndarray:
        return np.abs(self.response)

    @property
    def delay_s(self) -> np.ndarray:
        """Phase delay −∠G/ω, the phase unwrapped along frequency per axis."""
        out = np.empty(len(self.frequency_hz))
        for name in dict.fromkeys(self.axis):
            idx = np.array([i for i, a in enumerate(self.axis) if a == name])
            idx = idx[np.argsort(self.frequency_hz[idx])]
            phase = np.unwrap(np.angle(self.response[idx]))
            out[idx] = -phase / (2 * np.pi * self.frequency_hz[idx])
        return out

    @staticmethod
    def concatenate(responses) -> "FrequencyResponse":
        return FrequencyResponse(np.concatenate([r.frequency_hz for r in responses]),
                                 np.concatenate([r.response for r in responses]),
                                 tuple(a for r in responses for a in r.axis))


def frequency_response(truth_t, truth_y, meas_t, meas_y, segments, axis: str = "") -> FrequencyResponse:
    """G = Y/U per protocol segment, from the truth (truth_t, truth_y) and a channel's mapped samples."""
    truth_t, truth_y, meas_t, meas_y = (np.asarray(a, float) for a in (truth_t, truth_y, meas_t, meas_y))
    f, G = [], []
    for seg in segments:
        su = (truth_t >= seg.t_start_s) & (truth_t < seg.t_end_s)
        sy = (meas_t >= seg.t_start_s) & (meas_t < seg.t_end_s) & np.isfinite(meas_y)
        if su.sum() < 8 or sy.sum() < 8:
            continue
        U = sinusoid_phasor(truth_t[su], truth_y[su], seg.frequency_hz)
        Y = sinusoid_phasor(meas_t[sy], meas_y[sy], seg.frequency_hz)
        f.append(seg.frequency_hz)
        G.append(Y / U)
    return FrequencyResponse(np.array(f), np.array(G, complex), (axis,) * len(f))


# ---- delay + first-order lag fit ---------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class DelayLagFit:
    """H(jω) = gain · e^(−jωL) / (1 + jωT)."""

    L_s: float
    T_s: float
    gain: float = 1.0

    def response(self, frequency_hz) -> np.ndarray:
        w = 2 * np.pi * np.asarray(frequency_hz, float)
        return self.gain * np.exp(-1j * w * self.L_s) / (1 + 1j * w * self.T_s)

    def delay_s(self, frequency_hz) -> np.ndarray:
        """Phase delay of the model: L + atan(ωT)/ω."""
        w = 2 * np.pi * np.asarray(frequency_hz, float)
        return self.L_s + np.arctan(w * self.T_s) / w

    def gain_at(self, frequency_hz) -> np.ndarray:
        return np.abs(self.response(frequency_hz))

    def summary(self) -> dict:
        return {"L_ms": 1e3 * self.L_s, "T_ms": 1e3 * self.T_s, "L_plus_T_ms": 1e3 * (self.L_s + self.T_s),
                "gain_at_1hz": float(self.gain_at(1.0)), "dc_gain": self.gain}


PURE_DELAY_TOLERANCE_S = 0.001


def fit_delay_lag(fr: FrequencyResponse, pure_delay_tolerance_s: float = PURE_DELAY_TOLERANCE_S
                  ) -> DelayLagFit:
    """Nonlinear least squares of H over frequency (wrapped phase and log-gain residuals; L, T ≥ 0).

    Model choice: when a pure delay (T = 0) already explains the measured phase delays to within
    `pure_delay_tolerance_s` RMS, T is reported as 0. Below ωT ≈ 0.3 the phase only sees L + T, and a
    moving average or a sample-and-hold in the firmware droops the gain a little with no phase lag; the
    free fit would split such a channel into a spurious L and T (the sum stays right), and compensation
    would then try to invert a lag that is not there.
    """
    w = 2 * np.pi * fr.frequency_hz
    G = fr.response
    ok = np.isfinite(G) & (np.abs(G) > 0)
    w, G = w[ok], G[ok]
    if len(w) < 2:
        raise ValueError("need at least two frequencies to fit a delay and a lag")

    def residual(x, T_fixed=None):
        L, T, log_k = (x[0], 0.0, x[1]) if T_fixed is not None else x
        H = np.exp(log_k - 1j * w * L) / (1 + 1j * w * T)
        r = np.log(G / H)  # real part: log-gain error; imaginary part: wrapped phase error
        return np.concatenate([GAIN_WEIGHT * r.real, r.imag])

    low = np.argsort(w)[:3]
    tau0 = float(np.clip(np.median(-np.angle(G[low]) / w[low]), 0.0, 2.0))
    log_k0 = float(np.log(np.abs(G[low]).mean()))
    best = None
    for frac in (0.0, 0.5, 0.95):
        x0 = [tau0 * (1 - frac), tau0 * frac + 1e-4, log_k0]
        sol = least_squares(residual, x0, bounds=([0.0, 0.0, -5.0], [2.0, 5.0, 5.0]), x_scale=[0.05, 0.05, 0.1])
        if best is None or sol.cost < best.cost:
            best = sol
    L, T, log_k = best.x
    pure = least_squares(lambda x: residual(x, T_fixed=0.0), [L + T, log_k],
                         bounds=([0.0, -5.0], [2.0, 5.0]), x_scale=[0.05, 0.1])
    delay_rms = np.sqrt(np.mean((pure.fun[len(w):] / w) ** 2))
    if delay_rms <= pure_delay_tolerance_s:
        return DelayLagFit(float(pure.x[0]), 0.0, float(np.exp(pure.x[1])))
    return DelayLagFit(float(L), float(T), float(np.exp(log_k)))


# ---- depth calibration ---------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class DepthCalibration:
    """depth ≈ gain · (ℓ − range) + offset_m: what undoes the ToF's fixed gain and offset."""

    gain: float = 1.0
    offset_m: float = 0.0


def fit_depth_calibration(truth_t, truth_depth, meas_t, raw_depth, fit: DelayLagFit, segments
                          ) -> DepthCalibration:
    """Static gain and offset of a depth channel whose dynamics `fit` describes.

    The truth (on a regular grid) goes through the fitted lag T (exact discretisation of 1/(1 + sT)) and
    delay L, and raw_depth = ℓ − range ≈ a · that + c is solved by least squares on the samples inside the
    steady windows (the protocol holds one nominal depth, so the slope rests on the sweep amplitudes,
    which the fitted dynamics account for). Returns gain 1/a and offset −c/a.
    """
    truth_t, truth_depth, meas_t, raw_depth = (np.asarray(a, float) for a in (truth_t, truth_depth, meas_t,
                                                                               raw_depth))
    lagged = truth_depth
    if fit.T_s > 0:
        alpha = 1.0 - np.exp(-float(np.median(np.diff(truth_t))) / fit.T_s)
        lagged, _ = lfilter([alpha], [1.0, alpha - 1.0], truth_depth, zi=[(1.0 - alpha) * truth_depth[0]])
    model = np.interp(meas_t - fit.L_s, truth_t, lagged)
    steady = np.zeros(len(meas_t), bool)
    for seg in segments:
        steady |= (meas_t >= seg.t_start_s) & (meas_t < seg.t_end_s)
    steady &= np.isfinite(raw_depth)
    A = np.column_stack([model[steady], np.ones(int(steady.sum()))])
    (a, c), *_ = np.linalg.lstsq(A, raw_depth[steady], rcond=None)
    return DepthCalibration(gain=float(1.0 / a), offset_m=float(-c / a))


# ---- endoscope ------------------------------------------------------------------------------------

def endoscope_lag_s(motion_t, motion, gyro_t, gyro_speed, max_lag_s: float = 0.25,
                    step_s: float = 0.0005) -> float:
    """Lag of image motion behind the IMU's angular speed, by normalised cross-correlation.

    motion_t, motion: image motion energy and its host times (e.g. endoscope.frame_difference_energy);
    gyro_t, gyro_speed: |ω| from the IMU on host time. Positive: the image shows motion later than the
    gyro reports it. The peak is refined by a parabola through its neighbours.
    """
    motion_t, motion, gyro_t, gyro_speed = (np.asarray(a, float) for a in (motion_t, motion, gyro_t,
                                                                            gyro_speed))
    sel = (motion_t > gyro_t[0] + max_lag_s) & (motion_t < gyro_t[-1] - max_lag_s)
    mt, m = motion_t[sel], motion[sel]
    m = (m - m.mean()) / (m.std() + 1e-12)
    lags = np.arange(-max_lag_s, max_lag_s + step_s / 2, step_s)
    g = np.interp(mt[None, :] - lags[:, None], gyro_t, gyro_speed)
    g = (g - g.mean(axis=1, keepdims=True)) / (g.std(axis=1, keepdims=True) + 1e-12)
    corr = (g * m[None, :]).mean(axis=1)
    i = int(np.argmax(corr))
    if 0 < i < len(lags) - 1:
        c0, c1, c2 = corr[i - 1], corr[i], corr[i + 1]
        den = c0 - 2 * c1 + c2
        shift = 0.5 * (c0 - c2) / den if den < 0 else 0.0
        return float(lags[i] + shift * step_s)
    return float(lags[i])


# ---- the whole protocol ----------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class ChannelIdentification:
    fit: DelayLagFit
    response: FrequencyResponse


@dataclasses.dataclass(frozen=True)
class LoggerIdentification:
    generation: str
    channels: dict          # name → ChannelIdentification
    endoscope_ms: float
    endoscope_lag_behind_imu_ms: float
    clock_drift_ppm: float
    truth_source: str
    depth_calibration: DepthCalibration = DepthCalibration()

    def report(self) -> dict:
        return {
            "generation": self.generation,
            "truth_source": self.truth_source,
            "channels": {name: {k: float(v) for k, v in c.fit.summary().items()}
                         for name, c in self.channels.items()},
            "endoscope_ms": float(self.endoscope_ms),
            "endoscope_lag_behind_imu_ms": float(self.endoscope_lag_behind_imu_ms),
            "clock_drift_ppm": float(self.clock_drift_ppm),
            "depth_gain": float(self.depth_calibration.gain),
            "depth_offset_m": float(self.depth_calibration.offset_m),
        }

    def latency_table(self):
        """The table `lapdrake.latency` reads (per channel L_ms, T_ms; endoscope_ms; depth calibration).

        The depth gain is kept to 1e−4 and the offset to 0.01 mm (ToF noise is ~1 mm per range).
        """
        from lapdrake.latency import ChannelLatency, LatencyTable
        kw = {name: ChannelLatency(L_ms=round(1e3 * c.fit.L_s, 2), T_ms=round(1e3 * c.fit.T_s, 2))
              for name, c in self.channels.items()}
        return LatencyTable(**kw, endoscope_ms=round(float(self.endoscope_ms), 2),
                            depth_gain=round(self.depth_calibration.gain, 4),
                            depth_offset_m=round(self.depth_calibration.offset_m, 5))


def identify_channels(shaft_length_m, imu_mount_roll_rad, t, coords, jaw, samples, segments) -> dict:
    """Fits attitude (roll and depression pooled), depth and jaw from logger samples on host time."""
    out = {}
    imu = samples["imu"]
    roll, depression, _ = decode.trocar_angles_from_quaternions(imu.values[:, :4], imu_mount_roll_rad)
    fr = FrequencyResponse.concatenate([
        frequency_response(t, coords[:, 0], imu.host_time_s, roll, segments, "roll"),
        frequency_response(t, coords[:, 1], imu.host_time_s, depression, segments, "depression")])
    out["attitude"] = ChannelIdentification(fit_delay_lag(fr), fr)
    tof = samples["tof"]
    # ℓ − range as logged, uncalibrated: the calibration is what identify_logger measures from it.
    depth = decode.depth_from_range(tof.values[:, 0], shaft_length_m)
    fr = frequency_response(t, coords[:, 3], tof.host_time_s, depth, segments, "depth")
    out["depth"] = ChannelIdentification(fit_delay_lag(fr), fr)
    hall = samples["hall"]
    fr = frequency_response(t, jaw, hall.host_time_s, hall.values[:, 0], segments, "jaw")
    out["jaw"] = ChannelIdentification(fit_delay_lag(fr), fr)
    return out


def identify_samples(generation: str, shaft_length_m: float, imu_mount_roll_rad: float, t, coords, jaw,
                     raw: dict, segments, calibration_segments, truth_source: str,
                     endoscope=None) -> LoggerIdentification:
    """Identifies every channel from raw logger samples (board and host stamps) against the truth.

    The core both the live protocol (`identify_logger`) and a recorded session
    (`lapdrake.logger.sweep_recording`) go through. t, coords (N, 4), jaw: the instrument's true
    trocar coordinates and jaw on host time. raw: channel -> LoggerChannelSamples as received. The
    board clock is mapped to host time by the lower envelope of the IMU stamps. endoscope: optional
    (motion times, image motion energy, imu) where `imu` is the mapped IMU stream that saw the motion
    (None: the recording's own IMU); the endoscope latency is then the lag of image motion behind
    the IMU's angular speed plus the attitude channel's own latency.
    """
    t, coords, jaw = (np.asarray(a, float) for a in (t, coords, jaw))
    clock = lower_envelope_fit(raw["imu"].board_time_s, raw["imu"].host_time_s)
    samples = {name: map_samples(s, clock) for name, s in raw.items()}
    channels = identify_channels(shaft_length_m, imu_mount_roll_rad, t, coords, jaw, samples, segments)
    tof = samples["tof"]
    calibration = fit_depth_calibration(t, coords[:, 3], tof.host_time_s,
                                        decode.depth_from_range(tof.values[:, 0], shaft_length_m),
                                        channels["depth"].fit, calibration_segments)
    lag_s = np.nan
    if endoscope is not None:
        motion_t, motion, imu = endoscope
        imu = samples["imu"] if imu is None else imu
        lag_s = endoscope_lag_s(np.asarray(motion_t, float), np.asarray(motion, float), imu.host_time_s,
                                decode.angular_speed(imu.values[:, 4:7]))
    att = channels["attitude"].fit
    return LoggerIdentification(generation, channels, 1e3 * (lag_s + att.L_s + att.T_s), 1e3 * lag_s,
                                clock.drift_ppm, truth_source, calibration)


def identify_logger(generation: str, seed: int = 0, params=None, ground_truth=None,
                    protocol: SweepProtocol = SweepProtocol(), truth_source: str = "kinematic",
                    endoscope: bool = True, endoscope_motion=None, progress: bool = False,
                    raw_out: dict | None = None) -> LoggerIdentification:
    """Runs the swept-sine protocol for a logger generation and identifies every channel.

    ground_truth: (t, coords (N, 4), jaw) of the instrument on host time; by default the kinematic
    `protocol.swept_sine_ground_truth`. The logger is simulated on it, its board clock mapped to host
    time by the lower envelope, and each channel fitted against the truth (`identify_samples`).
    raw_out: when given, receives the simulated raw samples (channel -> LoggerChannelSamples).
    """
    from tqdm import tqdm

    from lapdrake.logger.endoscope import simulate_endoscope_motion
    from lapdrake.logger.firmware import simulate_logger
    from lapdrake.logger.params import load_logger_params
    from lapdrake.logger.protocol import swept_sine_ground_truth

    steps = tqdm(total=3, desc=f"identify {generation}", disable=not progress)
    if params is None:
        params = load_logger_params(generation=generation)
    if ground_truth is None:
        ground_truth = swept_sine_ground_truth(generation, seed, protocol)
    t, coords, jaw = (np.asarray(a, float) for a in ground_truth)
    segments, (free0, free1) = protocol_segments(protocol)
    rng = np.random.default_rng(seed)
    raw = simulate_logger(t, coords[:, 0], coords[:, 1], coords[:, 2], coords[:, 3], jaw, params, rng)
    steps.update()
    motion = None
    if endoscope:
        if endoscope_motion is not None:
            et, ec, ej, (free0, free1) = endoscope_motion
            et, ec, ej = (np.asarray(a, float) for a in (et, ec, ej))
            raw_e = simulate_logger(et, ec[:, 0], ec[:, 1], ec[:, 2], ec[:, 3], ej, params,
                                    np.random.default_rng(seed + 2))["imu"]
            imu = map_samples(raw_e, lower_envelope_fit(raw_e.board_time_s, raw_e.host_time_s))
        else:
            et, ec, ej, imu = t, coords, jaw, None
        _, motion_t, energy = simulate_endoscope_motion(et, ec, ej, params.endoscope, seed + 1)
        # Only the free-motion part: there every axis moves at once, as in a demonstration, whereas
        # the sweep's axes oscillate with unrelated phases and |ω| and image motion need not agree.
        free = (motion_t > free0) & (motion_t < free1)
        motion = (motion_t[free], energy[free], imu)
    steps.update()
    result = identify_samples(generation, params.shaft_length_m, params.imu.mount_roll_rad, t, coords, jaw,
                              raw, segments, calibration_segments(protocol, segments), truth_source, motion)
    steps.update()
    steps.close()
    if raw_out is not None:
        raw_out.update(raw)
    return result


def calibration_segments(protocol: SweepProtocol, segments):
    """The segments the depth calibration uses: up to the velocity knee, at full sweep amplitude, where
    the droop of the firmware's averaging and hold (which the delay + lag model leaves out) is below 0.1 %."""
    return [s for s in segments if s.frequency_hz <= protocol.velocity_knee_hz]
