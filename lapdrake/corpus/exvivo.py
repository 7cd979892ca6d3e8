"""The released ex-vivo corpus (CORPORA.md), read exactly as published and written the same way.

One recording day; every file of an episode shares the suffix `<yyyymmdd_hhmmss>` (the episode's name):

    exvivo/
      MCU/4_left_gripper/episode_<ts>.h5      logger on the left grasper (60 Hz rows)
      MCU/5_right_cutter/episode_<ts>.h5      logger on the right cutting instrument
      Blackmagic/episode_hyperdeck_<ts>.mp4   endoscope video, 4K at 60 fps (the policy's image)
      Blackmagic/episode_hyperdeck_<ts>.h5    the recorder's start/stop times for the clip
      Camera/, Realsense/, NI6009/            webcam, RGB-D bag, forces: not used by the policy
      labels/<yymmdd>_step_labels_final.jsonl one line per episode: episode, frames, fps,
                                              steps [{step, f0, f1, t0, t1}]

Logger file rows: `timestamp` (host time), `device_ms` (board clock), `dist` (insertion depth, mm, the
firmware's mapping), `grip` (0 closed … 100 open), `raw_quat` (x y z w), `rcm_quat_rel`, `rcm_position`.
The instrument folder's name says the side (`*_left_*`, `*_right_*`).

How the contract's channels are formed, and what is assumed where the description leaves a detail open:
- every row fills all three channels at the row's host time (the USB logger logs one line per 60 Hz
  tick): imu = raw_quat reordered to w x y z, gyro and accel NaN (not logged); tof = range ℓ − dist
  (the contract carries the ToF range; compensation forms depth ℓ − range again, so ℓ cancels and the
  file's depth is kept exactly); hall = grip / 100, raw ADC NaN (not logged).
- ℓ is the `shaft_length_m` file attribute when present, else contract's default board-to-tip length.
- frame i of the clip was captured at the Blackmagic file's start time + i / fps. The start is read
  from an attribute or dataset whose name contains "start" (seconds since the epoch, or an ISO 8601
  string); fps from that file, the labels line, or the video, in that order, else 60; the frame count
  from the labels line, the video, or (stop − start) · fps.
- the labels line of an episode is the one whose `episode` field contains its `<yyyymmdd_hhmmss>`.

Known issues handled: the IMU is mounted backwards (its body frame 180° about the shaft relative to the
in-vivo logger: Episode.imu_mount_roll_rad = π, the quaternion left as recorded); the day's last three
episodes are truncated in every stream (detected as any truncation: unequal dataset lengths or streams
ending before the clip, and also named when they are the release's listed ones); missing labels;
unreadable files raise CorpusError naming the file.
"""

from __future__ import annotations

import datetime
import json
import os
import re
import shutil
from pathlib import Path

import h5py
import numpy as np

from lapdrake.contract import ARMS, LoggerChannelSamples
from lapdrake.corpus import checks
from lapdrake.corpus.episode import (DEFAULT_SHAFT_LENGTH_M, CorpusError, Episode, ReadOptions,
                                     boundaries_from_steps, steps_from_boundaries)
from lapdrake.corpus.quirks import apply_shaft_axis, axis_label, check_shaft_axis
from lapdrake.atomic_files import replacing, write_text_atomically
from lapdrake.corpus.video import checked_video, write_mp4

GENERATION = "exvivo"
DATASETS = ("timestamp", "device_ms", "dist", "grip", "raw_quat", "rcm_quat_rel", "rcm_position")
REQUIRED = ("timestamp", "device_ms", "dist", "grip", "raw_quat")
INSTRUMENT_FOLDERS = {"left": "4_left_gripper", "right": "5_right_cutter"}
IMU_MOUNT_ROLL_RAD = np.pi
DEFAULT_FPS = 60.0
# The release lists the day's last three episodes as truncated in every stream (CORPORA.md).
RELEASE_TRUNCATED = ("164329", "164338", "164347")
STAMP = re.compile(r"(\d{8}_\d{6})")
MAX_CLIP_FRAMES = 216_000


def episode_stamp(host_time_s: float) -> str:
    """`yyyymmdd_hhmmss` (UTC) of an absolute host time: the name an episode's files share."""
    return datetime.datetime.fromtimestamp(float(host_time_s), datetime.timezone.utc).strftime("%Y%m%d_%H%M%S")


def is_exvivo_corpus(path: Path) -> bool:
    return path.is_dir() and (path / "MCU").is_dir()


def _instrument_folder(root: Path, arm: str) -> Path | None:
    found = sorted(p for p in (root / "MCU").glob(f"*_{arm}_*") if p.is_dir())
    return found[0] if found else None


def _read_labels(root: Path) -> tuple[dict, dict]:
    """stamp -> labels record from every labels/*.jsonl (a *final* file wins), and stamp -> problem for
    the episodes whose labels cannot be trusted: two different lines for one episode in files of the
    same rank (which one the annotators meant is unknown, so neither is used). Lines that do not parse
    (a file cut mid-line) are skipped; each file is bounded and read only when it is a regular file
    (a file that is not is reported for every episode, under the key "*")."""
    records, conflicts, rank = {}, {}, {}
    files = sorted((root / "labels").glob("*.jsonl"), key=lambda p: ("final" in p.name, p.name))
    for path in files:
        try:
            text = checks.read_text_bounded(path, checks.MAX_JSONL_BYTES, f"labels/{path.name}")
        except CorpusError as e:
            conflicts.setdefault("*", str(e))
            continue
        file_rank = "final" in path.name
        for number, line in enumerate(text.splitlines(), 1):
            if not line.strip():
                continue
            try:
                record = checks.loads_bounded(line, f"labels/{path.name} line {number}")
                stamp = STAMP.search(str(record["episode"])).group(1)
            except (CorpusError, KeyError, TypeError, AttributeError):
                continue
            if not isinstance(record, dict):
                continue
            if stamp in records and rank[stamp] == file_rank and records[stamp] != record:
                conflicts[stamp] = (f"labels/{path.name} line {number} conflicts with an earlier line for "
                                    f"episode {stamp}; neither is used")
            records[stamp], rank[stamp] = record, file_rank
    return records, conflicts


def _read_logger(path: Path) -> tuple[dict, dict, list[str]]:
    what = f"{path.parent.name}/{path.name}"
    try:
        with checks.open_h5(path, what) as f:
            missing = [n for n in REQUIRED if n not in f]
            if missing:
                raise CorpusError(f"{what} lacks datasets {missing} (truncated recording?)")
            rows = checks.read_logger_rows(f, [n for n in DATASETS if n in f], what)
            attrs = dict(f.attrs)
    except CorpusError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise CorpusError(f"unreadable {what} (truncated file?): {e}") from e
    rows, issues = checks.equal_length_prefix(rows, what)
    issues += checks.logger_row_problems(rows, what)
    return rows, attrs, issues


def _channels(rows: dict, shaft_length_m: float, axis: dict | None = None) -> dict:
    host, board = rows["timestamp"].astype(float), rows["device_ms"].astype(float) / 1000.0
    n = len(host)
    quat = rows["raw_quat"].reshape(n, -1)[:, :4].astype(float)[:, [3, 0, 1, 2]]
    if axis is not None:
        quat = apply_shaft_axis(quat, axis)
    nan = np.full((n, 1), np.nan)
    return {
        "imu": LoggerChannelSamples(host, board, np.column_stack([quat, np.full((n, 6), np.nan)])),
        "tof": LoggerChannelSamples(host, board, shaft_length_m - rows["dist"].astype(float)[:, None] / 1000.0),
        "hall": LoggerChannelSamples(host, board, np.column_stack([rows["grip"].astype(float) / 100.0, nan])),
    }


def _as_time(value) -> float | None:
    value = np.asarray(value).reshape(-1)[0] if np.size(value) else None
    if value is None:
        return None
    if isinstance(value, (bytes, np.bytes_)):
        value = value.decode()
    if isinstance(value, str):
        try:
            stamp = datetime.datetime.fromisoformat(value)
        except ValueError:
            return None
        if stamp.tzinfo is None:
            stamp = stamp.replace(tzinfo=datetime.timezone.utc)
        return stamp.timestamp()
    return float(value)


def _clip_facts(path: Path) -> dict:
    """start_s, stop_s, fps from the recorder's clip file, wherever its names put them."""
    facts = {}
    what = f"Blackmagic/{path.name}"
    try:
        with checks.open_h5(path, what) as f:
            items = dict(f.attrs)
            for k in f:
                if isinstance(f[k], h5py.Dataset):
                    problem = checks.claimed_size_problem(f[k], f"{what}:{k}")
                    if problem:
                        raise CorpusError(problem)
                    items[k] = f[k][()]
    except CorpusError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise CorpusError(f"unreadable {what} (truncated file?): {e}") from e
    for key, value in items.items():
        k = key.lower()
        try:
            if "start" in k and "start_s" not in facts:
                facts["start_s"] = _as_time(value)
            elif ("stop" in k or "end" in k) and "stop_s" not in facts:
                facts["stop_s"] = _as_time(value)
            elif ("fps" in k or "frame_rate" in k) and "fps" not in facts:
                facts["fps"] = float(np.asarray(value).reshape(-1)[0])
        except (TypeError, ValueError, IndexError) as e:
            raise CorpusError(f"{what}: {key} = {value!r} is not a time or rate ({e})"[:200]) from None
    for key in ("start_s", "stop_s", "fps"):
        if facts.get(key) is not None and not np.isfinite(facts[key]):
            raise CorpusError(f"{what}: {key} is not finite")
    for key in ("start_s", "stop_s"):
        if facts.get(key) is not None and abs(facts[key]) > checks.MAX_TIME_S:
            raise CorpusError(f"{what}: {key} {facts[key]:.3g} is not a time in seconds "
                              f"(beyond ±{checks.MAX_TIME_S:.0e} s)")
    if facts.get("fps") is not None and not 1.0 <= facts["fps"] <= 1000.0:
        raise CorpusError(f"{what}: fps {facts['fps']} outside 1…1000")
    return facts


class ExvivoCorpus:
    """A released ex-vivo corpus folder; episodes are read on demand, the labels once."""

    def __init__(self, folder: str | Path, options: ReadOptions = ReadOptions()):
        self.folder = Path(folder)
        self.options = options
        self.labels, self.label_conflicts = _read_labels(self.folder)

    @property
    def episode_names(self) -> list[str]:
        stamps = set()
        for arm in ARMS:
            instrument = _instrument_folder(self.folder, arm)
            if instrument is not None:
                stamps |= {m.group(1) for p in instrument.glob("episode_*.h5") if (m := STAMP.search(p.name))}
        stamps |= {m.group(1) for p in (self.folder / "Blackmagic").glob("episode_hyperdeck_*")
                   if (m := STAMP.search(p.name))}
        return sorted(stamps)

    def clip_path(self, name: str, suffix: str) -> Path:
        return self.folder / "Blackmagic" / f"episode_hyperdeck_{name}{suffix}"

    def episode(self, name: str) -> Episode:
        issues, repairs = [], []
        loggers, extras, lengths, attrs_out, axes = {}, {}, {}, {}, {}
        for arm in ARMS:
            instrument = _instrument_folder(self.folder, arm)
            if instrument is None:
                raise CorpusError(f"no MCU/*_{arm}_* instrument folder")
            path = instrument / f"episode_{name}.h5"
            if not path.exists():
                raise CorpusError(f"no {arm} logger file {instrument.name}/{path.name}")
            rows, attrs, cut = _read_logger(path)
            issues += cut
            try:
                lengths[arm] = checks.number(_scalar(attrs.get("shaft_length_m", DEFAULT_SHAFT_LENGTH_M)),
                                             f"{instrument.name}/{path.name} attribute shaft_length_m")
            except CorpusError as e:
                issues.append(str(e))
                lengths[arm] = DEFAULT_SHAFT_LENGTH_M
            q_wxyz = rows["raw_quat"].reshape(len(rows["raw_quat"]), -1)[:, :4].astype(float)[:, [3, 0, 1, 2]]
            axes[arm] = axis = check_shaft_axis(q_wxyz, rows.get("rcm_position", np.zeros((0, 3))),
                                                self.options.imu_shaft_axis)
            if axis["correction_wxyz"] is not None:
                repairs.append(f"{arm}: IMU shaft axis {axis_label(axis)} ({axis['status']}; "
                               f"{axis['angle_deg']:.0f}° from the assumed +z)")
            elif axis["status"].startswith("inconsistent"):
                issues.append(f"{arm}: IMU shaft axis from rcm_position inconsistent (rows spread "
                              f"{axis['spread_deg']:.0f}° about their mean); attitude read as +z, unverified")
            loggers[arm] = _channels(rows, lengths[arm], axis)
            extras[arm] = {k: rows[k] for k in ("rcm_quat_rel", "rcm_position") if k in rows}
            attrs_out[arm] = {k: (v.item() if hasattr(v, "item") else v) for k, v in attrs.items()
                              if isinstance(v, (str, int, float, np.generic))}

        video = checks.file_inside(self.folder, self.clip_path(name, ".mp4"), issues, self.options.follow_links)
        clip_h5 = self.clip_path(name, ".h5")
        record = self.labels.get(name)
        conflict = self.label_conflicts.get(name) or self.label_conflicts.get("*")
        if conflict:
            issues.append(f"labels: {conflict}")
            record = None if name in self.label_conflicts else record
        record = record if isinstance(record, dict) else None
        shown = f"Blackmagic/{self.clip_path(name, '.mp4').name}"
        video, info, video_problem = checked_video(video, shown, issues, absent=f"clip {shown}")
        vid = {} if info is None else {"fps": info.fps or None, "frames": info.frame_count}
        clip = _clip_facts(clip_h5) if (clip_h5.exists() or clip_h5.is_symlink()) else {}
        labelled = {}
        for key in ("fps", "frames"):
            if record and record.get(key) is not None:
                try:
                    labelled[key] = checks.number(record[key], f"labels line of {name}: {key}")
                except CorpusError as e:
                    issues.append(f"labels: {e}")
        if labelled.get("frames") is not None and (labelled["frames"] < 0 or labelled["frames"] != int(labelled["frames"])):
            issues.append(f"labels: labels line of {name}: frames {labelled['frames']} is not a frame count")
            labelled.pop("frames")
        if labelled.get("fps") is not None and not 1.0 <= labelled["fps"] <= 1000.0:
            issues.append(f"labels: labels line of {name}: fps {labelled['fps']} outside 1…1000")
            labelled.pop("fps")
        fps = clip.get("fps") or labelled.get("fps") or vid.get("fps") or DEFAULT_FPS
        start = clip.get("start_s")
        steps = record.get("steps") if record else None
        if start is None and steps and isinstance(steps, list):
            try:
                first = min(steps, key=lambda s: checks.number(s.get("f0", 0), "f0"))  # t0 of a labelled frame f0
                start = checks.number(first["t0"], "t0") - checks.number(first["f0"], "f0") / fps
            except (CorpusError, KeyError, TypeError, AttributeError):
                start = None
        if start is None:
            raise CorpusError(f"no clip start time (Blackmagic/{clip_h5.name} missing or without a start)")
        n_frames = labelled.get("frames") or vid.get("frames")
        if n_frames is None and clip.get("stop_s") is not None:
            n_frames = int(np.floor((clip["stop_s"] - start) * fps)) + 1
        if n_frames is None:
            raise CorpusError(f"cannot tell the number of frames of clip {name}")
        if n_frames < 1:
            raise CorpusError(f"clip {name}: {n_frames:g} frames (its stop is not after its start); not read")
        if n_frames > MAX_CLIP_FRAMES:
            raise CorpusError(f"clip {name}: {n_frames:g} frames claimed (more than {MAX_CLIP_FRAMES}, an hour at "
                              "60 fps); not read")
        if vid.get("frames") and labelled.get("frames") and vid["frames"] < labelled["frames"]:
            issues.append(f"truncated: Blackmagic/{video.name} has {vid['frames']} of the labelled "
                          f"{labelled['frames']:g} frames")
            n_frames = vid["frames"]
        frame_times = start + np.arange(int(n_frames)) / float(fps)

        boundaries = None
        if record is None:
            if not conflict:
                issues.append("no labels line")
        else:
            # Times against the streams are the quality filter's (labels outside the recording, ends early).
            problems = checks.segment_problems(steps if steps is not None else [], f"labels line of {name}",
                                               int(n_frames))
            if problems:
                issues.append("labels: " + "; ".join(problems))
            else:
                boundaries, problems = boundaries_from_steps(steps, GENERATION)
                if boundaries is None:
                    issues.append("labels: " + "; ".join(problems))
        if name[-6:] in RELEASE_TRUNCATED:
            issues.append(f"truncated: episode {name} is listed as truncated in every stream by the release")
        return Episode(
            name=name, generation=GENERATION, loggers=loggers, frame_times_s=frame_times,
            video_path=video, phase_boundaries_s=boundaries,
            metadata={"shaft_length_m": lengths, "imu_mount_roll_rad": IMU_MOUNT_ROLL_RAD,
                      "board_ids": {arm: str(attrs_out[arm].get("board_name", INSTRUMENT_FOLDERS[arm]))
                                    for arm in ARMS},
                      "side_source": "instrument folder", "sides_session": None, "sides_jaw": None,
                      "repairs": repairs, "imu_shaft_axis": axes, "video_problem": video_problem,
                      "fps": float(fps), "board_facts": attrs_out,
                      "source": f"{self.folder}:{name}"},
            extras=extras, issues=tuple(issues))


def _scalar(value):
    return value.item() if hasattr(value, "item") and np.size(value) == 1 else value


def read_exvivo_episode(folder: str | Path, name: str, options: ReadOptions = ReadOptions()) -> Episode:
    return ExvivoCorpus(folder, options).episode(name)


# ----------------------------------------------------------------------------------------------------
# Writing (synthetic corpora of `lapdrake demos` and test fixtures).


def write_exvivo_episode(root: str | Path, episode: Episode, video_frames=None) -> str:
    """Writes one Episode into a released ex-vivo corpus folder (created if needed); returns its name.

    The episode's channels must share 60 Hz rows (each arm's channels on the same host times), and its
    frame times must be uniform (start + i / fps). The files are named after the episode's start time
    (`episode_stamp`), and its labels line replaces any earlier line of the same episode.
    video_frames: RGB frames for the clip; else episode.video_path is copied when it exists.
    """
    name, record = write_exvivo_episode_files(root, episode, video_frames)
    upsert_labels(root, name, record)
    return name


def write_exvivo_episode_files(root: str | Path, episode: Episode, video_frames=None) -> tuple[str, dict]:
    """write_exvivo_episode less the labels line: the episode's own files (logger HDF5 per instrument,
    clip and its HDF5); returns its name and the labels record for `upsert_labels`.

    The labels file is the one file a corpus's episodes share, so writers running in parallel write their
    episodes' files with this and leave the labels to one process (lapdrake.demos does it in the driver).
    """
    root = Path(root)
    name = episode.name if STAMP.fullmatch(episode.name) else episode_stamp(episode.start_time_s)
    times = np.asarray(episode.frame_times_s, float)
    fps = float(episode.metadata.get("fps") or (1.0 / np.median(np.diff(times)) if len(times) > 1 else DEFAULT_FPS))
    for arm in ARMS:
        ch = episode.loggers[arm]
        host = np.asarray(ch["imu"].host_time_s, float)
        if not all(np.array_equal(ch[c].host_time_s, host) for c in ("tof", "hall")):
            raise ValueError(f"{episode.name}: ex-vivo channels of the {arm} arm must share host times")
        n = len(host)
        extra = episode.extras.get(arm, {})
        folder = root / "MCU" / INSTRUMENT_FOLDERS[arm]
        folder.mkdir(parents=True, exist_ok=True)
        # Each file under a temporary name, renamed when whole (atomic_files.replacing): an interrupted
        # writer leaves no half file; the episode counts as written once its labels line is in.
        with replacing(folder / f"episode_{name}.h5") as tmp, h5py.File(tmp, "w") as f:
            f["timestamp"] = host
            f["device_ms"] = np.asarray(ch["imu"].board_time_s, float) * 1000.0
            f["dist"] = (episode.shaft_length_m(arm) - ch["tof"].values[:, 0]) * 1000.0
            f["grip"] = ch["hall"].values[:, 0] * 100.0
            f["raw_quat"] = ch["imu"].values[:, [1, 2, 3, 0]]
            f["rcm_quat_rel"] = extra.get("rcm_quat_rel", np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)))
            f["rcm_position"] = extra.get("rcm_position", np.zeros((n, 3)))
            f.attrs["board_name"] = str(episode.metadata.get("board_ids", {}).get(arm, INSTRUMENT_FOLDERS[arm]))
            f.attrs["serial_port"] = f"/dev/ttyACM{ARMS.index(arm)}"
            f.attrs["record_rate_hz"] = 60.0
            f.attrs["shaft_length_m"] = episode.shaft_length_m(arm)
            if n:
                f.attrs["start_time"], f.attrs["end_time"] = float(host[0]), float(host[-1])
    clips = root / "Blackmagic"
    clips.mkdir(parents=True, exist_ok=True)
    with replacing(clips / f"episode_hyperdeck_{name}.h5") as tmp, h5py.File(tmp, "w") as f:
        f.attrs["start_time"] = float(times[0]) if len(times) else 0.0
        f.attrs["stop_time"] = float(times[-1]) if len(times) else 0.0
        f.attrs["fps"] = fps
    video = clips / f"episode_hyperdeck_{name}.mp4"
    if video_frames is not None:
        tmp = video.with_name(f".{video.stem}.{os.getpid()}.partial{video.suffix}")
        try:
            if write_mp4(tmp, video_frames, fps):  # no frames: no clip
                os.replace(tmp, video)
        finally:
            tmp.unlink(missing_ok=True)
    elif episode.video_path is not None and Path(episode.video_path).exists() and \
            Path(episode.video_path).resolve() != video.resolve():
        with replacing(video) as tmp:
            shutil.copyfile(episode.video_path, tmp)
    record = {"episode": f"episode_{name}", "frames": len(times), "fps": fps, "steps": []}
    if episode.phase_boundaries_s is not None:
        record["steps"] = steps_from_boundaries(episode.phase_boundaries_s, times, GENERATION)
    return name, record


def upsert_labels(root: str | Path, name: str, record: dict):
    """Replaces the labels line of episode `name` by `record` (none when it has no steps). Read, modify
    and rename: one writer at a time per corpus folder."""
    root = Path(root)
    labels = root / "labels"
    labels.mkdir(parents=True, exist_ok=True)
    existing = sorted(labels.glob("*_step_labels_final.jsonl"))
    path = existing[0] if existing else labels / f"{name[2:8]}_step_labels_final.jsonl"
    lines = [line for line in (path.read_text().splitlines() if path.exists() else [])
             if name not in line]
    if record["steps"]:
        lines.append(json.dumps(record))
    write_text_atomically(path, "".join(line + "\n" for line in lines))  # a stopped writer never leaves a line cut


def write_exvivo_session(root: str | Path, episodes: list[Episode], video_frames: dict | None = None) -> Path:
    """Writes several Episodes into one ex-vivo corpus folder (write_exvivo_episode each); returns it.
    video_frames: episode name -> RGB frames."""
    for episode in episodes:
        write_exvivo_episode(root, episode, (video_frames or {}).get(episode.name))
    return Path(root)
