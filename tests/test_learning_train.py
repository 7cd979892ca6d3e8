"""`lapdrake train`: seeded and deterministic on CPU, resumable bit for bit, checkpoints that run alone."""

import dataclasses
import math

import numpy as np
import pytest
import torch

from lapdrake.cli import main
from lapdrake.learning.config import config_to_yaml
from lapdrake.learning.policy import load_checkpoint, load_policy
from lapdrake.learning.synthetic import tiny_config, write_corpus
from lapdrake.learning.train import loss_curve_path, train_policy

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("corpus")
    write_corpus(root, num_episodes=4, num_frames=20, height=48, width=80)
    return root


def _train(corpus, out, **kwargs):
    config = tiny_config()
    return train_policy(corpus, config, out, progress=False, log=lambda *_: None, **kwargs)


def _assert_same_weights(a, b):
    for key in ("model", "ema"):
        assert a[key].keys() == b[key].keys()
        for name, value in a[key].items():
            assert torch.equal(value, b[key][name]), f"{key}.{name}"


def test_two_seeded_runs_give_identical_weights(corpus, tmp_path):
    _train(corpus, tmp_path / "a.pt", steps=3)
    _train(corpus, tmp_path / "b.pt", steps=3)
    _assert_same_weights(load_checkpoint(tmp_path / "a.pt"), load_checkpoint(tmp_path / "b.pt"))


def test_resume_continues_the_same_run(corpus, tmp_path):
    _train(corpus, tmp_path / "straight.pt", steps=4)
    first = _train(corpus, tmp_path / "resumed.pt", steps=4, stop_at_step=2)
    assert first.step == 2 and load_checkpoint(tmp_path / "resumed.pt")["step"] == 2
    second = _train(corpus, tmp_path / "resumed.pt", steps=4, resume=True)
    assert second.step == 4
    straight, resumed = load_checkpoint(tmp_path / "straight.pt"), load_checkpoint(tmp_path / "resumed.pt")
    _assert_same_weights(straight, resumed)
    assert straight["history"]["loss"] == resumed["history"]["loss"]


def test_checkpoint_runs_alone_with_its_config_and_normaliser(corpus, tmp_path):
    result = _train(corpus, tmp_path / "ckpt.pt", steps=2)
    assert result.train_episodes == 3 and result.val_episodes == 1
    assert math.isfinite(result.val_mae)
    assert result.loss_curve == loss_curve_path(tmp_path / "ckpt.pt") and result.loss_curve.stat().st_size > 0
    checkpoint = load_checkpoint(tmp_path / "ckpt.pt")
    assert "normalizer.actions_scale" in checkpoint["ema"]
    assert checkpoint["config_yaml"] == config_to_yaml(dataclasses.replace(
        tiny_config(), train=dataclasses.replace(tiny_config().train, steps=2)))
    policy = load_policy(tmp_path / "ckpt.pt")
    images = torch.zeros(1, 2, 3, 48, 80, dtype=torch.uint8)
    chunk = policy.predict_actions(images, torch.zeros(1, 2, 8), torch.tensor([1]), torch.zeros(1, 2),
                                   torch.Generator().manual_seed(0))
    assert chunk.shape == (1, 16, 11) and torch.all(torch.isfinite(chunk))
    # Unnormalised: jaw channels come back in the training data's [0.05, 0.9] range, not [-1, 1].
    assert float(chunk[0, :, 4].min()) >= 0.05 - 1e-4 and float(chunk[0, :, 4].max()) <= 0.9 + 1e-4


def test_cli_train_writes_checkpoint_and_loss_curve(corpus, tmp_path):
    config_path = tmp_path / "tiny.yaml"
    config_path.write_text(config_to_yaml(tiny_config()))
    out = tmp_path / "cli.pt"
    assert main(["train", "--data", str(corpus), "--config", str(config_path), "--out", str(out),
                 "--steps", "2", "--no-progress"]) == 0
    assert out.exists() and loss_curve_path(out).exists()
    assert main(["train", "--data", str(corpus), "--config", str(config_path), "--out", str(out),
                 "--steps", "3", "--resume", "--no-progress"]) == 0
    assert load_checkpoint(out)["step"] == 3


def test_training_reduces_the_loss(corpus, tmp_path):
    config = tiny_config()
    config.train.steps, config.train.lr, config.train.warmup_steps = 80, 3e-3, 5
    train_policy(corpus, config, tmp_path / "fit.pt", progress=False, log=lambda *_: None)
    losses = np.array(load_checkpoint(tmp_path / "fit.pt")["history"]["loss"])
    # A tiny U-Net learns slowly; 80 steps take the epsilon MSE from ~1.05 to ~0.83 (batch noise ~0.03).
    assert losses[-10:].mean() < 0.9 * losses[:10].mean()


def test_phase_durations_read_back_from_the_channels_of_an_episode():
    from lapdrake.phases import corpus_phase_durations, phase_channels, phase_durations_from_channels
    boundaries = np.array([0.4, 3.9, 6.1, 9.4, 15.0])
    t = np.arange(0.0, 15.0, 1 / 15)
    phase, fraction, _ = phase_channels(t, boundaries)
    durations = phase_durations_from_channels(t, phase, fraction.astype(np.float32))
    np.testing.assert_allclose(durations, np.diff(boundaries), rtol=1e-5)
    # A phase the episode never reaches is unknown, and a corpus in which no episode reaches it has no clock.
    short = t < 5.0
    partial = phase_durations_from_channels(t[short], phase[short], fraction[short])
    assert np.isnan(partial[2:]).all() and np.isfinite(partial[:2]).all()
    assert corpus_phase_durations([partial]) is None
    np.testing.assert_allclose(corpus_phase_durations([durations, partial, durations + 1.0])[:2],
                               np.diff(boundaries)[:2], rtol=1e-5)  # the median of three per phase
    np.testing.assert_allclose(corpus_phase_durations([durations, partial, durations + 1.0])[2:],
                               np.diff(boundaries)[2:] + 0.5, rtol=1e-5)  # of the two that reach it


def test_checkpoint_carries_the_phase_clock_of_its_training_episodes(corpus, tmp_path):
    from lapdrake.learning.dataset import load_episode
    from lapdrake.phases import corpus_phase_durations, phase_durations_from_channels
    _train(corpus, tmp_path / "ckpt.pt", steps=1)
    checkpoint = load_checkpoint(tmp_path / "ckpt.pt")
    episodes = [load_episode(p, 48, 80) for p in checkpoint["data"]["train"]]
    expected = corpus_phase_durations(phase_durations_from_channels(e.t, e.phase, e.timing[:, 0])
                                      for e in episodes)
    np.testing.assert_allclose(checkpoint["phase_durations_s"], expected)
    # Four contiguous phases that tile each synthetic episode.
    assert abs(sum(checkpoint["phase_durations_s"]) - episodes[0].t[-1]) < 0.25 * episodes[0].t[-1]
