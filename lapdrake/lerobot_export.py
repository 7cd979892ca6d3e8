"""Training pairs as a LeRobotDataset v3.0 (`lapdrake export --format lerobot PAIRS --out DATASET`).

Input: the `.npz` episodes `lapdrake replay --export` writes (lapdrake.corpus.export), read as training
reads them (lapdrake.learning.dataset, frames from the npz or decoded from the episode's video). Output: the layout
LeRobot ≥ 0.4 reads (`codebase_version` "v3.0"; checked against lerobot's own
`datasets/utils.py`, `dataset_metadata.py`, `dataset_writer.py` and its v2.1 → v3.0 conversion script):

    meta/info.json                              features, fps, counts, path templates, and "lapdrake"
    meta/stats.json                             per feature: min, max, mean, std, count, q01 … q99
    meta/tasks.parquet                          task (the pandas index) → task_index
    meta/episodes/chunk-000/file-000.parquet    per episode: length, tasks, data and video file indices,
                                                dataset_from/to_index, video from/to_timestamp,
                                                stats/<feature>/<stat>, lapdrake/* (name, shifts)
    data/chunk-000/file-000.parquet             one row per endoscope frame, every episode
    videos/observation.images.endoscope/chunk-000/file-000.mp4   every episode's frames, back to back

One row per endoscope frame. LeRobot puts every stream on one clock; in lapdrake that clock is the
image's, and the compensation has already put every logger channel on it (each rewound by its own
latency, UMI's sample-ahead rule). LeRobot cannot know why a channel was shifted, so the dataset says it:
`info.json["lapdrake"]["compensation"]` lists each latency table applied (transport delay L and lag T per
channel, endoscope latency, depth calibration), whether lags were inverted, and the shift in ms at which
each channel was read relative to the image stamp, with the episodes each applies to; the episodes
parquet repeats the shifts per episode (`lapdrake/shift_ms/<channel>`), where LeRobot's
`meta.episodes` exposes them.

Features (LeRobot names where LeRobot has a convention):

- `observation.images.endoscope`: video, (H, W, 3), the frames as training sees them (resized once).
- `observation.state` (8,): per arm [cos ρ, sin ρ, θ, d/d_max] (contract.OBS_NAMES).
- `action` (176,): the 16-step chunk (16, 11) flattened step-major, names `<channel>@<step>`; each step's
  tip deltas are in the tool frame of step 0 (anchored at this frame, the newest observation), so the
  chunk is one action and is not re-assembled from neighbouring rows (`delta_timestamps`).
- `observation.phase` (1,) ordinal, `observation.timing` (2,) phase fraction and time to boundary.
- `tip_state` (8,): per arm roll, depression, heading, depth; kept out of `observation.*` because the
  heading drifts and must not enter a policy (docs/design.md §2).
- `camera_time_s` (1,, float64): the frame's own capture time since the episode start. `timestamp` is
  LeRobot's nominal `frame_index / fps`, which its video decoder seeks by; the two differ by the camera's
  jitter (the largest difference is in `info.json["lapdrake"]["max_clock_jitter_ms"]`).
- `valid` (1,, bool): the pair is usable for training (every channel had samples around it).

Written with pyarrow only (lerobot itself needs Python ≥ 3.12 and its own torch): the `lerobot` extra.
The dataset is built beside `out` and renamed into place, so a stopped export leaves no half dataset.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from lapdrake import contract
from lapdrake.atomic_files import replacing_folder

CODEBASE_VERSION = "v3.0"
VIDEO_KEY = "observation.images.endoscope"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
TASKS_PATH = "meta/tasks.parquet"
DEFAULT_TASK = "laparoscopic appendectomy: grasp and lift the appendix, then cut it with energy"
ROBOT_TYPE = "lapdrake_bimanual_laparoscopic"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
# LeRobot's defaults for chunk size and file sizes (lerobot.datasets.utils); this export writes one file
# of each kind, which every LeRobot reader accepts whatever its size (paths come from the episodes table).
CHUNKS_SIZE, DATA_FILES_MB, VIDEO_FILES_MB = 1000, 100, 200
TIP_FIELDS = ("roll", "depression", "heading", "depth")


@dataclasses.dataclass
class LeRobotExport:
    """What `export_lerobot` wrote: the dataset root, its size, and the episodes left out (name, reason)."""

    root: Path
    episodes: int
    frames: int
    fps: int
    skipped: list


def _pyarrow():
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ModuleNotFoundError as e:
        raise ModuleNotFoundError("the LeRobot export needs pyarrow: pip install 'lapdrake[lerobot]'",
                                  name=e.name) from e
    return pa, pq


def _features(fps: int, height: int, width: int) -> dict:
    action_names = [f"{name}@{j}" for j in range(contract.CHUNK_LENGTH) for name in contract.ACTION_NAMES]

    def vector(dtype, names):
        return {"dtype": dtype, "shape": [len(names)], "names": list(names), "fps": fps}

    def scalar(dtype):
        return {"dtype": dtype, "shape": [1], "names": None, "fps": fps}

    return {
        VIDEO_KEY: {"dtype": "video", "shape": [height, width, 3], "names": ["height", "width", "channels"],
                    "info": {"video.height": height, "video.width": width, "video.codec": "mpeg4",
                             "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": fps,
                             "video.channels": 3, "has_audio": False}},
        "observation.state": vector("float32", contract.OBS_NAMES),
        "action": vector("float32", action_names),
        "observation.phase": scalar("int64"),
        "observation.timing": vector("float32", ("phase_fraction", "time_to_boundary")),
        "tip_state": vector("float32", [f"{arm}.{f}" for arm in contract.ARMS for f in TIP_FIELDS]),
        "camera_time_s": scalar("float64"),
        "valid": scalar("bool"),
        "timestamp": scalar("float32"),
        "frame_index": scalar("int64"),
        "episode_index": scalar("int64"),
        "index": scalar("int64"),
        "task_index": scalar("int64"),
    }


def _stats(values: np.ndarray) -> dict:
    """LeRobot's per-feature statistics of (n, d) values (or (n, 3) pixels in [0, 1], shaped (3, 1, 1))."""
    values = np.asarray(values, np.float64)
    # Over the finite values of each dimension: the NaN rows of an invalid frame (no samples around it)
    # would make every statistic NaN. `count` stays the number of frames, as LeRobot counts. A dimension
    # with no finite value at all stays NaN, and export_lerobot refuses to write it.
    finite = np.isfinite(values)
    safe = np.where(finite, values, np.nan)
    if np.all(finite.any(0)):
        stats = {"min": np.nanmin(safe, 0), "max": np.nanmax(safe, 0), "mean": np.nanmean(safe, 0),
                 "std": np.nanstd(safe, 0)}
        quantiles = {f"q{int(round(q * 100)):02d}": np.nanquantile(safe, q, axis=0) for q in QUANTILES}
    else:
        nan = np.full(values.shape[1:], np.nan)
        stats = {k: nan for k in ("min", "max", "mean", "std")}
        quantiles = {f"q{int(round(q * 100)):02d}": nan for q in QUANTILES}
    return stats | {"count": np.array([len(values)])} | quantiles


def _image_stats(frames: np.ndarray) -> dict:
    """Per-channel statistics of uint8 RGB frames on [0, 1], shaped (3, 1, 1) as LeRobot stores them."""
    # LeRobot samples frames and downsizes them (to ~150 px) for image statistics; so does this: at most
    # ~25 frames per episode, every 4th pixel each way.
    sampled = frames[::max(1, len(frames) // 25)]
    stats = _stats(sampled[:, ::4, ::4].reshape(-1, 3) / 255.0)
    stats = {k: v.reshape(3, 1, 1) for k, v in stats.items() if k != "count"}
    return stats | {"count": np.array([len(sampled)])}


def _merge_stats(per_episode: list[dict]) -> dict:
    """Dataset statistics from per-episode ones (count-weighted mean and pooled variance, as LeRobot's
    aggregate_stats; quantiles as the count-weighted mean of the episodes' quantiles)."""
    counts = np.array([s["count"][0] for s in per_episode], np.float64)
    w = counts / counts.sum()

    def weighted(key):
        return sum(wi * s[key] for wi, s in zip(w, per_episode))

    mean = weighted("mean")
    var = sum(wi * (s["std"] ** 2 + (s["mean"] - mean) ** 2) for wi, s in zip(w, per_episode))
    merged = {"min": np.min([s["min"] for s in per_episode], axis=0),
              "max": np.max([s["max"] for s in per_episode], axis=0),
              "mean": mean, "std": np.sqrt(var), "count": np.array([int(counts.sum())])}
    for key in per_episode[0]:
        if key.startswith("q"):
            merged[key] = weighted(key)
    return merged


def _frame_rate(t: np.ndarray, name: str) -> int | None:
    if len(t) < 2:
        return None
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        raise ValueError(f"{name}: camera times do not increase")
    return int(round(1.0 / dt))


def _compensation(data, name: str, fallback) -> dict:
    if "compensation" in data.files:
        from lapdrake.corpus.checks import loads_bounded
        record = loads_bounded(str(data["compensation"]), f"{name}: compensation")
        if not isinstance(record, dict) or not isinstance(record.get("shift_ms"), dict):
            raise ValueError(f"{name}: the compensation record is not a lapdrake compensation record")
        return record
    if fallback is None:
        raise ValueError(f"{name}: the npz does not say which latency compensation made it (written before "
                         "lapdrake recorded it): export it again with `lapdrake replay --export`, or pass "
                         "--latency TABLE (the table it was made with)")
    return fallback


def _reading(data) -> dict:
    """The npz's `reading` record (what the corpus reader repaired), {} for an older export."""
    if "reading" not in data.files:
        return {}
    from lapdrake.corpus.checks import loads_bounded
    from lapdrake.corpus.episode import CorpusError
    try:
        value = loads_bounded(str(data["reading"]), "reading")
    except CorpusError:
        return {}
    return value if isinstance(value, dict) else {}


def _fixed_list(pa, values: np.ndarray, dtype):
    values = np.ascontiguousarray(values)
    flat = pa.array(values.reshape(-1), type=dtype)
    return pa.FixedSizeListArray.from_arrays(flat, values.shape[1])


def _write_tasks(pa, pq, path: Path, tasks: list[str]):
    """tasks.parquet as pandas writes a DataFrame indexed by "task" (LeRobot reads it with pandas)."""
    table = pa.table({"task_index": pa.array(np.arange(len(tasks)), pa.int64()),
                      "task": pa.array(tasks, pa.string())})
    pandas_meta = {"index_columns": ["task"], "column_indexes": [], "pandas_version": "2.2.0",
                   "creator": {"library": "pyarrow", "version": pa.__version__},
                   "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                                "numpy_type": "int64", "metadata": None},
                               {"name": "task", "field_name": "task", "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": None}]}
    table = table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})
    pq.write_table(table, path)


def export_lerobot(pairs_dir: str | os.PathLike, out: str | os.PathLike, *, task: str = DEFAULT_TASK,
                   image_size: tuple[int, int] = (contract.IMAGE_WIDTH, contract.IMAGE_HEIGHT),
                   latency_table=None, invert_lag: bool = False, overwrite: bool = False,
                   progress: bool = False) -> LeRobotExport:
    """Writes the LeRobotDataset v3.0 at `out` from the training-pair npz files under `pairs_dir`.

    image_size: (width, height) of the stored video. latency_table: only for npz files written before
    they recorded their compensation (then assumed to be this table, with `invert_lag`). Raises
    FileNotFoundError (no npz), FileExistsError (`out` is not empty and not `overwrite`), ValueError
    (episodes at different frame rates, an unreadable npz), ModuleNotFoundError (no pyarrow).
    """
    import sys

    import cv2
    from tqdm import tqdm

    from lapdrake.corpus.export import compensation_record
    from lapdrake.learning.dataset import episode_paths, load_episode

    from lapdrake.corpus.checks import refuse_overlap
    from lapdrake.corpus.episode import CorpusError

    pa, pq = _pyarrow()
    pairs_dir, out = Path(pairs_dir), Path(out)
    refuse_overlap("--out", out, [pairs_dir])  # replacing the dataset must never replace the pairs
    paths = episode_paths(pairs_dir)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} is not empty (pass --overwrite to replace it)")
    fallback = compensation_record(latency_table, invert_lag) if latency_table is not None else None
    width, height = int(image_size[0]), int(image_size[1])

    with replacing_folder(out) as tmp:  # the dataset appears whole or not at all
        video_path = tmp / VIDEO_PATH.format(video_key=VIDEO_KEY, chunk_index=0, file_index=0)
        video_path.parent.mkdir(parents=True)
        (tmp / "meta/episodes/chunk-000").mkdir(parents=True)
        (tmp / "data/chunk-000").mkdir(parents=True)
        writer, fps, columns, episodes, ep_stats, compensations = None, None, [], [], [], []
        skipped, total, jitter_ms, any_tip_state = [], 0, 0.0, False
        for path in tqdm(paths, desc="export", unit="episode", file=sys.stderr, disable=not progress):
            name = path.relative_to(pairs_dir).with_suffix("").as_posix() if pairs_dir.is_dir() else path.stem
            try:  # one bad file is a verdict (skipped, named, in info.json), never the end of the export
                episode = load_episode(path, height, width)  # checks the file first (lapdrake.corpus.checks)
                with np.load(path, allow_pickle=False) as data:
                    compensation = _compensation(data, name, fallback)
                    tip_state = np.asarray(data["tip_state"], np.float32) if "tip_state" in data.files else None
                    reading = _reading(data)
            except (ValueError, OSError, KeyError, CorpusError) as e:
                if "latency compensation made it" in str(e):
                    raise
                skipped.append((name, str(e).removeprefix(f"{path}: ")))
                continue
            n = len(episode)
            if n == 0:
                skipped.append((name, "no frames"))
                continue
            any_tip_state |= tip_state is not None
            if not np.any(episode.valid):
                skipped.append((name, f"no valid row among its {n} (observations or actions not finite)"))
                continue
            rate = _frame_rate(episode.t, name)
            if fps is None:
                fps = rate
            elif rate is not None and rate != fps:
                skipped.append((name, f"camera at {rate} fps, earlier episodes at {fps} fps (a LeRobot dataset "
                                      "has one frame rate: export them separately)"))
                continue
            if writer is None:
                if fps is None:
                    raise ValueError(f"{name}: one frame cannot give the camera's frame rate")
                writer = cv2.VideoWriter(str(video_path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps),
                                         (width, height))
                if not writer.isOpened():
                    raise OSError(f"OpenCV cannot write {video_path}")
            for rgb in episode.frames:
                writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            k = len(episodes)
            t_nominal = np.arange(n) / fps
            camera_t = episode.t - episode.t[0]
            jitter_ms = max(jitter_ms, float(1e3 * np.max(np.abs(camera_t - t_nominal))))
            tip = (tip_state.reshape(n, -1) if tip_state is not None
                   else np.full((n, len(contract.ARMS) * len(TIP_FIELDS)), np.nan, np.float32))
            cols = {"observation.state": episode.obs, "action": episode.actions.reshape(n, -1),
                    "observation.phase": episode.phase, "observation.timing": episode.timing,
                    "tip_state": tip, "camera_time_s": episode.t, "valid": episode.valid,
                    "timestamp": t_nominal.astype(np.float32), "frame_index": np.arange(n),
                    "episode_index": np.full(n, k), "index": total + np.arange(n), "task_index": np.zeros(n)}
            columns.append(cols)
            stats = {key: _stats(np.asarray(v, np.float64).reshape(n, -1)) for key, v in cols.items()}
            stats[VIDEO_KEY] = _image_stats(episode.frames)
            ep_stats.append(stats)
            index = next((i for i, c in enumerate(compensations) if c["record"] == compensation), None)
            if index is None:
                compensations.append({"record": compensation, "episodes": []})
                index = len(compensations) - 1
            compensations[index]["episodes"].append(k)
            from_s = total / fps
            episodes.append({"episode_index": k, "tasks": [task], "length": n,
                             "data/chunk_index": 0, "data/file_index": 0,
                             "dataset_from_index": total, "dataset_to_index": total + n,
                             f"videos/{VIDEO_KEY}/chunk_index": 0, f"videos/{VIDEO_KEY}/file_index": 0,
                             f"videos/{VIDEO_KEY}/from_timestamp": from_s,
                             f"videos/{VIDEO_KEY}/to_timestamp": from_s + n / fps,
                             "meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0,
                             "lapdrake/episode": name, "lapdrake/compensation_index": index,
                             "lapdrake/repairs": "; ".join(reading.get("repairs", [])),
                             **{f"lapdrake/shift_ms/{c}": float(v) for c, v in compensation["shift_ms"].items()}})
            total += n
        if writer is not None:
            writer.release()
        if not episodes:
            first = f" (first: {skipped[0][0]}: {skipped[0][1]})" if skipped else ""
            raise ValueError(f"no episode under {pairs_dir} has frames and a valid row{first}")

        features = _features(fps, height, width)
        _write_data(pa, pq, tmp / DATA_PATH.format(chunk_index=0, file_index=0), columns, features)
        _write_episodes(pa, pq, tmp / EPISODES_PATH, episodes, ep_stats)
        _write_tasks(pa, pq, tmp / TASKS_PATH, [task])
        stats = {key: _merge_stats([s[key] for s in ep_stats]) for key in ep_stats[0]}
        # tip_state of pairs written before they kept it is NaN by design (absent, not invalid).
        absent = {"tip_state"} if not any_tip_state else set()
        not_finite = [key for key, st in stats.items() if key not in absent | {VIDEO_KEY} and not all(
            np.all(np.isfinite(np.asarray(v, np.float64))) for v in st.values())]
        if not_finite:  # a statistic is never written as NaN
            raise ValueError(f"{pairs_dir}: the statistics of {', '.join(not_finite)} are not finite on the valid "
                             "rows (NaN in the exported pairs)")
        (tmp / "meta/stats.json").write_text(json.dumps(
            {key: {s: np.asarray(v).tolist() for s, v in st.items()} for key, st in stats.items()}, indent=2))
        info = {"codebase_version": CODEBASE_VERSION, "robot_type": ROBOT_TYPE, "fps": fps,
                "features": features, "total_episodes": len(episodes), "total_frames": total,
                "total_tasks": 1, "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILES_MB,
                "video_files_size_in_mb": VIDEO_FILES_MB, "data_path": DATA_PATH, "video_path": VIDEO_PATH,
                "splits": {"train": f"0:{len(episodes)}"},
                "lapdrake": _lapdrake_info(compensations, jitter_ms) | {
                    "skipped": [{"episode": name, "reason": reason} for name, reason in skipped],
                    "valid_frames": int(sum(int(np.sum(c["valid"])) for c in columns))}}
        (tmp / "meta/info.json").write_text(json.dumps(info, indent=4))
    return LeRobotExport(out, len(episodes), total, fps, skipped)


def _lapdrake_info(compensations: list, jitter_ms: float) -> dict:
    return {
        "what": "lapdrake training pairs: latency-matched instrument-logger observations and 16-step action "
                "chunks on the endoscope image clock (lapdrake.corpus.export)",
        "clock": "endoscope image capture time: every logger channel was rewound by its own latency and "
                 "interpolated onto it (UMI's sample-ahead rule); a channel's value for an image is its "
                 "signal at host time image_stamp + shift_ms",
        "compensation": [{"episodes": c["episodes"], **c["record"]} for c in compensations],
        "action_chunk": {"shape": [contract.CHUNK_LENGTH, len(contract.ACTION_NAMES)],
                         "names": list(contract.ACTION_NAMES), "step_period_s": 1.0 / contract.ACTION_RATE_HZ,
                         "anchor": "step 0 = this frame (the newest observation); tip deltas in its tool frame"},
        "phases": list(contract.PHASES),
        "max_clock_jitter_ms": jitter_ms,
    }


def _write_data(pa, pq, path: Path, columns: list, features: dict):
    arrays = {}
    for key, ft in features.items():
        if ft["dtype"] == "video":
            continue
        values = np.concatenate([np.asarray(c[key]) for c in columns])
        dtype = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(), "bool": pa.bool_()}[ft["dtype"]]
        np_dtype = {"float32": np.float32, "float64": np.float64, "int64": np.int64, "bool": bool}[ft["dtype"]]
        values = values.astype(np_dtype)
        arrays[key] = (pa.array(values.reshape(-1), dtype) if ft["shape"] == [1]
                       else _fixed_list(pa, values.reshape(len(values), -1), dtype))
    pq.write_table(pa.table(arrays), path, compression="snappy")


def _write_episodes(pa, pq, path: Path, episodes: list, ep_stats: list):
    rows = [dict(e) for e in episodes]
    for row, stats in zip(rows, ep_stats):
        for key, st in stats.items():
            for s, v in st.items():
                row[f"stats/{key}/{s}"] = np.asarray(v).tolist()
    table = pa.Table.from_pylist(rows)
    pq.write_table(table, path, compression="snappy")
