"""lapdrake's own MCAP recordings as episodes: read (and written) like the released HDF5 layouts.

A recording of the live diagram (`lapdrake simulate --record`, or a hardware session through the same
`McapRecorder`) holds the raw logger streams as they arrived: one message per sample on
`/{arm}/logger/{imu,tof,hall}` with `log_time` = the host receive time and the board's own clock in
`board_time_s`; the endoscope frames on `/endoscope/image` stamped with their capture time; the pedal on
`/pedal`, one message per change. What no topic carries sits in the `lapdrake.episode` metadata record
(JSON strings): `generation`, `shaft_length_m` and `board_ids` per arm, `imu_mount_roll_rad`, and the
phase labels `phase_boundaries_s` when the recording has them (the scripted surgeon's plan); labels known
only at the end (the surgeon's phase keypresses on hardware) are the `lapdrake.phase_labels` record,
written at close, which then takes precedence.

`read_mcap_episode` returns the same `Episode` the HDF5 readers return, with the same quirk repair
(Hall saturation from the raw ADC) and the same truncation reporting, so `lapdrake replay run.mcap`
goes through the quality filter, the compensator and the export exactly as an episode folder does.
The video is the recording itself: `Episode.video_path` is the .mcap and `corpus.video.open_frames`
decodes its JPEG frames by index. A file whose writer was killed is read as far as its last complete
chunk (`recording.mcap_reader`) and reported as truncated.

Samples are read in file (arrival) order, not re-sorted by log time, so a non-monotonic host clock
reaches the quality filter as it happened.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from lapdrake.contract import ARMS, LOGGER_CHANNELS
from lapdrake.corpus.episode import CorpusError, Episode, check_phase_boundaries
from lapdrake.corpus.quirks import recover_hall_saturation
from lapdrake.recording import schemas

IMAGE_TOPIC = schemas.ENDOSCOPE_IMAGE_TOPIC
PEDAL_TOPIC = schemas.PEDAL_TOPIC
logger_topic = schemas.logger_topic


def is_mcap_recording(path: Path) -> bool:
    return Path(path).is_file() and Path(path).suffix == ".mcap"


def episode_metadata(episode_or_fields) -> dict[str, str]:
    """The `lapdrake.episode` metadata record (JSON-string values) for an Episode or a dict of its fields."""
    if isinstance(episode_or_fields, Episode):
        e = episode_or_fields
        fields = {"name": e.name, "generation": e.generation,
                  "shaft_length_m": {arm: e.shaft_length_m(arm) for arm in ARMS},
                  "imu_mount_roll_rad": e.imu_mount_roll_rad,
                  "board_ids": e.metadata.get("board_ids", {}),
                  "phase_boundaries_s": None if e.phase_boundaries_s is None else list(e.phase_boundaries_s)}
    else:
        fields = dict(episode_or_fields)
    return {key: json.dumps(value) for key, value in fields.items()}


def read_mcap_episode(path: str | Path) -> Episode:
    """Reads an MCAP recording into an Episode; raises CorpusError with the reason if it cannot."""
    from mcap.exceptions import McapError

    from lapdrake.recording.mcap_reader import (is_finished, iter_messages, logger_channel_samples,
                                                read_metadata, time_s)

    from lapdrake.corpus.checks import loads_bounded, regular_file

    path = Path(path)
    regular_file(path)
    issues = []
    try:
        finished = is_finished(path)
        records = read_metadata(path)
        meta_raw = records.get(schemas.EPISODE_METADATA)
        ended = records.get(schemas.EPISODE_END_METADATA)
        if meta_raw is None:
            raise CorpusError(f"no '{schemas.EPISODE_METADATA}' metadata record (not an episode recording)")
        meta = {key: loads_bounded(value, f"{path.name} metadata {key}") for key, value in meta_raw.items()}
        labels = records.get(schemas.PHASE_LABELS_METADATA)
        if labels is not None and "phase_boundaries_s" in labels:  # known at the end (keypresses)
            meta["phase_boundaries_s"] = loads_bounded(labels["phase_boundaries_s"], f"{path.name} phase labels")
        topics = {logger_topic(arm, ch): (arm, ch) for arm in ARMS for ch in LOGGER_CHANNELS}
        rows = {key: [] for key in topics.values()}
        frame_times, pedal_t, pedal_p = [], [], []
        for m in iter_messages(path, [*topics, IMAGE_TOPIC, PEDAL_TOPIC], log_time_order=False):
            if m.topic == IMAGE_TOPIC:
                frame_times.append(time_s(m.message))
            elif m.topic == PEDAL_TOPIC:
                pedal_t.append(time_s(m.message))
                pedal_p.append(bool(m.message["pressed"]))
            else:
                rows[topics[m.topic]].append(m.message)
        loggers = {arm: {ch: logger_channel_samples(rows[(arm, ch)], ch) for ch in LOGGER_CHANNELS}
                   for arm in ARMS}
    except CorpusError:
        raise
    except (McapError, OSError) as e:
        raise CorpusError(f"{path.name}: unreadable MCAP recording: {type(e).__name__}: "
                          f"{str(e).splitlines()[0][:160] if str(e) else ''}") from None
    except Exception as e:  # a flipped byte reaches zstd, lz4, json or a missing key: a damaged file
        raise CorpusError(f"{path.name}: damaged MCAP recording ({type(e).__name__}: "
                          f"{str(e).splitlines()[0][:160] if str(e) else ''})") from None
    if not finished:
        issues.append("truncated: the recording was not finished (writer killed?); read up to its last "
                      "complete chunk")
    elif ended is None:
        issues.append("truncated: the recording was stopped before its episode ended (no "
                      f"'{schemas.EPISODE_END_METADATA}' record: interrupted?)")

    repairs = []
    for arm in ARMS:
        loggers[arm]["hall"], repair = recover_hall_saturation(loggers[arm]["hall"])
        if repair:
            repairs.append(f"{arm}: {repair}")
    missing = [logger_topic(arm, ch) for arm in ARMS for ch in LOGGER_CHANNELS
               if len(loggers[arm][ch].host_time_s) == 0]
    if missing:
        cut = "" if finished else " (truncated: the file was not finished, cut or its writer killed)"
        raise CorpusError(f"{path.name}: missing logger channels: {', '.join(missing)}{cut}")
    shaft = meta.get("shaft_length_m") or {}
    try:
        shaft = {arm: float(v) for arm, v in dict(shaft).items()}
        mount = float(meta.get("imu_mount_roll_rad", 0.0))
        board_ids = dict(meta.get("board_ids") or {})
    except (TypeError, ValueError) as e:
        raise CorpusError(f"{path.name}: metadata '{schemas.EPISODE_METADATA}' has a value of the wrong type ({e})") from None
    return Episode(
        name=str(meta.get("name") or path.stem),
        generation=str(meta.get("generation", "invivo")),
        loggers=loggers,
        frame_times_s=np.asarray(frame_times, float),
        video_path=path if frame_times else None,
        pedal_times_s=np.asarray(pedal_t, float), pedal_pressed=np.asarray(pedal_p, bool),
        phase_boundaries_s=check_phase_boundaries(meta.get("phase_boundaries_s")),
        metadata={"shaft_length_m": shaft,
                  "imu_mount_roll_rad": mount,
                  "board_ids": board_ids,
                  "side_source": "recording topics",
                  "repairs": repairs,
                  "source": str(path)},
        issues=tuple(issues))


def write_mcap_episode(path: str | Path, episode: Episode, video_frames=None, jpeg_quality: int = 90) -> Path:
    """Writes an Episode as lapdrake records it live (raw logger topics, frames, pedal, metadata).

    video_frames: RGB frames, one per `episode.frame_times_s`; else the episode's own video is decoded.
    """
    from lapdrake.corpus.video import open_frames
    from lapdrake.recording.mcap_writer import McapWriter

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with McapWriter(path, metadata={schemas.EPISODE_METADATA: episode_metadata(episode)},
                    flush_period_s=None) as writer:
        for arm in ARMS:
            for channel, samples in episode.loggers[arm].items():
                writer.write_logger_samples(arm, channel, samples)
        if video_frames is None and episode.video_path is not None:
            video_frames = open_frames(episode.video_path)
        if video_frames is None and len(episode.frame_times_s):
            raise ValueError(f"{episode.name}: the recording needs the endoscope frames (the camera clock "
                             "is carried by the image messages) and the episode has no video")
        if video_frames is not None:
            for i, t in enumerate(episode.frame_times_s):
                rgb = video_frames[i] if not hasattr(video_frames, "frame") else video_frames.frame(i)
                if rgb is None:
                    break
                writer.write_image(IMAGE_TOPIC, rgb, float(t), jpeg_quality=jpeg_quality)
        for t, pressed in zip(episode.pedal_times_s, episode.pedal_pressed):
            writer.write_pedal(bool(pressed), float(t))
        writer.write_metadata(schemas.EPISODE_END_METADATA, {"ended_by": "duration", "sim_s": episode.duration_s})
    return path
