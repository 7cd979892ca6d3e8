"""Episode quality filters before training (docs/design.md §9, paper Sec. IV-C).

An episode is dropped for packet loss above 3 %, a logger rate below 90 Hz (in vivo; the ex-vivo
logger logs at 60 Hz by design), truncated streams, missing phase labels, NaNs in a channel that
compensation reads, host/board time running backwards, or streams that stop before the labelled end
of the cut (an early end). `check_episode` returns every reason that
applies, not just the first.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from lapdrake.contract import ARMS
from lapdrake.corpus.align import CHANNEL_COLUMNS
from lapdrake.corpus.episode import Episode


@dataclasses.dataclass(frozen=True)
class QualityThresholds:
    """max_packet_loss: fraction of expected samples missing (from board-clock gaps).
    min_rate_hz: samples per second of `rate_channel` over its span.
    max_end_gap_s: a stream ending (or starting) this long before the last (after the first) camera
        frame is truncated; one compensation shift plus a few samples of slack.
    max_repeated_stamps: fraction of board stamps equal to the previous one above which the clock is
        stuck (a logger that stamps every sample anew never repeats one).
    """

    max_packet_loss: float = 0.03
    min_rate_hz: float = 90.0
    rate_channel: str = "imu"
    max_end_gap_s: float = 0.5
    max_repeated_stamps: float = 0.01


THRESHOLDS = {"invivo": QualityThresholds(), "exvivo": QualityThresholds(min_rate_hz=50.0)}


@dataclasses.dataclass(frozen=True)
class QualityReport:
    ok: bool
    reasons: tuple[str, ...] = ()

    def __str__(self) -> str:
        return "ok" if self.ok else "; ".join(self.reasons)


def packet_loss(board_time_s: np.ndarray) -> float:
    """Fraction of samples missing, from gaps in the board clock against its median step."""
    if len(board_time_s) < 3:
        return 0.0
    steps = np.diff(board_time_s)
    period = np.median(steps[steps > 0]) if np.any(steps > 0) else 0.0
    if period <= 0:
        return 0.0
    expected = int(round((board_time_s[-1] - board_time_s[0]) / period)) + 1
    return max(0.0, 1.0 - len(board_time_s) / expected)


def check_episode(episode: Episode, thresholds: QualityThresholds | None = None,
                  require_video: bool = False) -> QualityReport:
    """Every reason to drop the episode. require_video: drop an episode without its clip (the policy's
    image). Off by default: pairs exported without a video are refused per episode by training (no
    frames), and `lapdrake corpus check` shows the missing clip in its own column."""
    th = thresholds or THRESHOLDS.get(episode.generation, QualityThresholds())
    reasons = list(episode.issues)
    if require_video and episode.metadata.get("video_problem"):
        reasons.append(f"no video: {episode.metadata['video_problem']}")
    frames = np.asarray(episode.frame_times_s, float)
    if len(frames) == 0:
        reasons.append("truncated: no camera frames")
    elif not np.all(np.isfinite(frames)):
        reasons.append("NaN in camera frame times")
    elif np.any(np.diff(frames) <= 0):
        reasons.append("non-monotonic time: camera frame times")
    for arm in ARMS:
        for channel, samples in episode.loggers[arm].items():
            where = f"{arm} {channel}"
            if len(samples) < 2:
                reasons.append(f"truncated: {where} has {len(samples)} samples")
                continue
            host, board = np.asarray(samples.host_time_s), np.asarray(samples.board_time_s)
            values = np.asarray(samples.values)[:, CHANNEL_COLUMNS[channel]]
            if not (np.all(np.isfinite(host)) and np.all(np.isfinite(board)) and np.all(np.isfinite(values))):
                reasons.append(f"NaN in {where}")
                continue
            repeated = float(np.mean(np.diff(board) == 0))
            if repeated > th.max_repeated_stamps:
                reasons.append(f"stuck clock: {100 * repeated:.0f} % of the {where} board stamps repeat the "
                               "previous one")
                continue
            if channel == "tof" and np.any(values < 0):
                reasons.append(f"negative ToF range in {where} ({int(np.sum(values < 0))} samples)")
            if channel == "hall" and np.any((values < -0.05) | (values > 1.05)):
                reasons.append(f"jaw aperture outside 0…1 in {where}")
            if np.any(np.diff(host) < 0) or np.any(np.diff(board) < 0):
                reasons.append(f"non-monotonic time: {where}")
                continue
            loss = packet_loss(board)
            if loss > th.max_packet_loss:
                reasons.append(f"packet loss {100 * loss:.1f} % > {100 * th.max_packet_loss:.0f} % in {where}")
            if channel == th.rate_channel and host[-1] > host[0]:
                rate = (len(host) - 1) / (host[-1] - host[0])
                if rate < th.min_rate_hz:
                    reasons.append(f"rate {rate:.0f} Hz < {th.min_rate_hz:.0f} Hz in {where}")
            if len(frames) and np.all(np.isfinite(frames)):
                if host[-1] < frames[-1] - th.max_end_gap_s:
                    reasons.append(f"truncated: {where} ends {frames[-1] - host[-1]:.2f} s before the "
                                   "last camera frame")
                if host[0] > frames[0] + th.max_end_gap_s:
                    reasons.append(f"truncated: {where} starts {host[0] - frames[0]:.2f} s after the "
                                   "first camera frame")
    for arm in ARMS:
        shaft = episode.shaft_length_m(arm)
        if not (np.isfinite(shaft) and 0.05 <= shaft <= 1.0):
            reasons.append(f"{arm} shaft length {shaft} m outside [0.05, 1.0]")
    if episode.phase_boundaries_s is None:
        reasons.append("missing phase labels")
    else:
        starts = [samples.host_time_s[0] for arm in ARMS for samples in episode.loggers[arm].values()
                  if len(samples)] + ([frames[0]] if len(frames) else [])
        if starts and episode.phase_boundaries_s[0] < max(starts) - th.max_end_gap_s:
            reasons.append(f"labels outside the recording: the grasp approach starts "
                           f"{max(starts) - episode.phase_boundaries_s[0]:.2f} s before the streams do")
        ends = [samples.host_time_s[-1] for arm in ARMS for samples in episode.loggers[arm].values()
                if len(samples)] + ([frames[-1]] if len(frames) else [])
        end = min(ends) if ends else -np.inf
        if episode.phase_boundaries_s[-1] > end + th.max_end_gap_s:
            reasons.append(f"ends early: the streams stop {episode.phase_boundaries_s[-1] - end:.2f} s "
                           "before the labelled end of the cut")
    return QualityReport(ok=not reasons, reasons=tuple(reasons))
