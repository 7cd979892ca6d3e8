"""The released in-vivo corpus layout: one folder per episode. Read and written exactly as below.

    <episode>/
      session.json    {"generation": "invivo", "episode": name,
                       "left_board": id, "right_board": id}          (may be missing or wrong)
      camera.mp4      endoscope video (may be absent: no-video replay)
      camera.h5       host_time_s (F,) float64 — host capture time of video frame i
                      frame_index (F,) int64   — the video frame each stamp belongs to
      board_<id>.h5   one per instrument board; attrs: board_id, generation, shaft_length_m
                      imu/   host_time_s, board_time_s (N,) float64, quat_wxyz (N, 4),
                             gyro_rad_s (N, 3), accel_m_s2 (N, 3)
                      tof/   host_time_s, board_time_s, range_m (N,)
                      hall/  host_time_s, board_time_s, aperture (N,) 0..1, raw_adc (N,) int32
      energy.h5       host_time_s (K,) float64, pressed (K,) uint8 — each pedal change and its new state
      labels.json     {"phases": contract.PHASES, "boundaries_s": [b0, ..., b4]} host times, phase i
                      spans [b_i, b_{i+1})

Quirks handled: the side assignment in session.json is sometimes wrong or missing, so sides are derived
from jaw statistics (the grasper = left closes during the grasp approach, the dissector = right during the
cut approach; quirks.grasper_score) and override session.json when they are clear; one board's Hall
aperture saturates at full closure and is recovered from raw_adc; files cut short or with datasets of
unequal length are reported in Episode.issues ("truncated: ..."), unreadable ones raise CorpusError.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import h5py
import numpy as np

from lapdrake.contract import ARMS, PHASES, LoggerChannelSamples
from lapdrake.corpus.episode import (DEFAULT_SHAFT_LENGTH_M, CorpusError, Episode,
                                     check_phase_boundaries, equal_length_prefix)
from lapdrake.corpus.quirks import grasper_score, recover_hall_saturation
from lapdrake.corpus.video import write_mp4

GENERATION = "invivo"
# Dataset names per group, in the order they fill contract.LOGGER_CHANNELS[group].
CHANNEL_DATASETS = {
    "imu": ("quat_wxyz", "gyro_rad_s", "accel_m_s2"),
    "tof": ("range_m",),
    "hall": ("aperture", "raw_adc"),
}
# Sides from jaw statistics override session.json only when the two boards' grasper scores differ by
# more than this (an aperture drop of 0.15 is well above Hall noise, well below a real closing).
SIDE_MARGIN = 0.15


def is_invivo_episode(path: Path) -> bool:
    return (path / "camera.h5").exists() or any(path.glob("board_*.h5"))


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _read_board(path: Path) -> tuple[dict, dict, list[str]]:
    """channels, attrs and issues of one board file."""
    issues = []
    try:
        with h5py.File(path, "r") as f:
            attrs = dict(f.attrs)
            channels = {}
            for group, names in CHANNEL_DATASETS.items():
                if group not in f:
                    raise CorpusError(f"{path.name} has no {group}/ group (truncated recording?)")
                g = f[group]
                arrays = {n: g[n][()] for n in ("host_time_s", "board_time_s") + names}
                arrays, cut = equal_length_prefix(arrays, f"{path.name}:{group}/")
                issues += cut
                values = np.column_stack([arrays[n].reshape(len(arrays[n]), -1).astype(float)
                                          for n in names])
                channels[group] = LoggerChannelSamples(arrays["host_time_s"].astype(float),
                                                       arrays["board_time_s"].astype(float), values)
    except CorpusError:
        raise
    except (OSError, KeyError, ValueError) as e:
        raise CorpusError(f"unreadable {path.name} (truncated file?): {e}") from e
    return channels, attrs, issues


def assign_sides(boards: dict, session: dict | None, phase_boundaries_s) -> tuple[dict, str]:
    """arm -> board id, and where the assignment came from (see the module docstring)."""
    ids = sorted(boards)
    claimed = None
    if session and {session.get("left_board"), session.get("right_board")} == set(ids) and \
            session["left_board"] != session["right_board"]:
        claimed = {"left": session["left_board"], "right": session["right_board"]}
    scores = {b: grasper_score(boards[b]["hall"], phase_boundaries_s) for b in ids}
    a, b = ids
    derived = None
    if np.isfinite(scores[a] - scores[b]) and abs(scores[a] - scores[b]) > SIDE_MARGIN:
        left = a if scores[a] > scores[b] else b
        derived = {"left": left, "right": b if left == a else a}
    if claimed and (derived is None or derived == claimed):
        return claimed, "session.json"
    if derived:
        return derived, ("jaw statistics (session.json disagreed)" if claimed else
                         "jaw statistics (no session.json sides)")
    raise CorpusError("cannot assign sides: session.json gives none and jaw statistics are ambiguous "
                      f"(grasper scores {scores})")


def read_invivo_episode(folder: str | Path) -> Episode:
    """Reads one in-vivo episode folder into an Episode; raises CorpusError with the reason if it cannot."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CorpusError(f"{folder} is not an episode folder")
    issues = []
    repairs = []
    session = _read_json(folder / "session.json")
    board_files = sorted(folder.glob("board_*.h5"))
    if len(board_files) != 2:
        raise CorpusError(f"expected 2 board_*.h5 files, found {len(board_files)}")
    boards, attrs = {}, {}
    for path in board_files:
        board_id = path.stem[len("board_"):]
        boards[board_id], attrs[board_id], cut = _read_board(path)
        issues += cut
        boards[board_id]["hall"], repair = recover_hall_saturation(boards[board_id]["hall"])
        if repair:
            repairs.append(f"board {board_id}: {repair}")

    try:
        with h5py.File(folder / "camera.h5", "r") as f:
            cam, cut = equal_length_prefix({n: f[n][()] for n in ("host_time_s", "frame_index")},
                                           "camera.h5")
            issues += cut
    except (OSError, KeyError) as e:
        raise CorpusError(f"unreadable camera.h5 (truncated file?): {e}") from e
    order = np.argsort(cam["frame_index"], kind="stable")
    frame_times = cam["host_time_s"][order].astype(float)

    pedal_t, pedal_p = np.zeros(0), np.zeros(0, bool)
    if (folder / "energy.h5").exists():
        try:
            with h5py.File(folder / "energy.h5", "r") as f:
                e, cut = equal_length_prefix({n: f[n][()] for n in ("host_time_s", "pressed")},
                                             "energy.h5")
                issues += cut
            pedal_t, pedal_p = e["host_time_s"].astype(float), e["pressed"].astype(bool)
        except (OSError, KeyError) as e:
            raise CorpusError(f"unreadable energy.h5 (truncated file?): {e}") from e

    labels = _read_json(folder / "labels.json")
    boundaries = None
    if labels is not None and list(labels.get("phases", PHASES)) == list(PHASES):
        boundaries = check_phase_boundaries(labels.get("boundaries_s"))

    sides, side_source = assign_sides(boards, session, boundaries)
    video = folder / "camera.mp4"
    return Episode(
        name=(session or {}).get("episode", folder.name),
        generation=GENERATION,
        loggers={arm: boards[sides[arm]] for arm in ARMS},
        frame_times_s=frame_times,
        video_path=video if video.exists() else None,
        pedal_times_s=pedal_t, pedal_pressed=pedal_p,
        phase_boundaries_s=boundaries,
        metadata={
            "shaft_length_m": {arm: float(attrs[sides[arm]].get("shaft_length_m",
                                                                  DEFAULT_SHAFT_LENGTH_M))
                               for arm in ARMS},
            "imu_mount_roll_rad": 0.0,
            "board_ids": sides,
            "side_source": side_source,
            "repairs": repairs,
            "source": str(folder),
        },
        issues=tuple(issues),
    )


def write_invivo_episode(folder: str | Path, episode: Episode, video_frames=None, fps: float = 30.0,
                         session_sides: dict | None = None) -> Path:
    """Writes an Episode in the in-vivo layout (the inverse of read_invivo_episode).

    video_frames: RGB frames to encode as camera.mp4; else episode.video_path is copied if it exists.
    session_sides: arm -> board id to put in session.json (default: the true assignment); pass a wrong
        one, or {} for none, to reproduce the side quirk.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    board_ids = episode.metadata.get("board_ids", {"left": "L", "right": "R"})
    for arm in ARMS:
        board_id = board_ids[arm]
        with h5py.File(folder / f"board_{board_id}.h5", "w") as f:
            f.attrs["board_id"] = board_id
            f.attrs["generation"] = GENERATION
            f.attrs["shaft_length_m"] = episode.shaft_length_m(arm)
            for group, names in CHANNEL_DATASETS.items():
                samples = episode.loggers[arm][group]
                g = f.create_group(group)
                g["host_time_s"] = np.asarray(samples.host_time_s, float)
                g["board_time_s"] = np.asarray(samples.board_time_s, float)
                column = 0
                for name in names:
                    width = {"quat_wxyz": 4, "gyro_rad_s": 3, "accel_m_s2": 3}.get(name, 1)
                    data = samples.values[:, column:column + width]
                    column += width
                    if width == 1:
                        data = data[:, 0]
                    g[name] = data.astype(np.int32) if name == "raw_adc" else data
    with h5py.File(folder / "camera.h5", "w") as f:
        f["host_time_s"] = np.asarray(episode.frame_times_s, float)
        f["frame_index"] = np.arange(len(episode.frame_times_s), dtype=np.int64)
    with h5py.File(folder / "energy.h5", "w") as f:
        f["host_time_s"] = np.asarray(episode.pedal_times_s, float)
        f["pressed"] = np.asarray(episode.pedal_pressed, np.uint8)
    if episode.phase_boundaries_s is not None:
        (folder / "labels.json").write_text(json.dumps(
            {"phases": list(PHASES), "boundaries_s": [float(b) for b in episode.phase_boundaries_s]}))
    sides = board_ids if session_sides is None else session_sides
    session = {"generation": GENERATION, "episode": episode.name}
    session.update({f"{arm}_board": sides[arm] for arm in ARMS if arm in sides})
    (folder / "session.json").write_text(json.dumps(session, indent=1))
    if video_frames is not None:
        write_mp4(folder / "camera.mp4", video_frames, fps)
    elif episode.video_path is not None and Path(episode.video_path).exists() and \
            Path(episode.video_path).resolve() != (folder / "camera.mp4").resolve():
        shutil.copyfile(episode.video_path, folder / "camera.mp4")
    return folder
