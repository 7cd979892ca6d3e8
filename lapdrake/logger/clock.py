"""Board clock → host clock by lower-envelope regression (paper Sec. III-A, "Synchronization").

A packet stamped with board time b arrives at host time h = a·b + c + δ, with δ ≥ 0: transport and
scheduling only ever add delay. Ordinary least squares fits the mean of δ into the offset (biased by the
mean jitter); the lower envelope fits the line under all points that hugs them from below,

    minimise  Σ (h_i − a·b_i − c)   subject to   h_i ≥ a·b_i + c,

a two-variable linear program (solved with HiGHS through scipy.optimize.linprog). Its optimum is the edge
of the points' lower convex hull above the mean board time. The offset then includes the *minimum*
transport delay, which is the right reference: a mapped sample is placed when the fastest packet would
have arrived, and identification measures every channel's latency against that.
"""

import dataclasses

import numpy as np
from scipy.optimize import linprog


@dataclasses.dataclass(frozen=True)
class ClockMap:
    """host = rate·board + offset_s (board and host in seconds)."""

    rate: float
    offset_s: float

    def to_host(self, board_s) -> np.ndarray:
        return self.rate * np.asarray(board_s, float) + self.offset_s

    @property
    def drift_ppm(self) -> float:
        """Host seconds per board second, less one, in ppm (the board runs slow when positive)."""
        return (self.rate - 1.0) * 1e6


def _prepare(board_s, host_s):
    b = np.asarray(board_s, float).ravel()
    h = np.asarray(host_s, float).ravel()
    ok = np.isfinite(b) & np.isfinite(h)
    b, h = b[ok], h[ok]
    if len(b) < 2:
        raise ValueError("clock mapping needs at least two stamped samples")
    # Work on the deviation from slope 1 about the mean board time: well conditioned in seconds.
    b_mean = b.mean()
    span = max(np.ptp(b), 1e-9)
    x = (b - b_mean) / span
    y = h - b
    y0 = y.min()
    return b_mean, span, x, y - y0, y0


def _to_map(u, v, b_mean, span, y0) -> ClockMap:
    # h = b + y0 + u·(b − b_mean)/span + v
    rate = 1.0 + u / span
    return ClockMap(rate, y0 + v - u * b_mean / span)


def lower_envelope_fit(board_s, host_s) -> ClockMap:
    """The lower-envelope line host ≈ a·board + c under all (board, host) stamps."""
    b_mean, span, x, y, y0 = _prepare(board_s, host_s)
    # Variables (u, v): line y = u·x + v. Σ(y − u x − v) is minimised by maximising Σx·u + N·v (Σx = 0
    # up to rounding, kept for exactness).
    res = linprog(c=[-x.sum(), -len(x)], A_ub=np.column_stack([x, np.ones_like(x)]), b_ub=y,
                  bounds=[(None, None), (None, None)], method="highs")
    if not res.success:
        raise RuntimeError(f"lower-envelope linear program failed: {res.message}")
    u, v = res.x
    return _to_map(u, v, b_mean, span, y0)


def least_squares_fit(board_s, host_s) -> ClockMap:
    """Ordinary least squares host ≈ a·board + c (biased by the mean of one-sided jitter)."""
    b_mean, span, x, y, y0 = _prepare(board_s, host_s)
    u, v = np.polyfit(x, y, 1)
    return _to_map(u, v, b_mean, span, y0)


def map_samples(samples, clock: ClockMap):
    """A copy of contract.LoggerChannelSamples whose host_time_s is the board stamp mapped to host time."""
    return dataclasses.replace(samples, host_time_s=clock.to_host(samples.board_time_s))
