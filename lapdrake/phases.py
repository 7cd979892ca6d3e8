"""The surgical phases and the two timing channels that condition the policy (docs/design.md §5).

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
# Seconds of each phase (grasp approach, lift, cut approach, cut) where nothing better is known: the
# oracle's clock for the scripted surgeon, or for a checkpoint that does not carry its corpus's.
NOMINAL_PHASE_DURATIONS_S = (3.0, 1.5, 3.0, 2.0)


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


def phase_durations_from_channels(t, phase, fraction) -> np.ndarray:
    """(len(PHASES),) seconds of each phase of one episode, read back from its channels (the inverse of
    `phase_channels` on the samples strictly inside a phase: the slope of time over fraction between
    the phase's first and last such sample); NaN for a phase with fewer than two of them."""
    t, phase, fraction = (np.asarray(a, float).reshape(-1) for a in (t, phase, fraction))
    durations = np.full(len(PHASES), np.nan)
    for k in range(len(PHASES)):
        inside = np.flatnonzero((phase == k) & (fraction > 0.0) & (fraction < 1.0))
        if len(inside) >= 2:
            i, j = inside[0], inside[-1]
            if fraction[j] - fraction[i] > 1e-3:
                durations[k] = (t[j] - t[i]) / (fraction[j] - fraction[i])
    return durations


def corpus_phase_durations(per_episode) -> np.ndarray | None:
    """The median over episodes of each phase's duration (rows from `phase_durations_from_channels`),
    None when some phase is never seen: the clock a policy trained on those episodes was shown."""
    rows = np.asarray(list(per_episode), float).reshape(-1, len(PHASES))
    if len(rows) == 0 or np.any(np.all(np.isnan(rows), axis=0)):
        return None
    return np.nanmedian(rows, axis=0)
