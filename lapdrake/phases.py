"""The surgical phases and the two timing channels that condition the policy (DESIGN §5).

Given the phase boundaries of an episode (start times of grasp approach, lift, cut approach, cut and
the episode end), at time t:
- `phase` is the ordinal index into contract.PHASES,
- `fraction` is the fraction of the current phase elapsed, 0..1,
- `time_to_boundary` is the time to the next boundary divided by TIME_TO_BOUNDARY_NORM_S, clipped to
  0..1 (a fixed horizon, so it is not just 1 − fraction: it says how soon, in seconds, the phase ends).
"""

from __future__ import annotations

import numpy as np

from lapdrake.contract import PHASES

TIME_TO_BOUNDARY_NORM_S = 5.0


def phase_channels(t, boundaries_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(phase, fraction, time_to_boundary) arrays for times t; boundaries_s has len(PHASES) + 1 entries."""
    b = np.asarray(boundaries_s, float)
    if b.shape != (len(PHASES) + 1,) or np.any(np.diff(b) < 0):
        raise ValueError(f"need {len(PHASES) + 1} non-decreasing phase boundaries, got {boundaries_s!r}")
    t = np.atleast_1d(np.asarray(t, float))
    phase = np.clip(np.searchsorted(b, t, side="right") - 1, 0, len(PHASES) - 1)
    start, end = b[phase], b[phase + 1]
    duration = np.maximum(end - start, 1e-9)
    fraction = np.clip((t - start) / duration, 0.0, 1.0)
    time_to_boundary = np.clip((end - t) / TIME_TO_BOUNDARY_NORM_S, 0.0, 1.0)
    return phase, fraction, time_to_boundary
