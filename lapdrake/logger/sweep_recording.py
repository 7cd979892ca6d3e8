"""A swept-sine identification session as an MCAP recording, and identification from one.

So that a lab can identify its own loggers (`lapdrake identify --from-log SWEEP.mcap`), a session is
recorded with what it would have on the bench: the robot's ground truth and the logger exactly as it
arrived.

- `lapdrake.sweep` metadata record (JSON strings): `generation`, `arm`, `shaft_length_m`,
  `imu_mount_roll_rad`, the measurement `segments` ([frequency_hz, t_start_s, t_end_s], steady whole
  cycles), `calibration_max_hz` (segments up to it calibrate the ToF depth), `free_motion_s`
  ([t0, t1], the free-motion window for the endoscope) and `truth_source`.
- `/{arm}/instrument_state` (lapdrake.InstrumentState): the instrument's true trocar coordinates and
  jaw, from the robot's joint state (200 Hz in lapdrake's protocol).
- `/{arm}/logger/{imu,tof,hall}`: the raw samples, log time = host receive time, with the board clock.
- `/endoscope/image` (optional): the endoscope frames of the free-motion window (lossless PNG),
  stamped at their host capture time; the endoscope latency is measured from them.

`identify_recording` reads such a file and goes through the same `identify_samples` as the live
protocol, so a recording of a simulated session reproduces the live numbers.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lapdrake.contract import LOGGER_CHANNELS
from lapdrake.logger.protocol import Segment
from lapdrake.recording import schemas

IMAGE_TOPIC = schemas.ENDOSCOPE_IMAGE_TOPIC
_STATE_FIELDS = ("roll", "depression", "heading", "depth", "jaw")


class SweepRecordingError(Exception):
    """A recording that cannot be identified from; the message says what is missing."""


def state_topic(arm: str) -> str:
    return f"/{arm}/instrument_state"


def write_sweep_recording(path, *, generation: str, arm: str, shaft_length_m: float, imu_mount_roll_rad: float,
                          t, coords, jaw, raw: dict, segments, calibration_max_hz: float, free_motion_s,
                          truth_source: str, frames=None) -> Path:
    """Writes a session; frames: optional (stamps, float images (n, H, W) about 0..1) of the free motion."""
    from lapdrake.recording.mcap_writer import McapWriter, foxglove_time

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {"generation": generation, "arm": arm, "shaft_length_m": float(shaft_length_m),
            "imu_mount_roll_rad": float(imu_mount_roll_rad),
            "segments": [[s.frequency_hz, s.t_start_s, s.t_end_s] for s in segments],
            "calibration_max_hz": float(calibration_max_hz),
            "free_motion_s": [float(x) for x in free_motion_s], "truth_source": truth_source}
    with McapWriter(path, flush_period_s=None,
                    metadata={schemas.SWEEP_METADATA: {k: json.dumps(v) for k, v in meta.items()}}) as w:
        state = np.column_stack([np.asarray(coords, float), np.asarray(jaw, float)])
        for ti, row in zip(np.asarray(t, float), state):
            w.write(state_topic(arm), schemas.INSTRUMENT_STATE,
                    dict({"timestamp": foxglove_time(ti), "arm": arm},
                         **{name: float(x) for name, x in zip(_STATE_FIELDS, row)}), float(ti))
        for channel, samples in raw.items():
            w.write_logger_samples(arm, channel, samples)
        if frames is not None:
            for stamp, image in zip(*frames):
                gray = np.clip(np.rint(255.0 * np.asarray(image, float)), 0, 255).astype(np.uint8)
                w.write_image(IMAGE_TOPIC, np.repeat(gray[:, :, None], 3, axis=2), float(stamp),
                              image_format="png")
    return path


def identify_recording(path):
    """Identifies every channel (and the endoscope, when the recording has frames) from a session file."""
    from mcap.exceptions import McapError

    from lapdrake.logger.endoscope import frame_difference_energy
    from lapdrake.logger.identification import identify_samples
    from lapdrake.recording.mcap_reader import (decode_image, is_finished, iter_messages, logger_channel_samples,
                                                read_metadata, time_s)

    import os
    import stat

    path = Path(path)
    try:  # only a regular file is opened (a FIFO would block); the check corpus.checks.regular_file makes
        if not stat.S_ISREG(os.stat(path).st_mode):
            raise SweepRecordingError(f"{path} is not a regular file; not read")
    except OSError as e:
        raise SweepRecordingError(f"{path}: cannot be read ({e.strerror or e})") from None
    if not is_finished(path):
        # The recovery read would identify from the part before the cut, a different answer with no word.
        raise SweepRecordingError(f"{path}: truncated: the file was not finished (cut, or its writer was "
                                  "killed); identification needs the whole session")
    try:
        raw_meta = read_metadata(path).get(schemas.SWEEP_METADATA)
        if raw_meta is None:
            raise SweepRecordingError(f"{path}: no '{schemas.SWEEP_METADATA}' metadata record (not a swept-sine "
                                      "session recording)")
        meta = {k: json.loads(v) for k, v in raw_meta.items()}
        arm = meta["arm"]
        logger_topics = {schemas.logger_topic(arm, ch): ch for ch in LOGGER_CHANNELS}
        truth, rows, stamps, images = [], {ch: [] for ch in LOGGER_CHANNELS}, [], []
        for m in iter_messages(path, [state_topic(arm), *logger_topics, IMAGE_TOPIC], log_time_order=False):
            if m.topic == state_topic(arm):
                truth.append([time_s(m.message)] + [float(m.message[name]) for name in _STATE_FIELDS])
            elif m.topic == IMAGE_TOPIC:
                stamps.append(time_s(m.message))
                images.append(decode_image(m.message)[:, :, 0].astype(np.float32) / 255.0)
            else:
                rows[logger_topics[m.topic]].append(m.message)
        if len(truth) < 2:
            raise SweepRecordingError(f"{path}: no ground truth on {state_topic(arm)}")
        missing = [topic for topic, ch in logger_topics.items() if not rows[ch]]
        if missing:
            raise SweepRecordingError(f"{path}: missing logger channels {', '.join(missing)}")
        truth = np.asarray(truth, float)
        raw = {ch: logger_channel_samples(messages, ch) for ch, messages in rows.items()}
        segments = [Segment(float(f), float(t0), float(t1)) for f, t0, t1 in meta["segments"]]
        generation, shaft, mount = str(meta["generation"]), float(meta["shaft_length_m"]), float(meta["imu_mount_roll_rad"])
        calibration_max_hz, (free0, free1) = float(meta["calibration_max_hz"]), meta["free_motion_s"]
    except SweepRecordingError:
        raise
    except (McapError, OSError) as e:
        raise SweepRecordingError(f"{path}: not a readable MCAP file ({_first_line(e)})") from None
    except Exception as e:  # a flipped byte reaches zstd, lz4, json or a missing key: all mean a damaged file
        raise SweepRecordingError(f"{path}: damaged recording ({type(e).__name__}: {_first_line(e)})") from None
    if not segments:
        raise SweepRecordingError(f"{path}: the sweep metadata lists no segments")
    problems = [f"{name} {what}" for name, what in (
        ("ground truth", _time_problem(truth[:, 0])),
        *((f"logger {ch}", _time_problem(samples.host_time_s)) for ch, samples in raw.items())) if what]
    if problems:
        raise SweepRecordingError(f"{path}: " + "; ".join(problems))
    if truth[-1, 0] < segments[-1].t_end_s:
        raise SweepRecordingError(f"{path}: truncated: ground truth ends at {truth[-1, 0]:.1f} s, before the "
                                  f"last segment ({segments[-1].t_end_s:.1f} s)")
    endoscope = None
    if len(images) > 2:
        motion_t, energy = frame_difference_energy(np.stack(images), np.asarray(stamps))
        free = (motion_t > free0) & (motion_t < free1)
        endoscope = (motion_t[free], energy[free], None)
    try:
        return identify_samples(
            generation, shaft, mount, truth[:, 0], truth[:, 1:5],
            truth[:, 5], raw, segments, [s for s in segments if s.frequency_hz <= calibration_max_hz],
            f"recording ({meta.get('truth_source', 'unknown')})", endoscope)
    except (ZeroDivisionError, FloatingPointError, np.linalg.LinAlgError) as e:  # a fit on nothing
        raise SweepRecordingError(f"{path}: cannot identify from it: the recorded channels do not follow the "
                                  f"sweep (no motion in a segment?): {type(e).__name__}: {_first_line(e)}") from None


def _first_line(error: Exception) -> str:
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    return (lines[0] if lines else type(error).__name__)[:160]


def _time_problem(t) -> str | None:
    """Times of a sweep must be finite and never step back (a recording's stamps in arrival order)."""
    t = np.asarray(t, float)
    if not np.all(np.isfinite(t)):
        return "has times that are not finite"
    if np.any(np.diff(t) < 0):
        return f"time steps back {int(np.sum(np.diff(t) < 0))} times"
    return None
