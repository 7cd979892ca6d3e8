"""Chunk continuation by the committed prefix (issue 21 item 3b): inpainting at every DDIM step, and
training-time real-time chunking (a clean prefix of random length, the loss on the rest only)."""

import dataclasses

import numpy as np
import pytest
import torch

from lapdrake.learning.diffusion import NoiseSchedule
from lapdrake.learning.policy import DiffusionPolicy, PolicyRunner, load_policy
from lapdrake.learning.synthetic import tiny_config, write_corpus
from lapdrake.learning.train import train_policy

torch.set_num_threads(1)
SHAPE = (2, 16, 11)


def _inputs(seed=0):
    g = torch.Generator().manual_seed(seed)
    known = torch.rand(SHAPE, generator=g) * 2 - 1
    mask = torch.zeros(SHAPE[:2], dtype=torch.bool)
    mask[0, :3], mask[1, :5] = True, True
    return known, mask


class Spy:
    """A noise predictor that depends on its input (so the prefix steers the rest) and records it."""

    def __init__(self):
        self.seen = []

    def __call__(self, x, t):
        self.seen.append((int(t[0]), x.clone()))
        return 0.5 * torch.tanh(x.roll(1, dims=1))


@pytest.mark.parametrize("clean", [False, True])
def test_the_inpainted_prefix_equals_the_committed_actions(clean):
    schedule = NoiseSchedule(100, 8)
    known, mask = _inputs()
    free = schedule.sample(Spy(), SHAPE, torch.Generator().manual_seed(3))
    spy = Spy()
    x = schedule.sample(spy, SHAPE, torch.Generator().manual_seed(3), known=known, known_mask=mask, known_clean=clean)
    assert torch.equal(x[mask], known[mask])  # exactly the committed actions
    assert not torch.allclose(x[~mask], free[~mask])  # and the rest continues them
    # The network saw the prefix at every one of the 8 steps: clean, or noised to that step's level
    # with one noise draw for all steps.
    assert len(spy.seen) == 8
    eps = []
    for t, x_t in spy.seen:
        abar = schedule.alphas_cumprod[t]
        if clean:
            assert torch.equal(x_t[mask], known[mask])
        else:
            eps.append((x_t[mask] - abar.sqrt() * known[mask]) / (1 - abar).sqrt())
    for e in eps[1:]:
        torch.testing.assert_close(e, eps[0], rtol=0, atol=1e-4)


def test_no_prefix_is_bit_identical_to_unconditioned_sampling():
    schedule = NoiseSchedule(100, 8)
    known, _ = _inputs()
    a = schedule.sample(Spy(), SHAPE, torch.Generator().manual_seed(5))
    b = schedule.sample(Spy(), SHAPE, torch.Generator().manual_seed(5), known=known,
                        known_mask=torch.zeros(SHAPE[:2], dtype=torch.bool))
    assert torch.equal(a, b)


def test_the_policy_runner_returns_the_committed_prefix_in_raw_units():
    torch.manual_seed(0)
    policy = DiffusionPolicy(tiny_config()).eval()
    with torch.no_grad():  # a normaliser that is not the identity, so raw and normalised differ
        policy.normalizer.actions_offset.fill_(0.3)
        policy.normalizer.actions_scale.fill_(0.02)
    runner = PolicyRunner(policy)
    frames = [(0.0, np.full((192, 320, 3), 80, np.uint8)), (0.1, np.full((192, 320, 3), 90, np.uint8))]
    args = (frames, np.zeros((2, 8)), 1.0, [0.5, 0.2])
    committed = 0.3 + 0.02 * np.random.default_rng(0).uniform(-1, 1, (16, 11))
    mask = np.arange(16) < 4
    chunk = runner(*args, seed=7, prefix=committed, prefix_mask=mask)
    np.testing.assert_allclose(chunk[:4], committed[:4], rtol=0, atol=1e-6)  # float32 round trip
    free = runner(*args, seed=7)
    assert not np.allclose(chunk[4:], free[4:])
    np.testing.assert_array_equal(runner(*args, seed=7, prefix=committed, prefix_mask=np.zeros(16, bool)), free)


def test_rtc_training_masks_the_loss_on_the_clean_prefix():
    torch.manual_seed(0)
    config = tiny_config()
    config.train.rtc_max_delay = 6
    policy = DiffusionPolicy(config)
    masks = DiffusionPolicy.rtc_prefix_mask(4096, 16, 6)
    lengths = masks.sum(1)
    assert lengths.min() == 0 and lengths.max() == 6 and masks[:, 0].float().mean() > 0.8
    assert torch.equal(masks, torch.arange(16)[None] < lengths[:, None])  # always a prefix
    batch = {"images": torch.randint(0, 255, (3, 2, 3, 48, 80), dtype=torch.uint8),
             "obs": torch.zeros(3, 2, 8), "actions": torch.rand(3, 16, 11), "phase": torch.ones(3),
             "timing": torch.zeros(3, 2)}
    policy.eval()  # no augmentation
    x0 = policy.normalizer.normalize("actions", batch["actions"])
    seen = {}

    class Unet(torch.nn.Module):  # predicts 0 off the prefix and `bias` on it; records what it saw
        def __init__(self, bias):
            super().__init__()
            self.bias = bias

        def forward(self, x, t, cond):
            clean = torch.isclose(x, x0).all(-1)  # the prefix entered clean
            seen["clean"] = clean
            return torch.where(clean[..., None], torch.full_like(x, self.bias), torch.zeros_like(x))

    losses = []
    for bias in (0.0, 1e3):
        policy.unet = Unet(bias)
        torch.manual_seed(11)
        losses.append(float(policy.loss(batch)))
    assert seen["clean"].any() and not seen["clean"].all()
    assert seen["clean"].sum(1).max() <= 6
    assert losses[0] == pytest.approx(losses[1])  # what the network says on the prefix costs nothing


def test_training_with_rtc_runs_and_its_checkpoint_inpaints_clean(tmp_path):
    write_corpus(tmp_path / "data", num_episodes=2, num_frames=24)
    config = tiny_config()
    config.train.rtc_max_delay = 4
    result = train_policy(tmp_path / "data", config, tmp_path / "ckpt.pt", steps=3, progress=False,
                          log=lambda *_: None)
    assert result.step == 3 and np.isfinite(result.final_loss)
    policy = load_policy(tmp_path / "ckpt.pt")
    assert policy.config.train.rtc_max_delay == 4  # the checkpoint carries it: inference inpaints clean
