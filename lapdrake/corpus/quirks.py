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


# -- The IMU's shaft axis -------------------------------------------------------------------------------
#
# The release says roll and depression come "from the IMU attitude" but not which board axis runs down
# the shaft; lapdrake assumes +z (corpus.align). The logger files also carry `rcm_position`, the tip on
# the shaft line through the trocar (m, in the IMU's gravity-referenced world frame, origin at the
# trocar), computed by the firmware in its own convention. Its direction p̂ is the shaft in W, so with the
# row's attitude R_WB the board's shaft axis is a_B = R_WBᵀ p̂ (p̂ = R_WB · a_B). `rcm_quat_rel` (attitude
# relative to a reference set at the trocar) carries no axis without that reference, so it is not used.

ASSUMED_SHAFT_AXIS_B = np.array([0.0, 0.0, 1.0])
SHAFT_AXES = {"+x": (1, 0, 0), "-x": (-1, 0, 0), "+y": (0, 1, 0), "-y": (0, -1, 0), "+z": (0, 0, 1), "-z": (0, 0, -1)}
# rcm_position rows shorter than this carry no direction (the firmware writes zeros before the trocar
# reference is set).
_MIN_RCM_NORM_M = 1e-3
_MIN_AXIS_ROWS = 10
# The recovered axis agrees with +z within this angle (IMU attitude noise and the firmware's rounding);
# an episode is consistent when 95 % of its rows lie within this angle of their mean axis.
AXIS_AGREES_DEG = 5.0
AXIS_SPREAD_DEG = 5.0


def quaternions_to_matrices(q_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q_wxyz, float).T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1)], axis=-2)


def shaft_axis_from_rcm(q_WB_wxyz: np.ndarray, rcm_position_m: np.ndarray) -> tuple[np.ndarray | None, float, int]:
    """The board's shaft axis a_B (unit), the 95th-percentile angle (deg) of the rows' axes about it,
    and the number of rows used; (None, nan, n) when fewer than 10 rows carry a direction."""
    q = np.asarray(q_WB_wxyz, float).reshape(-1, 4)
    p = np.asarray(rcm_position_m, float).reshape(-1, 3)[: len(q)]
    q = q[: len(p)]
    norm = np.linalg.norm(p, axis=1)
    ok = np.isfinite(norm) & (norm > _MIN_RCM_NORM_M) & np.all(np.isfinite(q), axis=1)
    q_norm = np.linalg.norm(q, axis=1)
    ok &= np.abs(q_norm - 1.0) < 0.1
    n = int(ok.sum())
    if n < _MIN_AXIS_ROWS:
        return None, float("nan"), n
    R_WB = quaternions_to_matrices(q[ok] / q_norm[ok, None])
    p_hat_W = p[ok] / norm[ok, None]
    a_B = np.einsum("nji,nj->ni", R_WB, p_hat_W)  # R_WBᵀ p̂
    mean = a_B.mean(axis=0)
    mean /= np.linalg.norm(mean)
    spread = np.degrees(np.arccos(np.clip(a_B @ mean, -1.0, 1.0)))
    return mean, float(np.percentile(spread, 95)), n


def rotation_taking_z_to(axis_B: np.ndarray) -> np.ndarray:
    """q_BS (w, x, y, z): the smallest rotation taking S's +z onto `axis_B` (its roll about the shaft is
    not observable from the shaft line; the smallest rotation keeps the board's own roll reference)."""
    a = np.asarray(axis_B, float) / np.linalg.norm(axis_B)
    z = ASSUMED_SHAFT_AXIS_B
    c = float(z @ a)
    if c < -1.0 + 1e-9:  # opposite: half a turn about x
        return np.array([0.0, 1.0, 0.0, 0.0])
    v = np.cross(z, a)
    q = np.array([1.0 + c, *v])
    return q / np.linalg.norm(q)


def quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a ⊗ b of (..., 4) w x y z quaternions."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, float), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def check_shaft_axis(q_WB_wxyz, rcm_position_m, override: str = "auto") -> dict:
    """The IMU shaft-axis verdict of one board: what was recovered, whether it agrees with the assumed +z,
    and the correction q_BS to apply to the board's quaternions (None when none is applied).

    override: "auto" (recover from rcm_position, correct when consistent), or one of SHAFT_AXES (the
    corpus's own mount, given by the user: applied whatever the rcm rows say, which are still compared).
    Returns {axis_B, spread_deg, rows, angle_deg, status, correction_wxyz}; status is one of "assumed
    (no rcm_position)", "agrees", "corrected", "inconsistent (not corrected)", "override".
    """
    axis, spread, rows = shaft_axis_from_rcm(q_WB_wxyz, rcm_position_m)
    out = {"axis_B": None if axis is None else [round(float(x), 4) for x in axis], "spread_deg": spread,
           "rows": rows, "angle_deg": float("nan"), "correction_wxyz": None}
    if axis is not None:
        out["angle_deg"] = float(np.degrees(np.arccos(np.clip(axis @ ASSUMED_SHAFT_AXIS_B, -1.0, 1.0))))
    if override != "auto":
        if override not in SHAFT_AXES:
            raise ValueError(f"IMU shaft axis {override!r}: expected auto or one of {', '.join(SHAFT_AXES)}")
        given = np.array(SHAFT_AXES[override], float)
        out["status"] = "override"
        out["override"] = override
        if axis is not None:
            out["override_vs_rcm_deg"] = float(np.degrees(np.arccos(np.clip(axis @ given, -1.0, 1.0))))
        out["correction_wxyz"] = None if override == "+z" else rotation_taking_z_to(given).tolist()
        return out
    if axis is None:
        out["status"] = "assumed (no rcm_position)"
    elif spread > AXIS_SPREAD_DEG:
        out["status"] = "inconsistent (not corrected)"
    elif out["angle_deg"] <= AXIS_AGREES_DEG:
        out["status"] = "agrees"
    else:
        out["status"] = "corrected"
        out["correction_wxyz"] = rotation_taking_z_to(axis).tolist()
    return out


def axis_label(verdict: dict | None) -> str:
    """A short column text: the recovered axis rounded to a board axis, and what was done."""
    if not verdict:
        return ""
    status = verdict["status"]
    axis = verdict.get("axis_B")
    name = "?"
    if verdict.get("override"):
        name = verdict["override"]
    elif axis is not None:
        k = int(np.argmax(np.abs(axis)))
        name = ("+" if axis[k] > 0 else "-") + "xyz"[k]
    short = {"assumed (no rcm_position)": "+z assumed", "agrees": f"{name} ok", "corrected": f"{name} fixed",
             "inconsistent (not corrected)": f"{name}? spread", "override": f"{name} given"}
    return short.get(status, status)


def apply_shaft_axis(q_WB_wxyz: np.ndarray, verdict: dict) -> np.ndarray:
    """The board quaternions turned so that +z runs down the shaft (q_WS = q_WB ⊗ q_BS)."""
    if verdict.get("correction_wxyz") is None:
        return q_WB_wxyz
    return quaternion_product(q_WB_wxyz, np.asarray(verdict["correction_wxyz"], float))
