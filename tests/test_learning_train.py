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
