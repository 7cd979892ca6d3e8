"""Known quirks of the released corpora (docs/design.md §9) and their repairs, shared by the readers."""

from __future__ import annotations

import numpy as np

from lapdrake.contract import PHASES, LoggerChannelSamples

# The saturated board's firmware reads full closure as *open* (CORPORA.md, in-vivo issue 2): a sample is
# saturated when its aperture reads at least this open while its raw ADC lies on the closed side.
_OPEN_READING = 0.95
_MIN_SATURATED_SAMPLES = 3
_MIN_FREE_SAMPLES = 10


def _monotone_map(raw: np.ndarray, aperture: np.ndarray):
    """aperture(raw) as a monotone piecewise-linear map through per-bin medians of trusted pairs."""
    order = np.argsort(raw, kind="stable")
    raw, aperture = raw[order], aperture[order]
    bins = np.array_split(np.arange(len(raw)), min(64, max(2, len(raw) // 8)))
    x = np.array([np.median(raw[b]) for b in bins])
    y = np.array([np.median(aperture[b]) for b in bins])
    y = np.maximum.accumulate(y) if y[-1] >= y[0] else np.minimum.accumulate(y)
    x, first = np.unique(x, return_index=True)
    y = y[first]
    # Saturated samples lie beyond the trusted ADC range (no trusted pair at full closure): extend the map
    # linearly with the slope of its outer quarter on each side.
    k = max(2, len(x) // 4)
    lo, hi = np.polyfit(x[:k], y[:k], 1), np.polyfit(x[-k:], y[-k:], 1)

    def aperture_of(r):
        r = np.asarray(r, float)
        a = np.interp(r, x, y)
        a = np.where(r < x[0], np.polyval(lo, r), a)
        a = np.where(r > x[-1], np.polyval(hi, r), a)
        return np.clip(a, 0.0, 1.0)
    return aperture_of


def recover_hall_saturation(hall: LoggerChannelSamples) -> tuple[LoggerChannelSamples, str | None]:
    """Recovers a Hall aperture that reads *open* at full closure from its raw ADC.

    On one in-vivo board the firmware's aperture wraps to open when the magnet comes closest (full
    closure), while the raw ADC keeps following the magnet. The closed side of the ADC range is where
    the aperture is small among the unambiguous mid-range samples; a sample that reads open with an ADC
    on that side is saturated. Its aperture is replaced by the monotone ADC → aperture map fitted on the
    other samples (full closure maps to the closed end). Returns the samples and a repair note (None
    when nothing was saturated).
    """
    if len(hall) < 20:
        return hall, None
    aperture, raw = hall.values[:, 0], hall.values[:, 1]
    ok = np.isfinite(aperture) & np.isfinite(raw)
    mid = ok & (aperture > 0.05) & (aperture < 0.95)
    if mid.sum() < _MIN_FREE_SAMPLES or np.ptp(raw[mid]) == 0:
        return hall, None
    closed_raw = np.median(raw[mid & (aperture < 0.5)]) if np.any(mid & (aperture < 0.5)) else None
    open_raw = np.median(raw[mid & (aperture >= 0.5)]) if np.any(mid & (aperture >= 0.5)) else None
    if closed_raw is None or open_raw is None or closed_raw == open_raw:
        return hall, None
    towards_closed = np.sign(closed_raw - open_raw)
    midpoint = 0.5 * (closed_raw + open_raw)
    saturated = ok & (aperture >= _OPEN_READING) & (towards_closed * (raw - midpoint) > 0)
    free = ok & ~saturated
    if saturated.sum() < _MIN_SATURATED_SAMPLES or free.sum() < _MIN_FREE_SAMPLES:
        return hall, None
    values = hall.values.copy()
    values[saturated, 0] = _monotone_map(raw[free], aperture[free])(raw[saturated])
    issue = (f"hall saturation: {int(saturated.sum())} samples read open at full closure; "
             "recovered from the raw ADC")
    return LoggerChannelSamples(hall.host_time_s, hall.board_time_s, values), issue


def closing_in_phase(hall: LoggerChannelSamples, start_s: float, end_s: float) -> float:
    """The largest drop of the jaw aperture within [start_s, end_s): how much the jaw closed there."""
    t = hall.host_time_s
    a = hall.values[(t >= start_s) & (t < end_s), 0]
    if len(a) == 0:
        return 0.0
    return float(np.max(np.maximum.accumulate(a) - a))


def first_closing_time(hall: LoggerChannelSamples, drop: float = 0.4) -> float:
    """Host time at which the aperture first fell `drop` below its running maximum (inf if never)."""
    a = hall.values[:, 0]
    if len(a) == 0:
        return np.inf
    closed = np.flatnonzero(np.maximum.accumulate(a) - a >= drop)
    return float(hall.host_time_s[closed[0]]) if len(closed) else np.inf


def grasper_score(hall: LoggerChannelSamples, phase_boundaries_s) -> float:
    """How much a board behaves like the grasper (left): closes in the grasp approach, not the cut one.

    With phase labels: closing in grasp_approach minus closing in cut_approach (the dissector closes in
    the cut approach; the grasper is already closed then). Without: minus the time of the first closing.
    """
    if phase_boundaries_s is None:
        return -first_closing_time(hall)
    b = phase_boundaries_s
    g, c = PHASES.index("grasp_approach"), PHASES.index("cut_approach")
    return closing_in_phase(hall, b[g], b[g + 1]) - closing_in_phase(hall, b[c], b[c + 1])
