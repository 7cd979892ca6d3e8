"""Synthetic training episodes in the `lapdrake replay --export` layout, for tests and benchmarks.

One episode folder per episode, `episode.npz` inside (and `camera.mp4` beside it when the frames go to a
video instead of the npz). The content is a caricature of the appendectomy with the structure the learning
code must pick up: four phases in order, a left-jaw closure at the end of the grasp approach, a right-jaw
closure and an energised interval in the cut, smooth tip motion, and endoscope frames in which two tool
blobs move with the tips and a tint shows the phase.
"""

from __future__ import annotations

import dataclasses
import os
import pathlib

import cv2
import numpy as np

from lapdrake import contract

FRAME_RATE_HZ = 10.0
_DT_ACTION = 1.0 / contract.ACTION_RATE_HZ
_PHASE_TINTS = np.array([[40, 10, 10], [10, 40, 10], [10, 10, 40], [40, 40, 10]], np.uint8)


@dataclasses.dataclass(frozen=True)
class SyntheticEpisode:
    t: np.ndarray
    frame_index: np.ndarray
    frames: np.ndarray
    obs: np.ndarray
    actions: np.ndarray
    phase: np.ndarray
    phase_fraction: np.ndarray
    time_to_boundary: np.ndarray


def make_episode(seed: int, num_frames: int = 60, frame_rate_hz: float = FRAME_RATE_HZ,
                 height: int = contract.IMAGE_HEIGHT, width: int = contract.IMAGE_WIDTH,
                 energy: bool = True) -> SyntheticEpisode:
    """One synthetic episode of `num_frames` camera frames at `frame_rate_hz`."""
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames) / frame_rate_hz
    duration = num_frames / frame_rate_hz
    # Phase boundaries: four contiguous phases with jittered lengths.
    weights = rng.uniform(0.8, 1.2, size=4)
    bounds = np.concatenate([[0.0], np.cumsum(weights) / weights.sum() * duration])

    def phase_of(time):
        return np.clip(np.searchsorted(bounds, time, side="right") - 1, 0, 3)

    freq = rng.uniform(0.2, 0.4, size=(2, 4))
    amp = np.array([0.02, 0.02, 0.015, 0.4])  # m, m, m, rad
    offset = rng.uniform(0, 2 * np.pi, size=(2, 4))

    def tip(time):  # (..., 2 arms, 4) = x, y, z, roll
        time = np.clip(time, 0.0, duration)[..., None, None]
        return amp * np.sin(2 * np.pi * freq * time + offset)

    def jaw(time):  # (..., 2): left closes after the grasp approach, right during the cut
        time = np.clip(time, 0.0, duration)
        left = np.where(time >= bounds[1], 0.05, 0.9)
        right = np.where(time >= bounds[3] + 0.2 * (bounds[4] - bounds[3]), 0.05, 0.9)
        return np.stack([left, right], axis=-1)

    def energy_of(time):
        time = np.clip(time, 0.0, duration)
        start = bounds[3] + 0.4 * (bounds[4] - bounds[3])
        stop = bounds[3] + 0.7 * (bounds[4] - bounds[3])
        return ((time >= start) & (time < stop)).astype(float) if energy else np.zeros_like(time)

    future = t[:, None] + _DT_ACTION * np.arange(contract.CHUNK_LENGTH)[None, :]  # (N, 16)
    poses = tip(future)  # (N, 16, 2, 4)
    deltas = poses - poses[:, :1]
    jaws = jaw(future)  # (N, 16, 2)
    actions = np.zeros((num_frames, contract.CHUNK_LENGTH, len(contract.ACTION_NAMES)))
    for arm in range(2):
        actions[:, :, 5 * arm:5 * arm + 4] = deltas[:, :, arm]
        actions[:, :, 5 * arm + 4] = jaws[:, :, arm]
    actions[:, :, 10] = energy_of(future)

    now = tip(t)  # (N, 2, 4)
    roll = now[..., 3]
    depression = 0.6 + 5.0 * now[..., 2]
    depth_norm = 0.5 + 10.0 * now[..., 0]
    obs = np.stack([np.cos(roll), np.sin(roll), depression, depth_norm], axis=-1).reshape(num_frames, 8)

    phase = phase_of(t)
    start, end = bounds[phase], bounds[phase + 1]
    fraction = (t - start) / (end - start)
    time_to_boundary = (end - t) / duration

    frames = np.empty((num_frames, height, width, 3), np.uint8)
    for i in range(num_frames):
        image = np.full((height, width, 3), 60, np.uint8) + _PHASE_TINTS[phase[i]]
        for arm, color in enumerate(((230, 200, 60), (60, 200, 230))):
            u = int(width * (0.3 + 0.4 * arm + 8.0 * now[i, arm, 0]))
            v = int(height * (0.5 + 8.0 * now[i, arm, 1]))
            radius = int(8 + 4 * jaw(t[i])[arm])
            cv2.circle(image, (u, v), radius, color, thickness=-1)
        frames[i] = image
    return SyntheticEpisode(t=t, frame_index=np.arange(num_frames), frames=frames,
                            obs=obs.astype(np.float32), actions=actions.astype(np.float32),
                            phase=phase.astype(np.int64), phase_fraction=fraction.astype(np.float32),
                            time_to_boundary=time_to_boundary.astype(np.float32))


def write_episode(folder: str | os.PathLike, episode: SyntheticEpisode, frames_in_npz: bool = True,
                  ) -> pathlib.Path:
    """Writes `folder/episode.npz` (and `folder/camera.mp4` when the frames go to a video)."""
    folder = pathlib.Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    arrays = dict(t=episode.t, frame_index=episode.frame_index, obs=episode.obs,
                  obs_names=np.array(contract.OBS_NAMES), actions=episode.actions,
                  action_names=np.array(contract.ACTION_NAMES), phase=episode.phase,
                  phase_fraction=episode.phase_fraction, time_to_boundary=episode.time_to_boundary)
    if frames_in_npz:
        arrays["frames"] = episode.frames
    else:
        height, width = episode.frames.shape[1:3]
        writer = cv2.VideoWriter(str(folder / "camera.mp4"), cv2.VideoWriter_fourcc(*"mp4v"),
                                 FRAME_RATE_HZ, (width, height))
        for frame in episode.frames:
            writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
        writer.release()
    path = folder / "episode.npz"
    np.savez_compressed(path, **arrays)
    return path


def write_corpus(root: str | os.PathLike, num_episodes: int = 6, num_frames: int = 60,
                 frames_in_npz: bool = True, seed: int = 0, **kwargs) -> list[pathlib.Path]:
    """Writes `root/episode_XXXX/episode.npz` for `num_episodes` episodes; returns the npz paths."""
    return [write_episode(pathlib.Path(root) / f"episode_{i:04d}",
                          make_episode(seed * 1000 + i, num_frames=num_frames, **kwargs), frames_in_npz)
            for i in range(num_episodes)]


def tiny_config(kind: str = "small_cnn"):
    """A policy config small enough for unit tests (tiny images, tiny U-Net, few steps)."""
    from lapdrake.learning.config import (DataConfig, EncoderConfig, PolicyConfig, TrainConfig,
                                          UnetConfig)

    encoder = EncoderConfig(kind=kind, feature_dim=16, small_cnn_channels=[8, 16], keypoints=8,
                            vit_embed_dim=64, vit_depth=2, vit_num_heads=4, vit_pool_heads=4,
                            trainable_blocks=1)
    return PolicyConfig(encoder=encoder, unet=UnetConfig(down_dims=[32, 64], step_embed_dim=16, phase_embed_dim=8),
                        data=DataConfig(image_height=48, image_width=80, random_shift_px=2),
                        train=TrainConfig(steps=4, batch_size=8, warmup_steps=2, val_every=0, val_windows=16,
                                          checkpoint_every=0))
