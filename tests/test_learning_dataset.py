"""Training windows from exported episode npz files (frames in the npz or decoded from camera.mp4)."""

import numpy as np
import pytest
import torch

from lapdrake import contract
from lapdrake.learning.config import DataConfig
from lapdrake.learning.dataset import (Episode, Normalizer, WindowDataset, episode_paths, history_indices,
                                       load_episode, load_episodes, split_train_val)
from lapdrake.learning.synthetic import make_episode, write_corpus, write_episode

torch.set_num_threads(1)


def write_minimal_npz(path, n=12, camera_hz=30.0, obs_names=contract.OBS_NAMES):
    """The smallest export-layout episode: camera at `camera_hz`, frames in the npz, obs = sample index."""
    rng = np.random.default_rng(0)
    t = 100.0 + np.arange(n) / camera_hz
    np.savez(path, t=t, frame_index=np.arange(n), obs=np.repeat(np.arange(n, dtype=float)[:, None], 8, 1),
             obs_names=np.array(obs_names), actions=rng.normal(size=(n, 16, 11)),
             action_names=np.array(contract.ACTION_NAMES), phase=np.minimum(np.arange(n) // 4, 3),
             phase_fraction=np.linspace(0, 1, n), time_to_boundary=np.linspace(1, 0, n),
             frames=rng.integers(0, 255, size=(n, 192, 320, 3), dtype=np.uint8))
    return path


def test_history_is_obs_dt_apart_newest_last_and_clamped_at_start():
    t = np.arange(10) / 30.0  # 30 Hz camera
    idx = history_indices(t, n_obs=2, obs_dt_s=0.1)
    assert idx.shape == (10, 2)
    np.testing.assert_array_equal(idx[:, 1], np.arange(10))
    np.testing.assert_array_equal(idx[5], [2, 5])  # 0.1 s = 3 frames earlier
    np.testing.assert_array_equal(idx[1], [0, 1])  # before the first frame: the first frame


def test_window_holds_obs_history_frames_and_chunk_of_newest_obs(tmp_path):
    path = write_minimal_npz(tmp_path / "ep.npz")
    config = DataConfig(image_height=48, image_width=80)
    episode = load_episode(path, 48, 80)
    assert episode.frames.shape == (12, 48, 80, 3) and episode.frames.dtype == np.uint8
    window = WindowDataset([episode], config)[7]
    assert window["images"].shape == (2, 3, 48, 80)
    np.testing.assert_array_equal(window["obs"][:, 0].numpy(), [4.0, 7.0])  # samples 4 and 7
    np.testing.assert_allclose(window["actions"].numpy(), episode.actions[7])
    assert int(window["phase"]) == 1
    assert window["timing"].shape == (2,)


def test_video_and_npz_frames_give_the_same_windows(tmp_path):
    episode = make_episode(3, num_frames=20)
    npz = write_episode(tmp_path / "a", episode, frames_in_npz=True)
    video = write_episode(tmp_path / "b", episode, frames_in_npz=False)
    assert (tmp_path / "b" / "camera.mp4").exists()
    with np.load(video) as data:
        assert "frames" not in data.files
    a, b = load_episode(npz, 96, 160), load_episode(video, 96, 160)
    assert a.frames.shape == b.frames.shape
    # mp4v is lossy: the decoded frames agree to within a few grey levels on average.
    assert np.abs(a.frames.astype(int) - b.frames.astype(int)).mean() < 6.0
    np.testing.assert_array_equal(a.actions, b.actions)


def test_wrong_obs_names_are_rejected(tmp_path):
    names = tuple(reversed(contract.OBS_NAMES))
    path = write_minimal_npz(tmp_path / "ep.npz", obs_names=names)
    with pytest.raises(ValueError, match="obs_names"):
        load_episode(path, 48, 80)


@pytest.mark.parametrize("n, n_val", [(1, 1), (3, 1), (20, 1), (40, 2), (100, 5)])
def test_validation_is_last_five_percent_in_recording_order_at_least_one(n, n_val):
    items = [f"episode_{i:04d}" for i in range(n)]
    train, val = split_train_val(items, 0.05)
    assert val == items[-n_val:]
    assert train == (items if n == 1 else items[:-n_val])


def test_episode_paths_are_sorted_by_name(tmp_path):
    paths = write_corpus(tmp_path, num_episodes=3, num_frames=8)
    assert episode_paths(tmp_path) == sorted(paths)


def test_minmax_normalizer_maps_training_range_to_unit_interval(tmp_path):
    write_corpus(tmp_path, num_episodes=2, num_frames=20)
    episodes = load_episodes(episode_paths(tmp_path), DataConfig(image_height=24, image_width=40))
    normalizer = Normalizer.fit(episodes, "minmax")
    actions = torch.as_tensor(np.concatenate([e.actions for e in episodes]))
    normalized = normalizer.normalize("actions", actions)
    assert normalized.min() >= -1 - 1e-5 and normalized.max() <= 1 + 1e-5
    torch.testing.assert_close(normalizer.unnormalize("actions", normalized), actions, atol=1e-5, rtol=0)
    # The statistics are buffers, so they travel in the policy's state dict.
    assert set(dict(normalizer.named_buffers())) == {f"{k}_{s}" for k in ("actions", "obs", "timing")
                                                    for s in ("offset", "scale")}


def test_meanstd_normalizer_keeps_constant_dimension_finite():
    episode = Episode(
        name="x", t=np.arange(4.0), frames=np.zeros((4, 2, 2, 3), np.uint8), obs=np.ones((4, 8), np.float32),
        actions=np.zeros((4, 16, 11), np.float32), phase=np.zeros(4, np.int64),
        timing=np.zeros((4, 2), np.float32), valid=np.ones(4, bool))
    normalizer = Normalizer.fit([episode], "meanstd")
    assert torch.all(normalizer.obs_scale == 1) and torch.all(torch.isfinite(normalizer.normalize("obs", torch.ones(8))))
