"""Training pairs from an episode: latency-matched observations and 16-step action chunks (paper III-C).

Per endoscope frame k (camera time t_k): the observation from `compensate_frames` (the function the
LatencyCompensator runs), and the action chunk of steps j = 0 … 15 at t_k + j / ACTION_RATE_HZ, anchored
at step 0 (the newest observation, UMI's convention): per arm the tip displacement (Δx, Δy, Δz) and roll
change Δρ in the anchor's tip frame (geometry.tip_deltas_in_anchor_frame; the tip is placed on the shaft
line through a trocar at the origin — labels are invariant to it), the absolute jaw aperture, then the
right arm's absolute energy channel (the pedal, read like a zero-latency channel: at t − L_endoscope).
Chunk steps past the last frame repeat the last frame's state.

`export_arrays` returns the npz entries `lapdrake replay --export` writes and lapdrake.learning.dataset
reads: t (N,) camera time since the episode start (float64), frame_index (N,), obs (N, 8) + obs_names,
actions (N, 16, 11) + action_names, phase (N,), phase_fraction (N,), time_to_boundary (N,) (float32, as
training reads them), valid (N,), tip_state (N, 2, 4) (float64), t0_s, compensation (JSON text: the
latency table applied, whether lags were inverted, and the resulting per-channel shift in ms; see
`compensation_record`), and video (path of the episode's video relative to the npz, when it has one).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from lapdrake.contract import ACTION_NAMES, ACTION_RATE_HZ, ARMS, CHUNK_LENGTH, OBS_NAMES
from lapdrake.corpus.episode import CorpusError, Episode
from lapdrake.geometry import rotations_from_trocar, shaft_direction, tip_deltas_in_anchor_frames
from lapdrake.latency import CHANNEL_FIELDS, LatencyTable
from lapdrake.phases import phase_channels
from lapdrake.corpus.compensation import LatencyCompensatorParams, compensate_frames


def params_for_episode(episode: Episode, **overrides) -> LatencyCompensatorParams:
    """Compensator parameters with the episode's shaft lengths and IMU mount."""
    return LatencyCompensatorParams(
        shaft_length_m=tuple(episode.shaft_length_m(arm) for arm in ARMS),
        imu_mount_roll_rad=episode.imu_mount_roll_rad, **overrides)


def compensation_record(table: LatencyTable, invert_lag: bool = False) -> dict:
    """What compensation did to each channel, as plain JSON values: the latency table it applied
    (`L_ms`, `T_ms` per logger channel, the endoscope's latency, the depth calibration), whether the lags
    were inverted, and `shift_ms`: the host-time offset from an image's stamp at which each channel was
    read (LatencyTable.shift_s; the pedal, a zero-latency channel, at −endoscope_ms)."""
    shift_ms = {field: 1000.0 * table.shift_s(channel, invert_lag) for channel, field in CHANNEL_FIELDS.items()}
    shift_ms["energy"] = -float(table.endoscope_ms)
    return {"latency_table": dataclasses.asdict(table), "invert_lag": bool(invert_lag), "shift_ms": shift_ms,
            "clock": "endoscope image capture time"}


def reading_record(episode: Episode) -> dict:
    """What the reader did to the episode's files, as plain JSON values (the export's `reading` entry):
    the repairs (Hall saturation, IMU shaft axis), the IMU axis verdict per arm, where the sides came
    from, and the issues it noted that did not drop the episode."""
    axes = {arm: {k: (v if not isinstance(v, float) or np.isfinite(v) else None) for k, v in verdict.items()}
            for arm, verdict in (episode.metadata.get("imu_shaft_axis") or {}).items()}
    return {"source": str(episode.metadata.get("source", "")), "repairs": list(episode.metadata.get("repairs", ())),
            "imu_shaft_axis": axes, "side_source": str(episode.metadata.get("side_source", "")),
            "issues": list(episode.issues), "video_problem": episode.metadata.get("video_problem")}


def chunk_deltas(tip_state: np.ndarray) -> np.ndarray:
    """(N, 16, 4) anchor-frame (Δx, Δy, Δz, Δρ) of one arm's chunk tip states (N, 16, 4), anchor = step 0.

    geometry.tip_deltas_in_anchor_frames with the tips placed on the shaft line through a trocar at the
    origin (geometry.tip_pose_from_trocar, batched over all anchors).
    """
    roll, depression, heading, depth = np.moveaxis(tip_state, -1, 0)
    p_WE = depth[..., None] * shaft_direction(depression, heading)
    R_WE_anchor = rotations_from_trocar(roll[:, 0], depression[:, 0], heading[:, 0])
    return tip_deltas_in_anchor_frames(R_WE_anchor, p_WE[:, 0], p_WE, roll, roll[:, 0])


def export_arrays(episode: Episode, table: LatencyTable, params: LatencyCompensatorParams | None = None,
                  out_dir: str | Path | None = None) -> dict:
    """The npz entries of one episode (see the module docstring). Raises CorpusError if unlabelled."""
    if episode.phase_boundaries_s is None:
        raise CorpusError("missing phase labels")
    params = params or params_for_episode(episode)
    t = np.asarray(episode.frame_times_s, float)
    n = len(t)
    if n == 0:
        raise CorpusError("truncated: no camera frames")
    t_chunk = np.minimum(t[:, None] + np.arange(CHUNK_LENGTH) / ACTION_RATE_HZ, t[-1])
    obs, tip_state, jaw, _, valid = compensate_frames(episode.loggers, t_chunk.reshape(-1), table, params)
    obs = obs.reshape(n, CHUNK_LENGTH, -1)[:, 0]
    tip_state = tip_state.reshape(n, CHUNK_LENGTH, len(ARMS), 4)
    jaw = jaw.reshape(n, CHUNK_LENGTH, len(ARMS))
    per_arm = [np.concatenate([chunk_deltas(tip_state[:, :, a]), jaw[:, :, a, None]], axis=-1)
               for a in range(len(ARMS))]
    energy = episode.pedal_at(t_chunk - table.endoscope_ms / 1000.0)[..., None]
    actions = np.concatenate(per_arm + [energy], axis=-1)
    phase, fraction, to_boundary = phase_channels(t, episode.phase_boundaries_s)
    t0 = episode.start_time_s
    arrays = {
        "t": t - t0, "t0_s": np.float64(t0), "frame_index": np.arange(n, dtype=np.int64),
        "obs": obs.astype(np.float32), "obs_names": np.array(OBS_NAMES), "actions": actions.astype(np.float32),
        "action_names": np.array(ACTION_NAMES), "phase": phase.astype(np.int64),
        "phase_fraction": fraction.astype(np.float32), "time_to_boundary": to_boundary.astype(np.float32),
        "valid": valid.reshape(n, CHUNK_LENGTH)[:, 0] & np.all(np.isfinite(actions), axis=(1, 2)),
        "tip_state": tip_state[:, 0],
        "compensation": np.array(json.dumps(compensation_record(table, params.align.invert_lag))),
        "reading": np.array(json.dumps(reading_record(episode))),
    }
    if episode.video_path is not None:
        video = Path(episode.video_path)
        arrays["video"] = np.array(os.path.relpath(video, out_dir) if out_dir is not None else str(video))
    return arrays


def export_path(out_dir: str | Path, episode_name: str) -> Path:
    """OUT/<episode name>.npz; a `corpus/episode` name becomes a subfolder (order preserved).

    The name comes from a corpus's own folders and metadata, so it is distrusted: an absolute name, a
    `..` component or anything that would resolve outside OUT raises CorpusError."""
    out_dir = Path(out_dir)
    parts = Path(episode_name).parts
    if not parts or Path(episode_name).is_absolute() or any(p in ("..", ".", "") for p in parts):
        raise CorpusError(f"episode name {episode_name!r} cannot name a file inside the export folder")
    path = out_dir / f"{episode_name}.npz"
    if not path.resolve().is_relative_to(out_dir.resolve()):
        raise CorpusError(f"episode name {episode_name!r} resolves outside the export folder {out_dir}")
    return path


def write_npz_atomically(out_path: str | Path, arrays: dict) -> Path:
    """np.savez to a temporary name beside `out_path`, then renamed: a stopped export never leaves a
    half-written .npz that training would read."""
    from lapdrake.atomic_files import replacing
    with replacing(out_path) as tmp, open(tmp, "wb") as f:
        np.savez(f, **arrays)
    return Path(out_path)


def export_episode(episode: Episode, table: LatencyTable, out_path: str | Path,
                   params: LatencyCompensatorParams | None = None) -> Path:
    """Writes the episode's training pairs to out_path; raises CorpusError when no frame has a valid
    observation (nothing to train on, e.g. every stream missing around the clip)."""
    out_path = Path(out_path)
    arrays = export_arrays(episode, table, params, out_dir=out_path.parent)
    if not np.any(arrays["valid"]):
        raise CorpusError(f"no frame of {len(arrays['valid'])} has a valid observation")
    return write_npz_atomically(out_path, arrays)
