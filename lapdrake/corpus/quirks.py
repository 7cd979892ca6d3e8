"""Known quirks of the released corpora (DESIGN §9) and their repairs, shared by the readers."""

from __future__ import annotations

import numpy as np

from lapdrake.contract import PHASES, LoggerChannelSamples

# A Hall aperture plateau counts as saturated when the raw ADC still moves under it by more than this
# fraction of its unsaturated span (ADC noise peak to peak is around 1 %).
_SATURATION_RAW_SPREAD = 0.05
_MIN_SATURATED_SAMPLES = 5


def recover_hall_saturation(hall: LoggerChannelSamples) -> tuple[LoggerChannelSamples, str | None]:
    """Recomputes a Hall aperture that flat-lines at full closure from its raw ADC.

    The firmware clips its aperture estimate at a floor before the jaw is fully closed on one board,
    while the raw ADC keeps following the magnet. The aperture of the saturated samples is replaced by
    the linear ADC → aperture map fitted on the unsaturated ones. Returns the samples and an issue
    string (None when nothing was saturated).
    """
    if len(hall) < 20:
        return hall, None
    aperture, raw = hall.values[:, 0], hall.values[:, 1]
    floor = np.min(aperture)
    saturated = aperture <= floor + 1e-9
    free = ~saturated
    if saturated.sum() < _MIN_SATURATED_SAMPLES or free.sum() < 10:
        return hall, None
    raw_span = np.ptp(raw[free])
    raw_spread = np.ptp(raw[saturated])
    if raw_span <= 0 or raw_spread < _SATURATION_RAW_SPREAD * raw_span:
        return hall, None
    gain, offset = np.polyfit(raw[free], aperture[free], 1)
    values = hall.values.copy()
    values[saturated, 0] = np.clip(gain * raw[saturated] + offset, 0.0, 1.0)
    issue = (f"hall saturation at aperture {floor:.3f} on {int(saturated.sum())} samples: "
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
