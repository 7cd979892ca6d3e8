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
import re
import shutil
from pathlib import Path

import h5py
import numpy as np

from lapdrake.contract import ARMS, LoggerChannelSamples
from lapdrake.corpus.episode import (DEFAULT_SHAFT_LENGTH_M, CorpusError, Episode, boundaries_from_steps,
                                     equal_length_prefix, file_inside, steps_from_boundaries)
from lapdrake.atomic_files import write_text_atomically
from lapdrake.corpus.video import container_facts, write_mp4

GENERATION = "exvivo"
DATASETS = ("timestamp", "device_ms", "dist", "grip", "raw_quat", "rcm_quat_rel", "rcm_position")
REQUIRED = ("timestamp", "device_ms", "dist", "grip", "raw_quat")
INSTRUMENT_FOLDERS = {"left": "4_left_gripper", "right": "5_right_cutter"}
IMU_MOUNT_ROLL_RAD = np.pi
DEFAULT_FPS = 60.0
# The release lists the day's last three episodes as truncated in every stream (CORPORA.md).
RELEASE_TRUNCATED = ("164329", "164338", "164347")
STAMP = re.compile(r"(\d{8}_\d{6})")


def episode_stamp(host_time_s: float) -> str:
    """`yyyymmdd_hhmmss` (UTC) of an absolute host time: the name an episode's files share."""
    return datetime.datetime.fromtimestamp(float(host_time_s), datetime.timezone.utc).strftime("%Y%m%d_%H%M%S")


def is_exvivo_corpus(path: Path) -> bool:
    return path.is_dir() and (path / "MCU").is_dir()


def _instrument_folder(root: Path, arm: str) -> Path | None:
    found = sorted(p for p in (root / "MCU").glob(f"*_{arm}_*") if p.is_dir())
    return found[0] if found else None


def _read_labels(root: Path) -> dict:
    """stamp -> labels record from every labels/*.jsonl (a *final* file wins); lines that do not parse
    (a file cut mid-line) are skipped."""
    records = {}
    files = sorted((root / "labels").glob("*.jsonl"), key=lambda p: ("final" in p.name, p.name))
    for path in files:
        for line in path.read_text().splitlines():
            try:
                record = json.loads(line)
                stamp = STAMP.search(str(record["episode"])).group(1)
            except (ValueError, KeyError, TypeError, AttributeError):
                continue
            records[stamp] = record
    return records


def _read_logger(path: Path) -> tuple[dict, dict, list[str]]:
    what = f"{path.parent.name}/{path.name}"
    try:
        with h5py.File(path, "r") as f:
            missing = [n for n in REQUIRED if n not in f]
            if missing:
                raise CorpusError(f"{what} lacks datasets {missing} (truncated recording?)")
            rows = {n: f[n][()] for n in DATASETS if n in f}
            attrs = dict(f.attrs)
    except CorpusError:
        raise
    except (OSError, KeyError, ValueError) as e:
        raise CorpusError(f"unreadable {what} (truncated file?): {e}") from e
    rows, issues = equal_length_prefix(rows, what)
    return rows, attrs, issues


def _channels(rows: dict, shaft_length_m: float) -> dict:
    host, board = rows["timestamp"].astype(float), rows["device_ms"].astype(float) / 1000.0
    n = len(host)
    quat = rows["raw_quat"].reshape(n, -1)[:, :4].astype(float)[:, [3, 0, 1, 2]]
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
    try:
        with h5py.File(path, "r") as f:
            items = dict(f.attrs)
            items.update({k: f[k][()] for k in f if isinstance(f[k], h5py.Dataset)})
    except (OSError, KeyError, ValueError) as e:
        raise CorpusError(f"unreadable Blackmagic/{path.name} (truncated file?): {e}") from e
    for key, value in items.items():
        k = key.lower()
        if "start" in k and "start_s" not in facts:
            facts["start_s"] = _as_time(value)
        elif ("stop" in k or "end" in k) and "stop_s" not in facts:
            facts["stop_s"] = _as_time(value)
        elif ("fps" in k or "frame_rate" in k) and "fps" not in facts:
            facts["fps"] = float(np.asarray(value).reshape(-1)[0])
    return facts


class ExvivoCorpus:
    """A released ex-vivo corpus folder; episodes are read on demand, the labels once."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.labels = _read_labels(self.folder)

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
        issues = []
        loggers, extras, lengths, attrs_out = {}, {}, {}, {}
        for arm in ARMS:
            instrument = _instrument_folder(self.folder, arm)
            if instrument is None:
                raise CorpusError(f"no MCU/*_{arm}_* instrument folder")
            path = instrument / f"episode_{name}.h5"
            if not path.exists():
                raise CorpusError(f"no {arm} logger file {instrument.name}/{path.name}")
            rows, attrs, cut = _read_logger(path)
            issues += cut
            lengths[arm] = float(attrs.get("shaft_length_m", DEFAULT_SHAFT_LENGTH_M))
            loggers[arm] = _channels(rows, lengths[arm])
            extras[arm] = {k: rows[k] for k in ("rcm_quat_rel", "rcm_position") if k in rows}
            attrs_out[arm] = {k: (v.item() if hasattr(v, "item") else v) for k, v in attrs.items()
                              if isinstance(v, (str, int, float, np.generic))}

        video = file_inside(self.folder, self.clip_path(name, ".mp4"), issues)
        clip_h5 = self.clip_path(name, ".h5")
        record = self.labels.get(name)
        clip = _clip_facts(clip_h5) if clip_h5.exists() else {}
        vid = {}
        if video is not None:
            info, problem = container_facts(video)
            if info is None:
                issues.append(f"unreadable video: {problem}")
            else:
                vid = {"fps": info.fps or None, "frames": info.frame_count}
        fps = clip.get("fps") or (record or {}).get("fps") or vid.get("fps") or DEFAULT_FPS
        start = clip.get("start_s")
        if start is None and record and record.get("steps"):
            first = min(record["steps"], key=lambda s: s.get("f0", 0))  # t0 of a labelled frame f0
            start = float(first["t0"]) - float(first["f0"]) / fps
        if start is None:
            raise CorpusError(f"no clip start time (Blackmagic/{clip_h5.name} missing or without a start)")
        n_frames = (record or {}).get("frames") or vid.get("frames")
        if n_frames is None and clip.get("stop_s") is not None:
            n_frames = int(np.floor((clip["stop_s"] - start) * fps)) + 1
        if n_frames is None:
            raise CorpusError(f"cannot tell the number of frames of clip {name}")
        if vid.get("frames") and (record or {}).get("frames") and vid["frames"] < record["frames"]:
            issues.append(f"truncated: Blackmagic/{video.name} has {vid['frames']} of the labelled "
                          f"{record['frames']} frames")
            n_frames = vid["frames"]
        frame_times = start + np.arange(int(n_frames)) / float(fps)

        boundaries = None
        if record is None:
            issues.append("no labels line")
        else:
            boundaries, problems = boundaries_from_steps(record.get("steps"), GENERATION)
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
                      "repairs": [], "fps": float(fps), "board_facts": attrs_out,
                      "source": f"{self.folder}:{name}"},
            extras=extras, issues=tuple(issues))


def read_exvivo_episode(folder: str | Path, name: str) -> Episode:
    return ExvivoCorpus(folder).episode(name)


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
        with h5py.File(folder / f"episode_{name}.h5", "w") as f:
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
    with h5py.File(clips / f"episode_hyperdeck_{name}.h5", "w") as f:
        f.attrs["start_time"] = float(times[0]) if len(times) else 0.0
        f.attrs["stop_time"] = float(times[-1]) if len(times) else 0.0
        f.attrs["fps"] = fps
    video = clips / f"episode_hyperdeck_{name}.mp4"
    if video_frames is not None:
        write_mp4(video, video_frames, fps)
    elif episode.video_path is not None and Path(episode.video_path).exists() and \
            Path(episode.video_path).resolve() != video.resolve():
        shutil.copyfile(episode.video_path, video)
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
