"""Training windows from exported episodes, and the normaliser stored with the weights.

Input: one `.npz` per episode as `lapdrake replay --export` writes it (`t`, `frame_index`, `obs` +
`obs_names`, `actions` + `action_names`, `phase`, `phase_fraction`, `time_to_boundary`, optionally
`frames` (N, 192, 320, 3) uint8). Without `frames`, the episode's `camera.mp4` is decoded with OpenCV at
`frame_index` (looked up as the npz's `video` entry, then `camera.mp4` beside the npz, then in a folder
named after the npz).

A window at sample `i` holds the `n_obs` observations at camera times `t_i - k * obs_dt_s`
(k = n_obs-1 .. 0, each the latest sample at or before that time, clamped to the first), their frames,
the 16-step action chunk of sample `i` (anchored at the newest observation, UMI's convention), the phase
ordinal of sample `i` and its two timing channels.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import typing

import cv2
import numpy as np
import torch
from torch import nn

from lapdrake import contract
from lapdrake.learning.config import DataConfig

NUM_PHASES = len(contract.PHASES)
OBS_DIM = len(contract.OBS_NAMES)
ACTION_DIM = len(contract.ACTION_NAMES)
TIMING_DIM = 2


@dataclasses.dataclass
class Episode:
    """One episode in memory; frames already resized to the configured encoder input (uint8 RGB)."""

    name: str
    t: np.ndarray  # (N,) camera time, s
    frames: np.ndarray  # (N, H, W, 3) uint8
    obs: np.ndarray  # (N, 8)
    actions: np.ndarray  # (N, 16, 11)
    phase: np.ndarray  # (N,) int 0..3
    timing: np.ndarray  # (N, 2): phase_fraction, time_to_boundary
    valid: np.ndarray  # (N,) bool

    def __len__(self) -> int:
        return len(self.t)


def resize_rgb(rgb: np.ndarray, height: int, width: int) -> np.ndarray:
    """The one image resize used by training and inference (area filter, uint8 RGB in and out)."""
    rgb = np.asarray(rgb)
    if rgb.shape[:2] == (height, width):
        return np.ascontiguousarray(rgb, dtype=np.uint8)
    return cv2.resize(rgb, (width, height), interpolation=cv2.INTER_AREA).astype(np.uint8)


def episode_paths(data_dir: str | os.PathLike) -> list[pathlib.Path]:
    """The episode files under `data_dir` in recording order (sorted relative file names)."""
    root = pathlib.Path(data_dir)
    if root.is_file():
        return [root]
    paths = sorted(root.rglob("*.npz"), key=lambda p: p.relative_to(root).as_posix())
    if not paths:
        raise FileNotFoundError(f"no episode .npz files under {root}")
    return paths


def split_train_val(items: typing.Sequence, val_fraction: float = 0.05):
    """The last `val_fraction` of `items` (in recording order), at least one, is the validation set.

    With a single item, it serves as both (nothing else can be held out).
    """
    items = list(items)
    if len(items) == 1:
        return items, items
    n_val = max(1, int(round(val_fraction * len(items))))
    n_val = min(n_val, len(items) - 1)
    return items[:-n_val], items[-n_val:]


def _find_video(path: pathlib.Path, data) -> pathlib.Path:
    candidates = []
    if "video" in data.files:
        candidates.append(path.parent / str(data["video"]))
    candidates += [path.parent / "camera.mp4", path.with_suffix("") / "camera.mp4"]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    raise FileNotFoundError(f"{path}: no `frames` array and no video among {[str(c) for c in candidates]}")


def decode_video_frames(video: str | os.PathLike, frame_index: np.ndarray, height: int, width: int
                        ) -> np.ndarray:
    """Decodes the frames `frame_index` of `video` (an mp4 or a lapdrake MCAP recording; RGB, resized),
    in increasing index order so an mp4 is read once, forward; the decoder downsizes each wanted frame
    once (a 4K clip is never converted at full size) and skips the others without converting them."""
    from lapdrake.corpus.video import open_frames
    wanted = np.asarray(frame_index, dtype=np.int64)
    out = np.empty((len(wanted), height, width, 3), np.uint8)
    frames = open_frames(video, (width, height))
    order = np.argsort(wanted, kind="stable")
    try:
        for k, rgb in zip(order, frames.frames(wanted[order])):
            if rgb is None:
                raise ValueError(f"{video}: frame {wanted[k]} requested but the video has {len(frames)}")
            out[k] = resize_rgb(rgb, height, width)
    finally:
        frames.close()
    return out


def _check_names(path, data, key, expected):
    if key in data.files:
        names = tuple(str(n) for n in data[key])
        if names != tuple(expected):
            raise ValueError(f"{path}: {key} {names} differ from the contract's {tuple(expected)}")


def load_episode(path: str | os.PathLike, height: int, width: int) -> Episode:
    """One exported episode (`lapdrake replay --export`); a file that is not one is a ValueError naming it
    (a cut or foreign .npz, a missing key, arrays of the wrong shape)."""
    import zipfile

    from lapdrake.corpus.checks import npz_claims_problem, regular_file
    from lapdrake.corpus.episode import CorpusError

    path = pathlib.Path(path)
    try:
        regular_file(path)
        problem = npz_claims_problem(path)
        if problem:
            raise ValueError(problem)
        return _load_episode(path, height, width)
    except CorpusError as e:
        raise ValueError(str(e)) from None
    except (OSError, EOFError, KeyError, zipfile.BadZipFile, ValueError, MemoryError, TypeError, IndexError,
            cv2.error) as e:  # arrays of the wrong kind reach numpy and OpenCV as these
        if str(path) in str(e):
            raise
        reason = f"{type(e).__name__}: {e}".splitlines()[0][:160]
        if "pickle" in reason:  # numpy's advice to load it unsafely is not passed on (it would run code)
            reason = "not an .npz archive of arrays"
        raise ValueError(f"{path}: not a readable exported episode ({reason})") from None


def _load_episode(path: pathlib.Path, height: int, width: int) -> Episode:
    with np.load(path, allow_pickle=False) as data:
        _check_names(path, data, "obs_names", contract.OBS_NAMES)
        _check_names(path, data, "action_names", contract.ACTION_NAMES)
        t = np.asarray(data["t"], dtype=np.float64)
        n = len(t)
        obs = np.asarray(data["obs"], dtype=np.float32).reshape(n, OBS_DIM)
        actions = np.asarray(data["actions"], dtype=np.float32).reshape(n, contract.CHUNK_LENGTH, ACTION_DIM)
        phase = np.asarray(data["phase"]).astype(np.int64).reshape(n)
        timing = np.stack([np.asarray(data["phase_fraction"], np.float32).reshape(n),
                           np.asarray(data["time_to_boundary"], np.float32).reshape(n)], axis=1)
        valid = (np.asarray(data["valid"], bool).reshape(n) if "valid" in data.files
                 else np.ones(n, bool))
        if "frames" in data.files:
            raw = data["frames"]
            frames = np.stack([resize_rgb(f, height, width) for f in raw]) if len(raw) else \
                np.zeros((0, height, width, 3), np.uint8)
        else:
            frame_index = np.asarray(data["frame_index"], dtype=np.int64).reshape(n)
            frames = decode_video_frames(_find_video(path, data), frame_index, height, width)
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
        steps = np.diff(t)
        raise ValueError(f"{path}: camera times t are not finite and increasing ({int(np.sum(~np.isfinite(t)))} "
                         f"not finite, {int(np.sum(steps < 0))} steps back, {int(np.sum(steps == 0))} repeats)")
    finite = (np.isfinite(obs).all(1) & np.isfinite(actions).all((1, 2)) & np.isfinite(timing).all(1)
              & (phase >= 0) & (phase < NUM_PHASES))
    return Episode(name=path.parent.name if path.name == "episode.npz" else path.stem, t=t,
                   frames=frames, obs=obs, actions=actions, phase=np.clip(phase, 0, NUM_PHASES - 1),
                   timing=timing, valid=valid & finite)


def load_episodes(paths: typing.Iterable[str | os.PathLike], config: DataConfig) -> list[Episode]:
    """The episodes of `paths`, resized as `config` says; with `config.relabel_arm_response` their tip
    actions relabelled through the inverse of the FR3's response (lapdrake.learning.arm_relabel)."""
    return [_load_as_configured(p, config) for p in paths]


def _load_as_configured(path: str | os.PathLike, config) -> Episode:
    """One episode as `config` (a DataConfig or a PhaseConfig) reads it: resized, and relabelled when
    the config says `relabel_arm_response` (a PhaseConfig has no actions to relabel)."""
    episode = load_episode(path, config.image_height, config.image_width)
    if getattr(config, "relabel_arm_response", False):
        episode = relabel_episode(episode, path, config)
    return episode


def relabel_episode(episode: Episode, path: str | os.PathLike, config: DataConfig) -> Episode:
    """`episode` (loaded from `path`) with its tip actions relabelled from the npz's `tip_state`."""
    from lapdrake.learning.arm_relabel import relabel_actions

    with np.load(path, allow_pickle=False) as data:
        if "tip_state" not in data.files:
            raise ValueError(f"{path}: data.relabel_arm_response needs the episode's `tip_state` "
                             "(export it again with lapdrake replay --export)")
        tip_state = np.asarray(data["tip_state"], float).reshape(len(episode), len(contract.ARMS), 4)
    actions = relabel_actions(episode.t, tip_state, episode.actions, config.arm_delay_s, config.arm_lag_s,
                              config.relabel_derivative_span_s).astype(np.float32)
    valid = episode.valid & np.isfinite(actions).all((1, 2))
    return dataclasses.replace(episode, actions=actions, valid=valid)


def _no_valid_row(episode: Episode) -> str | None:
    if not np.any(episode.valid):
        return f"no valid row among its {len(episode)} (observations or actions not finite)"
    return None


def load_episodes_reporting(paths: typing.Iterable[str | os.PathLike], config,
                            unusable: typing.Callable[[Episode], str | None] = _no_valid_row,
                            ) -> tuple[list[Episode], list[tuple[str, str]]]:
    """The readable episodes that `unusable` finds nothing wrong with (default: at least one valid row),
    and (file, reason) for each one left out: one bad file is a verdict, never the end of the batch.
    `config` gives the image size and, a DataConfig, whether the tip actions are relabelled through the
    FR3's response (`relabel_arm_response`: what training and the gates read)."""
    episodes, skipped = [], []
    for path in paths:
        try:
            episode = _load_as_configured(path, config)
        except (ValueError, FileNotFoundError, OSError) as e:
            skipped.append((str(path), str(e).removeprefix(f"{path}: ")))
            continue
        reason = unusable(episode)
        if reason is not None:
            skipped.append((str(path), reason))
            continue
        episodes.append(episode)
    return episodes, skipped


def history_indices(t: np.ndarray, n_obs: int, obs_dt_s: float) -> np.ndarray:
    """(N, n_obs) sample indices of each sample's observation window, oldest first, newest = itself."""
    t = np.asarray(t, dtype=np.float64)
    lags = obs_dt_s * np.arange(n_obs - 1, -1, -1)  # oldest first
    targets = t[:, None] - lags[None, :]
    # Latest sample at or before each target; a 1 ms tolerance absorbs clock jitter on the camera times.
    idx = np.searchsorted(t, targets + 1e-3, side="right") - 1
    idx = np.clip(idx, 0, len(t) - 1)
    idx[:, -1] = np.arange(len(t))
    return idx


class WindowDataset(torch.utils.data.Dataset):
    """All valid windows of a list of episodes. Items are dicts of tensors (raw, not normalised)."""

    def __init__(self, episodes: typing.Sequence[Episode], config: DataConfig):
        self.episodes = list(episodes)
        self.config = config
        self._history = [history_indices(e.t, config.n_obs, config.obs_dt_s) for e in self.episodes]
        index = [(k, i) for k, e in enumerate(self.episodes) for i in np.flatnonzero(e.valid)]
        self.index = np.array(index, dtype=np.int64).reshape(-1, 2)

    def __len__(self) -> int:
        return len(self.index)

    def window(self, item: int) -> dict[str, np.ndarray]:
        k, i = self.index[item]
        return self.window_at(int(k), int(i))

    def window_at(self, k: int, i: int) -> dict[str, np.ndarray]:
        """The window of sample `i` of episode `k` (valid or not)."""
        episode, hist = self.episodes[k], self._history[k][i]
        return dict(images=episode.frames[hist].transpose(0, 3, 1, 2),  # (n_obs, 3, H, W) uint8
                    obs=episode.obs[hist], actions=episode.actions[i], phase=np.int64(episode.phase[i]),
                    timing=episode.timing[i], time_s=np.float64(episode.t[i]))

    def __getitem__(self, item: int) -> dict[str, torch.Tensor]:
        return {key: torch.as_tensor(np.ascontiguousarray(v)) for key, v in self.window(item).items()}

    def batch(self, items: typing.Sequence[int]) -> dict[str, torch.Tensor]:
        windows = [self.window(int(i)) for i in items]
        return {key: torch.as_tensor(np.stack([w[key] for w in windows])) for key in windows[0]}


class Normalizer(nn.Module):
    """Per-dimension affine normalisation of actions, observations and timing channels.

    x_normalised = (x - offset) / scale. "minmax" maps each dimension's [min, max] on the training data
    to [-1, 1]; "meanstd" standardises. A dimension that does not vary keeps scale 1. The statistics are
    buffers, so they live in the state dict of the policy and travel inside its checkpoint.
    """

    KEYS = {"actions": ACTION_DIM, "obs": OBS_DIM, "timing": TIMING_DIM}

    def __init__(self):
        super().__init__()
        for key, dim in self.KEYS.items():
            self.register_buffer(f"{key}_offset", torch.zeros(dim))
            self.register_buffer(f"{key}_scale", torch.ones(dim))

    @staticmethod
    def fit(episodes: typing.Sequence[Episode], mode: str = "minmax") -> "Normalizer":
        normalizer = Normalizer()
        data = {"actions": np.concatenate([e.actions[e.valid].reshape(-1, ACTION_DIM) for e in episodes]),
                "obs": np.concatenate([e.obs[e.valid] for e in episodes]),
                "timing": np.concatenate([e.timing[e.valid] for e in episodes])}
        for key, values in data.items():
            values = values.astype(np.float64)
            if mode == "minmax":
                lo, hi = values.min(0), values.max(0)
                offset, scale = (hi + lo) / 2, (hi - lo) / 2
            elif mode == "meanstd":
                offset, scale = values.mean(0), values.std(0)
            else:
                raise ValueError(f"unknown normalizer mode {mode!r}")
            scale = np.where(scale > 1e-6, scale, 1.0)
            getattr(normalizer, f"{key}_offset").copy_(torch.as_tensor(offset, dtype=torch.float32))
            getattr(normalizer, f"{key}_scale").copy_(torch.as_tensor(scale, dtype=torch.float32))
        return normalizer

    def normalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return (x - getattr(self, f"{key}_offset")) / getattr(self, f"{key}_scale")

    def unnormalize(self, key: str, x: torch.Tensor) -> torch.Tensor:
        return x * getattr(self, f"{key}_scale") + getattr(self, f"{key}_offset")
