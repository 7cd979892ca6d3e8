"""The released in-vivo corpus (CORPORA.md), read exactly as published and written the same way.

    invivo/batch_<nnnn>/<yyyymmdd_hhmmss>/
      camera.mp4     endoscope, 1920×1080 at ~30 fps (the reader resizes whatever it gets)
      camera.h5      frame_index (F,), timestamp (F,): absolute host time of every frame
      <board>.h5     one per logger, two per episode; the file name is the board's name
      energy.h5      state (K,) 1 = pressed and timestamp (K,) at 100 Hz; event/{timestamp, state,
                     latency_ms}: the exact transitions
      labels.json    marks [(frame, phase)], steps [{step, f0, f1, t0, t1}], reviewed, excluded, note
      session.json   devices, sides, clock-sync statistics

A logger file `<board>.h5` holds per-packet rows — `timestamp`, `device_ms`, `dist` (insertion depth,
mm, the firmware's mapping), `grip` (0 closed … 100 open), `raw_quat` (x y z w), `rcm_quat_rel`,
`rcm_position`, `pc_recv` — and the groups `imu/{accel, gyro, mag, rv}`, `tof/{range_mm, range_status,
t, mcu_us}`, `hall/{adc, t}` (plus `batt/`, `clock/`, `timesync/`, `stats/`, which lapdrake does not
read). `timestamp` and every `<group>/t` are board times already mapped to host time with the session's
clock probes, transport delay removed: lapdrake aligns on them. `pc_recv` is the raw host receive time,
kept in Episode.extras for the clock check (corpus.inventory) and never aligned on.

How the contract's logger channels (contract.LOGGER_CHANNELS) are formed, and what is assumed where the
release's description leaves a detail open:
- imu: the per-packet rows (`timestamp`, `device_ms`), attitude `raw_quat` reordered to w x y z; gyro and
  accel from `imu/gyro`, `imu/accel` when they have one row per packet (else NaN). When the file has an
  `imu/t`, the group is its own stream (attitude from `imu/rv`, first four columns x y z w).
- tof: `tof/t`, board time `tof/mcu_us`, range `tof/range_mm` / 1000; samples whose `range_status` is
  not 0 (the VL53L1X's "valid") are dropped and counted. Without a `tof/` group the range is formed
  from the per-packet `dist` as ℓ − dist.
- hall: `hall/t` with the raw count `hall/adc`; the aperture is the per-packet `grip` / 100 of the
  first packet at or after each Hall sample, the one that carried it (the firmware's own mapping), then the saturation repair
  (quirks.recover_hall_saturation) runs on (aperture, adc). The Hall group carries no board clock; its
  mapped `t` stands in for one (gaps in it still count as packet loss).
- shaft length ℓ (board to tip): the file attribute `shaft_length_m` if present, else recovered from the
  firmware's mapping as the median of `dist` + range over the packets (dist = ℓ − range).

Known issues handled (CORPORA.md): sides from jaw statistics override `session.json` when it disagrees or
says nothing (the grasper = left closes during the grasp approach, the dissector = right during the cut
approach); the saturated Hall channel; missing labels, an `excluded` review and truncated streams are
reported in Episode.issues, and an unreadable file raises CorpusError with the file's name.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import h5py
import numpy as np

from lapdrake.atomic_files import replacing_folder
from lapdrake.contract import ARMS, LoggerChannelSamples
from lapdrake.corpus import checks
from lapdrake.corpus.episode import (DEFAULT_SHAFT_LENGTH_M, CorpusError, Episode, ReadOptions,
                                     boundaries_from_steps, steps_from_boundaries)
from lapdrake.corpus.quirks import apply_shaft_axis, axis_label, check_shaft_axis, grasper_score, recover_hall_saturation
from lapdrake.corpus.video import checked_video, write_mp4

GENERATION = "invivo"
NOT_BOARD_FILES = ("camera.h5", "energy.h5")
ROW_DATASETS = ("timestamp", "device_ms", "dist", "grip", "raw_quat", "rcm_quat_rel", "rcm_position", "pc_recv")
# Row datasets kept as Episode.extras for the writer and the clock check.
EXTRA_ROW_DATASETS = ("device_ms", "dist", "grip", "rcm_quat_rel", "rcm_position", "pc_recv")
TOF_VALID_STATUS = 0
# Sides from jaw statistics override session.json only when the two boards' grasper scores differ by
# more than this (an aperture drop of 0.15 is well above Hall noise, well below a real closing).
SIDE_MARGIN = 0.15
EPISODE_NAME = re.compile(r"\d{8}_\d{6}")
# Plausible range (checks.unit_problem) of the VL53L1X's range in mm (its 4 m reach).
RANGE_MM_MAX = 4000.0
PEDAL_STATES = (0, 1)


def is_invivo_episode(path: Path) -> bool:
    return path.is_dir() and ((path / "camera.h5").exists() or (path / "session.json").exists())


def board_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.glob("*.h5") if p.name not in NOT_BOARD_FILES)


def _read_json(path: Path, issues: list) -> dict | None:
    """A small JSON object of the episode (labels.json, session.json), bounded in size and depth and
    read from a regular file only; anything else is an issue (the file is ignored), never a crash."""
    if not (path.exists() or path.is_symlink()):
        return None
    try:
        value = checks.read_json(path, path.name)
    except CorpusError as e:
        issues.append(f"unreadable {e}; ignored")
        return None
    if not isinstance(value, dict):
        issues.append(f"{path.name} is not a JSON object; ignored")
        return None
    return value


def _read_board(path: Path, options: ReadOptions = ReadOptions()) -> tuple[dict, dict, dict, list[str]]:
    """channels, extras (per-packet arrays kept unchanged), facts and issues of one logger file."""
    issues, facts = [], {}
    what = path.name
    try:
        with checks.open_h5(path, what) as f:
            attrs = dict(f.attrs)
            for name in ("timestamp", "device_ms", "raw_quat", "grip"):
                if name not in f:
                    raise CorpusError(f"{what} has no {name} dataset (truncated recording?)")
            present = [n for n in ROW_DATASETS if n in f]
            raw = checks.read_logger_rows(f, present, what)
            rows, cut = checks.equal_length_prefix(raw, what)
            issues += cut
            issues += checks.logger_row_problems(rows, what)
            n = len(rows["timestamp"])
            host = rows["timestamp"].astype(float)
            board = rows["device_ms"].astype(float) / 1000.0
            quat_xyzw = rows["raw_quat"].reshape(n, -1)[:, :4].astype(float)
            gyro = accel = np.full((n, 3), np.nan)
            if "imu" in f and "t" in f["imu"]:
                shapes = {"t": (1, None), "rv": (2, 4), "gyro": (2, 3), "accel": (2, 3)}
                imu, cut = checks.equal_length_prefix(
                    {k: checks.read_dataset(f["imu"], k, f"{what}:imu/", ndim=shapes[k][0], columns=shapes[k][1])
                     for k in f["imu"] if k in shapes}, f"{what}:imu/")
                issues += cut
                if "rv" not in imu:
                    raise CorpusError(f"{what}:imu/rv: missing beside imu/t")
                issues += checks.time_problems(imu["t"], f"{what}:imu/t", checks.LOGGER_REPEATS)
                host = board = imu["t"].astype(float)
                quat_xyzw = imu["rv"].reshape(len(host), -1)[:, :4].astype(float)
                n = len(host)
                gyro = imu["gyro"].reshape(n, -1)[:, :3] if "gyro" in imu else np.full((n, 3), np.nan)
                accel = imu["accel"].reshape(n, -1)[:, :3] if "accel" in imu else np.full((n, 3), np.nan)
            elif "imu" in f:
                for name in ("gyro", "accel"):
                    if name in f["imu"] and len(f["imu"][name]) == n:
                        value = checks.read_dataset(f["imu"], name, f"{what}:imu/", ndim=2, columns=3)
                        value = value[:, :3].astype(float)
                        gyro, accel = (value, accel) if name == "gyro" else (gyro, value)
            quat_wxyz = quat_xyzw[:, [3, 0, 1, 2]]
            facts["imu_shaft_axis"] = axis = check_shaft_axis(
                rows["raw_quat"].reshape(len(rows["raw_quat"]), -1)[:, :4][:, [3, 0, 1, 2]],
                rows.get("rcm_position", np.zeros((0, 3))), options.imu_shaft_axis)
            quat_wxyz = apply_shaft_axis(quat_wxyz, axis)
            imu_values = np.column_stack([quat_wxyz, gyro, accel])

            shaft = attrs.get("shaft_length_m")
            if shaft is not None:
                try:
                    shaft = checks.number(shaft.item() if hasattr(shaft, "item") else shaft,
                                          f"{what} attribute shaft_length_m")
                except CorpusError as e:
                    issues.append(f"{e}; recovered from the rows instead")
                    shaft = None
            if "tof" in f:
                g = f["tof"]
                tof = {k: checks.read_dataset(g, k, f"{what}:tof/") for k in ("t", "range_mm")}
                tof.update({k: checks.read_dataset(g, k, f"{what}:tof/") for k in ("mcu_us", "range_status") if k in g})
                tof, cut = checks.equal_length_prefix(tof, f"{what}:tof/")
                issues += cut
                issues += checks.time_problems(tof["t"], f"{what}:tof/t", checks.LOGGER_REPEATS)
                keep = np.ones(len(tof["t"]), bool)
                if "range_status" in tof:
                    keep = tof["range_status"] == TOF_VALID_STATUS
                    facts["tof_invalid_samples"] = int((~keep).sum())
                problem = checks.unit_problem(tof["range_mm"][keep], f"{what}:tof/range_mm", "mm", 0.0,
                                              RANGE_MM_MAX, "metres", 1000.0)
                issues += [problem] if problem else []
                tof_host = tof["t"].astype(float)[keep]
                tof_board = (tof["mcu_us"].astype(float) / 1e6)[keep] if "mcu_us" in tof else tof_host
                tof_range = tof["range_mm"].astype(float)[keep] / 1000.0
                if shaft is None and "dist" in rows and len(tof_host):
                    i = np.searchsorted(tof_host, rows["timestamp"], side="right") - 1
                    ok = i >= 0
                    estimate = rows["dist"][ok] / 1000.0 + tof_range[i[ok]]
                    shaft = float(np.nanmedian(estimate)) if np.isfinite(estimate).any() else None
            elif "dist" in rows:
                issues.append(f"{what}: no tof/ group; range formed from the per-packet dist")
                shaft = DEFAULT_SHAFT_LENGTH_M if shaft is None else shaft
                tof_host, tof_board = rows["timestamp"].astype(float), rows["device_ms"].astype(float) / 1000.0
                tof_range = float(shaft) - rows["dist"].astype(float) / 1000.0
            else:
                raise CorpusError(f"{what} has neither a tof/ group nor a dist dataset")
            facts["shaft_length_m"] = float(DEFAULT_SHAFT_LENGTH_M if shaft is None else shaft)

            if "hall" not in f:
                raise CorpusError(f"{what} has no hall/ group (truncated recording?)")
            hall, cut = checks.equal_length_prefix(
                {k: checks.read_dataset(f["hall"], k, f"{what}:hall/") for k in ("t", "adc")}, f"{what}:hall/")
            issues += cut
            issues += checks.time_problems(hall["t"], f"{what}:hall/t", checks.LOGGER_REPEATS)
            hall_host = hall["t"].astype(float)
            hall_board = (checks.read_dataset(f["hall"], "mcu_us", f"{what}:hall/")[: len(hall_host)].astype(float)
                          / 1e6 if "mcu_us" in f["hall"] else hall_host)
            # The first packet at or after each Hall sample carries it (1 µs: float rounding of mapped times).
            i = np.searchsorted(rows["timestamp"], hall_host - 1e-6, side="left")
            carried = i < len(rows["timestamp"])
            grip = np.full(len(hall_host), np.nan)
            grip[carried] = rows["grip"][i[carried]].astype(float) / 100.0
            first = carried & np.isfinite(grip)
            facts["hall_samples_without_packet"] = int((~first).sum())
    except CorpusError:
        raise
    except (OSError, KeyError, ValueError, IndexError, TypeError, AttributeError) as e:
        raise CorpusError(f"unreadable {what} (truncated or corrupt file?): {type(e).__name__}: "
                          f"{str(e).splitlines()[0][:160] if str(e) else ''}") from e
    channels = {
        "imu": LoggerChannelSamples(host, board, imu_values),
        "tof": LoggerChannelSamples(tof_host, tof_board, tof_range[:, None]),
        "hall": LoggerChannelSamples(hall_host[first], hall_board[first],
                                     np.column_stack([grip[first], hall["adc"].astype(float)[first]])),
    }
    extras = {k: rows[k] for k in EXTRA_ROW_DATASETS if k in rows}
    extras["timestamp"] = rows["timestamp"]
    facts["attrs"] = {k: (v.item() if hasattr(v, "item") else v) for k, v in attrs.items()
                      if isinstance(v, (str, int, float, np.generic))}
    return channels, extras, facts, issues


def session_sides(session: dict | None, boards: list[str]) -> dict | None:
    """arm -> board as session.json claims it, or None when it names no complete, distinct assignment.

    Read defensively (the release describes the file as "devices, sides, clock-sync statistics"):
    `sides: {left: board, right: board}`, `devices: [{name, side}]` or `{name: {side}}`, or
    `left_board`/`right_board`.
    """
    if not session:
        return None
    claimed = {}
    sides = session.get("sides")
    if isinstance(sides, dict):
        claimed = {arm: sides.get(arm) for arm in ARMS}
    devices = session.get("devices")
    if not any(claimed.values()) and isinstance(devices, list):
        claimed = {d.get("side"): d.get("name") for d in devices if isinstance(d, dict) and isinstance(d.get("side"), str)}
    elif not any(claimed.values()) and isinstance(devices, dict):
        claimed = {v.get("side"): k for k, v in devices.items() if isinstance(v, dict) and isinstance(v.get("side"), str)}
    if not any(claimed.get(arm) for arm in ARMS):
        claimed = {arm: session.get(f"{arm}_board") for arm in ARMS}
    claimed = {arm: claimed.get(arm) if isinstance(claimed.get(arm), str) else None for arm in ARMS}
    if set(claimed.values()) == set(boards) and len(set(claimed.values())) == len(ARMS):
        return claimed
    return None


def assign_sides(boards: dict, claimed: dict | None, phase_boundaries_s) -> tuple[dict, str, dict | None]:
    """arm -> board, where the assignment came from, and what the jaw statistics alone say."""
    ids = sorted(boards)
    scores = {b: grasper_score(boards[b]["hall"], phase_boundaries_s) for b in ids}
    a, b = ids
    derived = None
    if np.isfinite(scores[a] - scores[b]) and abs(scores[a] - scores[b]) > SIDE_MARGIN:
        left = a if scores[a] > scores[b] else b
        derived = {"left": left, "right": b if left == a else a}
    if claimed and (derived is None or derived == claimed):
        return claimed, "session.json", derived
    if derived:
        return derived, ("jaw statistics (session.json disagreed)" if claimed else
                         "jaw statistics (no session.json sides)"), derived
    raise CorpusError("cannot assign sides: session.json gives none and jaw statistics are ambiguous "
                      f"(grasper scores {scores})")


def _read_labels(labels: dict | None, frame_times_s: np.ndarray, issues: list, span_s=None):
    if labels is None:
        return None
    if labels.get("excluded"):
        issues.append(f"excluded by the manual review: {labels.get('note') or 'no note'}")
    steps = labels.get("steps")
    if not steps and labels.get("marks"):
        steps, problems = _steps_from_marks(labels["marks"], frame_times_s)
        if problems:
            issues.append("labels: " + "; ".join(problems))
            return None
    problems = checks.segment_problems(steps or [], "labels.json", len(frame_times_s), span_s)
    if problems:
        issues.append("labels: " + "; ".join(problems))
        return None
    boundaries, problems = boundaries_from_steps(steps, GENERATION)
    if problems and boundaries is None:
        issues.append("labels: " + "; ".join(problems))
    return boundaries


def _steps_from_marks(marks, frame_times_s: np.ndarray) -> tuple[list[dict], list[str]]:
    """Segments from phase marks (frame where each phase starts); the last runs to the last frame."""
    parsed, problems = [], []
    if not isinstance(marks, list):
        return [], [f"labels.json marks is {type(marks).__name__}, expected a list"]
    for k, mark in enumerate(marks):
        try:
            frame, phase = (mark.get("frame"), mark.get("phase")) if isinstance(mark, dict) else mark
            frame = checks.number(frame, f"labels.json mark {k} frame")
        except (CorpusError, TypeError, ValueError) as e:
            problems.append(str(e) if isinstance(e, CorpusError) else f"labels.json mark {k} unreadable: {mark!r}"[:120])
            continue
        if frame != int(frame) or not 0 <= frame < len(frame_times_s):
            problems.append(f"labels.json mark {k} frame {frame:g} is not a frame of the {len(frame_times_s)}-frame clip")
            continue
        parsed.append((int(frame), phase))
    parsed.sort(key=lambda p: p[0])
    steps = []
    for k, (frame, phase) in enumerate(parsed):
        end = parsed[k + 1][0] if k + 1 < len(parsed) else len(frame_times_s) - 1
        steps.append({"step": phase, "f0": frame, "f1": end,
                      "t0": float(frame_times_s[frame]), "t1": float(frame_times_s[end])})
    return steps, problems


def _read_energy(path: Path, issues: list) -> tuple[np.ndarray, np.ndarray]:
    """Pedal changes: the exact `event/` transitions, else the changes of the 100 Hz `state`. Both must
    be states 0/1 on increasing times (an issue otherwise, the pedal then unused)."""
    if not (path.exists() or path.is_symlink()):
        issues.append("no energy.h5: pedal taken as never pressed")
        return np.zeros(0), np.zeros(0, bool)
    try:
        with checks.open_h5(path, path.name) as f:
            has_events = "event" in f and {"timestamp", "state"} <= set(f["event"])
    except (OSError, TypeError) as e:
        raise CorpusError(f"unreadable energy.h5 (truncated file?): {e}") from e
    e, cut = checks.read_datasets(path, ("timestamp", "state"))
    issues += cut
    problems = checks.time_problems(e["timestamp"], "energy.h5:timestamp")
    problem = checks.enum_problem(e["state"], PEDAL_STATES, "energy.h5:state")
    problems += [problem] if problem else []
    if has_events:
        ev, cut = checks.read_datasets(path, ("timestamp", "state"), group="event")
        issues += cut
        problems += checks.time_problems(ev["timestamp"], "energy.h5:event/timestamp")
        problem = checks.enum_problem(ev["state"], PEDAL_STATES, "energy.h5:event/state")
        problems += [problem] if problem else []
    if problems:
        issues += problems
        return np.zeros(0), np.zeros(0, bool)
    if has_events:
        return ev["timestamp"].astype(float), ev["state"].astype(bool)
    state = e["state"].astype(bool)
    change = np.flatnonzero(np.diff(np.concatenate([[False], state])) != 0)
    return e["timestamp"].astype(float)[change], state[change]


def _read_camera(folder: Path, issues: list) -> np.ndarray:
    """Frame i's capture time from camera.h5; its frame_index must number the frames 0 … F−1 once each."""
    cam, cut = checks.read_datasets(folder / "camera.h5", ("timestamp", "frame_index"))
    issues += cut
    index = cam["frame_index"]
    order = np.argsort(index, kind="stable")
    frame_times = cam["timestamp"][order].astype(float)
    if not np.array_equal(index[order], np.arange(len(index))):
        unique = len(np.unique(index))
        issues.append(f"camera.h5: frame_index does not number the frames 0…{len(index) - 1} once each "
                      f"({len(index) - unique} duplicated, {len(index)} stamps): frames cannot be matched to "
                      "their times")
    issues += checks.time_problems(frame_times, "camera.h5:timestamp")
    return frame_times


def read_invivo_episode(folder: str | Path, options: ReadOptions = ReadOptions()) -> Episode:
    """Reads one released in-vivo episode folder; raises CorpusError naming the file when it cannot."""
    folder = Path(folder)
    if not folder.is_dir():
        raise CorpusError(f"{folder} is not an episode folder")
    issues, repairs = [], []
    session = _read_json(folder / "session.json", issues)
    files = board_files(folder)
    if len(files) != 2:
        raise CorpusError(f"expected 2 logger files (<board>.h5 besides camera.h5 and energy.h5), "
                          f"found {len(files)}: {[p.name for p in files]}")
    boards, extras, facts = {}, {}, {}
    for path in files:
        name = path.stem
        boards[name], extras[name], facts[name], cut = _read_board(path, options)
        issues += cut
        boards[name]["hall"], repair = recover_hall_saturation(boards[name]["hall"])
        if repair:
            repairs.append(f"board {name}: {repair}")
        axis = facts[name]["imu_shaft_axis"]
        if axis["status"] in ("corrected", "override") and axis["correction_wxyz"] is not None:
            repairs.append(f"board {name}: IMU shaft axis {axis_label(axis)} ({axis['status']}; "
                           f"{axis['angle_deg']:.0f}° from the assumed +z)")
        elif axis["status"].startswith("inconsistent"):
            issues.append(f"board {name}: IMU shaft axis from rcm_position inconsistent (rows spread "
                          f"{axis['spread_deg']:.0f}° about their mean); attitude read as +z, unverified")

    if not (folder / "camera.h5").exists():
        raise CorpusError("no camera.h5 (the endoscope frame times)")
    frame_times = _read_camera(folder, issues)

    pedal_t, pedal_p = _read_energy(folder / "energy.h5", issues)
    labels = _read_json(folder / "labels.json", issues)
    # Label times against the streams are the quality filter's (labels outside the recording, ends early).
    boundaries = _read_labels(labels, frame_times, issues)
    claimed = session_sides(session, sorted(boards))
    sides, side_source, derived = assign_sides(boards, claimed, boundaries)
    video, info, video_problem = checked_video(
        checks.file_inside(folder, folder / "camera.mp4", issues, options.follow_links), "camera.mp4", issues,
        absent="camera.mp4")
    if info is not None and info.frame_count < len(frame_times):
        issues.append(f"truncated: camera.mp4 has {info.frame_count} of the {len(frame_times)} frames "
                      "camera.h5 stamps")
    elif info is not None and info.frame_count > len(frame_times):
        issues.append(f"misaligned: camera.h5 stamps {len(frame_times)} of the {info.frame_count} frames of "
                      "camera.mp4 (which frames the stamps belong to is unknown)")
    return Episode(
        name=folder.name,
        generation=GENERATION,
        loggers={arm: boards[sides[arm]] for arm in ARMS},
        frame_times_s=frame_times,
        video_path=video,
        pedal_times_s=pedal_t, pedal_pressed=pedal_p,
        phase_boundaries_s=boundaries,
        metadata={
            "shaft_length_m": {arm: facts[sides[arm]]["shaft_length_m"] for arm in ARMS},
            "imu_mount_roll_rad": 0.0,
            "board_ids": sides,
            "side_source": side_source,
            "sides_session": claimed,
            "sides_jaw": derived,
            "repairs": repairs,
            "imu_shaft_axis": {arm: facts[sides[arm]]["imu_shaft_axis"] for arm in ARMS},
            "video_problem": video_problem,
            "board_facts": {sides[arm]: facts[sides[arm]] for arm in ARMS},
            "labels_reviewed": None if labels is None else labels.get("reviewed"),
            "source": str(folder),
        },
        extras={arm: extras[sides[arm]] for arm in ARMS},
        issues=tuple(issues),
    )


# ----------------------------------------------------------------------------------------------------
# Writing (synthetic corpora of `lapdrake demos` and test fixtures).


def mapped_host_times(episode: Episode, arm: str, link_delay_s: float):
    """The release's `timestamp` mapping for one board: its board clock mapped to host time by the
    lower envelope of (board, receive) stamps of the IMU rows, less the link's fixed transport delay.
    Returns a function board_s -> host_s."""
    from lapdrake.logger.clock import lower_envelope_fit
    imu = episode.loggers[arm]["imu"]
    clock = lower_envelope_fit(imu.board_time_s, imu.host_time_s)
    return lambda board_s: clock.to_host(board_s) - link_delay_s


def write_invivo_episode(folder: str | Path, episode: Episode, video_frames=None, fps: float = 30.0,
                         session_sides: dict | None = None, link_delay_s: float = 0.0) -> Path:
    """Writes an Episode as one released in-vivo episode folder (the inverse of read_invivo_episode).

    The Episode's host times are receive times (`pc_recv`); the written `timestamp`s and `<group>/t`s are
    each board's clock mapped as the release maps it (mapped_host_times), so reading the folder back
    gives those mapped times. video_frames: RGB frames to encode as camera.mp4 (else episode.video_path
    is copied). session_sides: arm -> board to claim in session.json (default the true assignment); a
    wrong one, or {} for none, reproduces the side quirk.
    """
    folder = Path(folder)
    # Written whole or not at all: into a hidden sibling (never listed as an episode), renamed into place
    # when every file is done, so an interrupted writer never leaves a half episode that --append keeps.
    with replacing_folder(folder) as partial:
        _write_invivo_files(partial, episode, video_frames, fps, session_sides, link_delay_s)
    return folder


def _write_invivo_files(folder: Path, episode: Episode, video_frames, fps: float,
                        session_sides: dict | None, link_delay_s: float) -> None:
    board_ids = episode.metadata.get("board_ids", {"left": "L", "right": "R"})
    clock_stats = {}
    for arm in ARMS:
        ch = episode.loggers[arm]
        to_host = mapped_host_times(episode, arm, link_delay_s)
        imu, tof, hall = ch["imu"], ch["tof"], ch["hall"]
        n = len(imu)
        shaft = episode.shaft_length_m(arm)
        extra = episode.extras.get(arm, {})
        row_host = to_host(imu.board_time_s)

        def newest(samples, column):  # the newest value of a channel at each packet row, on mapped times
            i = np.searchsorted(to_host(samples.board_time_s), row_host, side="right") - 1
            return np.where(i >= 0, samples.values[np.clip(i, 0, None), column] if len(samples) else np.nan, np.nan)

        rows = {
            "timestamp": row_host,
            "device_ms": np.asarray(imu.board_time_s, float) * 1000.0,
            "dist": (shaft - newest(tof, 0)) * 1000.0,
            "grip": newest(hall, 0) * 100.0,
            "raw_quat": imu.values[:, [1, 2, 3, 0]],
            "rcm_quat_rel": extra.get("rcm_quat_rel", np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))),
            "rcm_position": extra.get("rcm_position", np.zeros((n, 3))),
            "pc_recv": np.asarray(imu.host_time_s, float),
        }
        with h5py.File(folder / f"{board_ids[arm]}.h5", "w") as f:
            f.attrs["board_name"] = board_ids[arm]
            f.attrs["hardware"] = "XIAO nRF52840 + BNO085 + VL53L1X + WSH137"
            f.attrs["protocol"] = "lapdrake synthetic"
            f.attrs["shaft_length_m"] = shaft
            for k, v in rows.items():
                f[k] = v
            g = f.create_group("imu")
            g["rv"] = imu.values[:, [1, 2, 3, 0]]
            g["gyro"] = imu.values[:, 4:7]
            g["accel"] = imu.values[:, 7:10]
            g["mag"] = np.full((n, 3), np.nan)
            g = f.create_group("tof")
            g["t"] = to_host(tof.board_time_s)
            g["mcu_us"] = np.asarray(tof.board_time_s, float) * 1e6
            g["range_mm"] = tof.values[:, 0] * 1000.0
            g["range_status"] = np.zeros(len(tof), np.uint8)
            g = f.create_group("hall")
            g["t"] = to_host(hall.board_time_s)
            g["adc"] = hall.values[:, 1]
            for group in ("batt", "clock", "timesync", "stats"):
                f.create_group(group)
            lag = np.asarray(imu.host_time_s) - row_host
            clock_stats[board_ids[arm]] = {"receive_minus_mapped_ms_median": float(np.median(lag) * 1e3)}
    with h5py.File(folder / "camera.h5", "w") as f:
        f["timestamp"] = np.asarray(episode.frame_times_s, float)
        f["frame_index"] = np.arange(len(episode.frame_times_s), dtype=np.int64)
    _write_energy(folder / "energy.h5", episode)
    if episode.phase_boundaries_s is not None:
        steps = steps_from_boundaries(episode.phase_boundaries_s, episode.frame_times_s, GENERATION)
        (folder / "labels.json").write_text(json.dumps({
            "marks": [[s["f0"], s["step"]] for s in steps], "steps": steps,
            "reviewed": True, "excluded": False, "note": ""}, indent=1))
    sides = board_ids if session_sides is None else session_sides
    (folder / "session.json").write_text(json.dumps({
        "episode": episode.name,
        "devices": [{"name": sides[arm], "side": arm, "adapter": f"hci{i}"}
                    for i, arm in enumerate(ARMS) if arm in sides],
        "clock_sync": clock_stats}, indent=1))
    if video_frames is not None:
        write_mp4(folder / "camera.mp4", video_frames, fps)
    elif episode.video_path is not None and Path(episode.video_path).exists():
        shutil.copyfile(episode.video_path, folder / "camera.mp4")  # from the old folder when rewritten in place


def _write_energy(path: Path, episode: Episode, rate_hz: float = 100.0):
    t0, t1 = episode.start_time_s, episode.end_time_s
    t = t0 + np.arange(int(np.floor((t1 - t0) * rate_hz)) + 1) / rate_hz
    with h5py.File(path, "w") as f:
        f["timestamp"] = t
        f["state"] = episode.pedal_at(t).astype(np.uint8)
        g = f.create_group("event")
        g["timestamp"] = np.asarray(episode.pedal_times_s, float)
        g["state"] = np.asarray(episode.pedal_pressed, np.uint8)
        g["latency_ms"] = np.zeros(len(episode.pedal_times_s))
