"""The released ex-vivo corpus layout: one folder per session day. Read and written exactly as below.

    <session>/
      grasper.h5, cutter.h5   one per instrument board, 60 Hz rows over the whole session;
                              attrs: side ("left" | "right"), board_id, shaft_length_m,
                                     grip_adc_open, grip_adc_closed (Hall ADC at open / closed jaw)
          timestamp     (N,) float64  host receive time, s
          device_ms     (N,) float64  board clock, ms
          dist          (N,) float64  ToF range board → trocar after the firmware EMA (α = 0.1), mm
          grip          (N,) int32    raw Hall ADC count
          raw_quat      (N, 4)        IMU attitude quaternion w, x, y, z of the board (gravity-referenced;
                                      the board is mounted rotated 180° about the shaft)
          rcm_quat_rel  (N, 4)        attitude relative to the one at trocar registration (not used)
          rcm_position  (N, 3)        logger software's tip position about the trocar, m (not used)
      clips.jsonl     one line per episode: {"episode", "video", "start_s", "fps", "n_frames"};
                      endoscope frame i of the clip was captured at host time start_s + i / fps
      phases.jsonl    one line per episode: {"episode", "phases": contract.PHASES, "boundaries_s": [5]}
      video/<episode>.mp4

An episode is the clip's time window (plus a margin for the latency shifts) cut from the board files.
Every row fills all three logger channels (imu: raw_quat, gyro and accel NaN as they were not logged;
tof: dist / 1000; hall: aperture from grip through the attrs' calibration, raw_adc = grip), so the
channels share host times. No pedal in this corpus. Quirks: the 180° IMU mount (Episode metadata
imu_mount_roll_rad = π; the quaternion is left as recorded), truncated last episodes (a board file
that ends inside the clip, or datasets of unequal length: Episode.issues), unreadable files (CorpusError).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np

from lapdrake.contract import PHASES, LoggerChannelSamples
from lapdrake.corpus.episode import (DEFAULT_SHAFT_LENGTH_M, CorpusError, Episode,
                                     check_phase_boundaries, equal_length_prefix)
from lapdrake.corpus.video import write_mp4

GENERATION = "exvivo"
BOARD_FILES = {"left": "grasper.h5", "right": "cutter.h5"}
DATASETS = ("timestamp", "device_ms", "dist", "grip", "raw_quat", "rcm_quat_rel", "rcm_position")
IMU_MOUNT_ROLL_RAD = np.pi
# Board rows kept either side of a clip, seconds: more than the largest latency shift (+307 ms depth).
CLIP_MARGIN_S = 1.0


def is_exvivo_session(path: Path) -> bool:
    return (path / "clips.jsonl").exists()


def _read_jsonl(path: Path) -> dict:
    """episode -> record; a line that does not parse (a file cut mid-line) is skipped."""
    records = {}
    if not path.exists():
        return records
    for line in path.read_text().splitlines():
        try:
            record = json.loads(line)
            records[record["episode"]] = record
        except (ValueError, KeyError, TypeError):
            continue
    return records


def _read_board(path: Path) -> tuple[dict, dict, list[str]]:
    try:
        with h5py.File(path, "r") as f:
            missing = [n for n in DATASETS if n not in f]
            if missing:
                raise CorpusError(f"{path.name} lacks datasets {missing} (truncated recording?)")
            arrays = {n: f[n][()] for n in DATASETS}
            attrs = dict(f.attrs)
    except CorpusError:
        raise
    except (OSError, KeyError, ValueError) as e:
        raise CorpusError(f"unreadable {path.name} (truncated file?): {e}") from e
    arrays, issues = equal_length_prefix(arrays, path.name)
    return arrays, attrs, issues


def _channels(rows: dict, attrs: dict) -> dict:
    host, board = rows["timestamp"].astype(float), rows["device_ms"].astype(float) / 1000.0
    n = len(host)
    grip = rows["grip"].astype(float)
    a_open, a_closed = float(attrs.get("grip_adc_open", 1.0)), float(attrs.get("grip_adc_closed", 0.0))
    aperture = np.clip((grip - a_closed) / (a_open - a_closed), 0.0, 1.0)
    imu = np.column_stack([rows["raw_quat"].astype(float), np.full((n, 6), np.nan)])
    return {
        "imu": LoggerChannelSamples(host, board, imu),
        "tof": LoggerChannelSamples(host, board, rows["dist"].astype(float)[:, None] / 1000.0),
        "hall": LoggerChannelSamples(host, board, np.column_stack([aperture, grip])),
    }


class ExvivoSession:
    """A session folder: its board files are read once, episodes are cut from them on demand."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.clips = _read_jsonl(self.folder / "clips.jsonl")
        self.phases = _read_jsonl(self.folder / "phases.jsonl")
        self._boards = None

    @property
    def episode_names(self) -> list[str]:
        return list(self.clips)

    def _load_boards(self):
        if self._boards is None:
            self._boards = {}
            for arm, name in BOARD_FILES.items():
                try:
                    self._boards[arm] = _read_board(self.folder / name)
                except CorpusError as e:
                    self._boards[arm] = e
        return self._boards

    def episode(self, name: str) -> Episode:
        clip = self.clips[name]
        start = float(clip["start_s"])
        frame_times = start + np.arange(int(clip["n_frames"])) / float(clip["fps"])
        end = frame_times[-1] if len(frame_times) else start
        loggers, issues, lengths, extras = {}, [], {}, {}
        for arm, board in self._load_boards().items():
            if isinstance(board, CorpusError):
                raise board
            rows, attrs, cut = board
            issues += cut
            keep = (rows["timestamp"] >= start - CLIP_MARGIN_S) & (rows["timestamp"] <= end + CLIP_MARGIN_S)
            window = {k: v[keep] for k, v in rows.items()}
            loggers[arm] = _channels(window, attrs)
            extras[arm] = {k: window[k] for k in ("rcm_quat_rel", "rcm_position")}
            lengths[arm] = float(attrs.get("shaft_length_m", DEFAULT_SHAFT_LENGTH_M))
        record = self.phases.get(name)
        boundaries = None
        if record is not None and list(record.get("phases", PHASES)) == list(PHASES):
            boundaries = check_phase_boundaries(record.get("boundaries_s"))
        video = self.folder / clip.get("video", f"video/{name}.mp4")
        return Episode(
            name=name, generation=GENERATION, loggers=loggers, frame_times_s=frame_times,
            video_path=video if video.exists() else None, phase_boundaries_s=boundaries,
            metadata={"shaft_length_m": lengths, "imu_mount_roll_rad": IMU_MOUNT_ROLL_RAD,
                      "side_source": "file name", "repairs": [], "fps": float(clip["fps"]),
                      "source": f"{self.folder}:{name}"},
            extras=extras, issues=tuple(issues))


def read_exvivo_episode(folder: str | Path, name: str) -> Episode:
    return ExvivoSession(folder).episode(name)


def _fit_grip_calibration(hall: LoggerChannelSamples) -> tuple[float, float]:
    """(ADC open, ADC closed) so that aperture = (grip − closed) / (open − closed)."""
    aperture, raw = hall.values[:, 0], hall.values[:, 1]
    free = (aperture > 0.0) & (aperture < 1.0)
    if free.sum() < 2 or np.ptp(raw[free]) == 0:
        return float(np.max(raw, initial=1.0)), float(np.min(raw, initial=0.0))
    gain, offset = np.polyfit(aperture[free], raw[free], 1)
    return float(offset + gain), float(offset)


def write_exvivo_session(folder: str | Path, episodes: list[Episode], video_frames: dict | None = None,
                         ) -> Path:
    """Writes ex-vivo Episodes (60 Hz rows: each arm's channels share host times) as one session folder.

    video_frames: episode name -> RGB frames for video/<name>.mp4; else an episode's video_path is copied.
    Frame times must be uniform (start + i / fps).
    """
    folder = Path(folder)
    (folder / "video").mkdir(parents=True, exist_ok=True)
    episodes = sorted(episodes, key=lambda e: e.start_time_s)
    for arm, file_name in BOARD_FILES.items():
        parts = {n: [] for n in DATASETS}
        for ep in episodes:
            ch = ep.loggers[arm]
            host = np.asarray(ch["imu"].host_time_s, float)
            if not all(np.array_equal(ch[c].host_time_s, host) for c in ("tof", "hall")):
                raise ValueError(f"{ep.name}: ex-vivo channels of the {arm} arm must share host times")
            n = len(host)
            parts["timestamp"].append(host)
            parts["device_ms"].append(np.asarray(ch["imu"].board_time_s, float) * 1000.0)
            parts["dist"].append(ch["tof"].values[:, 0] * 1000.0)
            parts["grip"].append(np.rint(ch["hall"].values[:, 1]))
            parts["raw_quat"].append(ch["imu"].values[:, :4])
            extra = ep.extras.get(arm, {})
            parts["rcm_quat_rel"].append(extra.get("rcm_quat_rel", np.tile([1.0, 0, 0, 0], (n, 1))))
            parts["rcm_position"].append(extra.get("rcm_position", np.zeros((n, 3))))
        rows = {k: np.concatenate(v) if v else np.zeros(0) for k, v in parts.items()}
        _, first = np.unique(rows["timestamp"], return_index=True)  # margins of neighbouring clips
        rows = {k: v[first] for k, v in rows.items()}
        with h5py.File(folder / file_name, "w") as f:
            for k in DATASETS:
                f[k] = rows[k].astype(np.int32) if k == "grip" else rows[k]
            f.attrs["side"] = arm
            f.attrs["board_id"] = episodes[0].metadata.get("board_ids", {}).get(arm, arm) if episodes else arm
            f.attrs["shaft_length_m"] = episodes[0].shaft_length_m(arm) if episodes else DEFAULT_SHAFT_LENGTH_M
            hall = LoggerChannelSamples(
                np.zeros(0), np.zeros(0), np.concatenate([e.loggers[arm]["hall"].values for e in episodes])
            ) if episodes else LoggerChannelSamples.empty("hall")
            f.attrs["grip_adc_open"], f.attrs["grip_adc_closed"] = _fit_grip_calibration(hall)
    clips, phases = [], []
    for ep in episodes:
        times = np.asarray(ep.frame_times_s, float)
        fps = float(ep.metadata.get("fps") or (1.0 / np.median(np.diff(times)) if len(times) > 1 else 30.0))
        video = f"video/{ep.name}.mp4"
        clips.append({"episode": ep.name, "video": video, "start_s": float(times[0]) if len(times) else 0.0,
                      "fps": fps, "n_frames": len(times)})
        if ep.phase_boundaries_s is not None:
            phases.append({"episode": ep.name, "phases": list(PHASES),
                           "boundaries_s": [float(b) for b in ep.phase_boundaries_s]})
        if video_frames and ep.name in video_frames:
            write_mp4(folder / video, video_frames[ep.name], fps)
        elif ep.video_path is not None and Path(ep.video_path).exists() and \
                Path(ep.video_path).resolve() != (folder / video).resolve():
            shutil.copyfile(ep.video_path, folder / video)
    (folder / "clips.jsonl").write_text("".join(json.dumps(c) + "\n" for c in clips))
    (folder / "phases.jsonl").write_text("".join(json.dumps(p) + "\n" for p in phases))
    return folder
