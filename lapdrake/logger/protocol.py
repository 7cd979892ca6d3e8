"""The swept-sine identification protocol (paper Sec. III-B, Fig. 3(a)) and its kinematic ground truth.

The FR3 drives the instrument through the trocar along a stepped sine sweep: at each excitation
frequency every trocar coordinate and the jaw oscillate about a nominal pose (each axis with its own
phase), ramped in, held until the slowest firmware filter has settled, measured for a whole number of
cycles and ramped out. Above `velocity_knee_hz` the amplitude falls as 1/f so the tip speed stays within
what the arm tracks. A last segment of free motion (point-to-point moves and pauses, as a surgeon moves) serves the endoscope
cross-correlation.

`swept_sine_ground_truth` returns the *commanded* motion sampled at 200 Hz (the rate at which the FR3 tip
pose is published); `lapdrake.apps.identify` can instead take the tip pose of a simulated FR3 that tracks
it (see `fr3_swept_sine_ground_truth` there).
"""

import dataclasses

import numpy as np

TRUTH_RATE_HZ = 200.0
AXES = ("roll", "depression", "heading", "depth", "jaw")


@dataclasses.dataclass(frozen=True)
class SweepProtocol:
    frequencies_hz: tuple = (0.2, 0.3, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8)
    ramp_s: float = 0.5
    settle_s: float = 1.5       # ≥ 4.5 time constants of the ex-vivo depth EMA
    min_cycles: int = 3
    min_measure_s: float = 5.0
    lead_in_s: float = 1.0
    free_motion_s: float = 20.0
    velocity_knee_hz: float = 0.7
    # Nominal pose and amplitudes below the knee: roll, depression, heading (rad), depth (m), jaw (0..1).
    nominal: tuple = (0.0, 0.6, 0.0, 0.12, 0.5)
    amplitude: tuple = (0.35, 0.10, 0.10, 0.02, 0.3)


@dataclasses.dataclass(frozen=True)
class Segment:
    """One excitation frequency: the steady window [t_start_s, t_end_s) holds whole cycles."""

    frequency_hz: float
    t_start_s: float
    t_end_s: float


def _envelope(t, t0, t1, ramp):
    """0 → 1 raised-cosine ramp on [t0, t0+ramp], 1 until t1, 1 → 0 on [t1, t1+ramp]."""
    up = np.clip((t - t0) / ramp, 0, 1)
    down = np.clip((t1 + ramp - t) / ramp, 0, 1)
    return 0.5 * (1 - np.cos(np.pi * np.minimum(up, down)))


def protocol_segments(protocol: SweepProtocol = SweepProtocol()):
    """The measurement segments and the free-motion window (t0, t1) of the protocol."""
    segments, t = [], protocol.lead_in_s
    for f in protocol.frequencies_hz:
        cycles = max(protocol.min_cycles, int(np.ceil(f * protocol.min_measure_s)))
        start = t + protocol.ramp_s + protocol.settle_s
        end = start + cycles / f
        segments.append(Segment(float(f), float(start), float(end)))
        t = end + protocol.ramp_s
    free = (t + protocol.ramp_s, t + protocol.ramp_s + protocol.free_motion_s)
    return segments, free


def commanded_motion(protocol: SweepProtocol, seed: int, t: np.ndarray) -> np.ndarray:
    """(len(t), 5) commanded roll, depression, heading, depth, jaw at times t."""
    g = np.random.default_rng([int(seed), 7])
    segments, (f0, f1) = protocol_segments(protocol)
    nominal = np.asarray(protocol.nominal, float)
    amp = np.asarray(protocol.amplitude, float)
    x = np.tile(nominal, (len(t), 1))
    for seg in segments:
        # The envelope reaches 1 at the start of the settle time and leaves it at the end of the window.
        t_up = seg.t_start_s - protocol.settle_s - protocol.ramp_s
        env = _envelope(t, t_up, seg.t_end_s, protocol.ramp_s)
        active = env > 0
        scale = min(1.0, protocol.velocity_knee_hz / seg.frequency_hz)
        phases = g.uniform(0, 2 * np.pi, len(AXES))
        w = 2 * np.pi * seg.frequency_hz
        x[active] += (env[active, None] * scale * amp[None, :]
                      * np.sin(w * t[active, None] + phases[None, :]))
    # Free motion: surgeon-like point-to-point moves (raised-cosine velocity profile, all axes at once)
    # separated by pauses, so that image motion and angular speed rise and fall together.
    t_move = f0
    x_prev = nominal.copy()
    while t_move < f1:
        duration = g.uniform(0.3, 0.8)
        last = t_move + duration + 0.7 > f1
        target = nominal if last else nominal + amp * g.uniform(-1.0, 1.0, len(AXES))
        tau = (t - t_move) / duration
        during = (tau > 0) & (tau <= 1)
        after = tau > 1
        x[during] = x_prev + (target - x_prev) * (0.5 * (1 - np.cos(np.pi * tau[during])))[:, None]
        x[after & (t < f1 + protocol.ramp_s)] = target
        x_prev = target
        t_move += duration + g.uniform(0.1, 0.6)
        if last:
            break
    x[:, 4] = np.clip(x[:, 4], 0.0, 1.0)
    return x


def protocol_duration_s(protocol: SweepProtocol = SweepProtocol()) -> float:
    _, (_, f1) = protocol_segments(protocol)
    return f1 + protocol.ramp_s + 0.5


def swept_sine_ground_truth(generation: str, seed: int, protocol: SweepProtocol = SweepProtocol()):
    """Kinematic ground truth of the protocol: (t (N,), trocar coords (N, 4), jaw (N,)) at 200 Hz.

    trocar coords are [roll, depression, heading, depth_m]. `generation` only names the logger that
    the protocol is run for (both use the same protocol, as in the paper).
    """
    del generation
    t = np.arange(0.0, protocol_duration_s(protocol), 1.0 / TRUTH_RATE_HZ)
    x = commanded_motion(protocol, seed, t)
    return t, x[:, :4], x[:, 4]
