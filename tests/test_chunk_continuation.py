"""Chunk continuation by the committed prefix (issue 21 item 3b): inpainting at every DDIM step, and
training-time real-time chunking (a clean prefix of random length, the loss on the rest only)."""


import numpy as np
import pytest
import torch

from lapdrake.learning.diffusion import NoiseSchedule
from lapdrake.learning.policy import DiffusionPolicy, PolicyRunner, load_policy
from lapdrake.learning.synthetic import tiny_config, write_corpus
from lapdrake.learning.train import train_policy
from policy_inputs import fix_policy_inputs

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


# -- the closed loop's wiring: the executor's planned steps become the policy's prefix ----------------

def _executor_with_chunk():
    from lapdrake.chunks import ACTION_INDEX, ActionChunk, NUM_ACTIONS
    from lapdrake.contract import ARMS, CHUNK_LENGTH
    from lapdrake.geometry import TrocarCoordinates, tip_pose_from_trocar
    from lapdrake.systems.control.chunk_executor import ChunkExecutor, ChunkExecutorParams

    p_WT = {"left": np.array([0.45, 0.12, 0.30]), "right": np.array([0.45, -0.12, 0.30])}
    tips = {"left": TrocarCoordinates(0.3, 0.9, 2.8, 0.08), "right": TrocarCoordinates(-0.5, 1.0, -2.6, 0.1)}
    executor = ChunkExecutor(ChunkExecutorParams(), p_WT)
    context = executor.CreateDefaultContext()
    for arm in ARMS:
        executor.GetInputPort(f"{arm}_tip_pose").FixValue(context, tip_pose_from_trocar(p_WT[arm], tips[arm]))
    actions = np.zeros((CHUNK_LENGTH, NUM_ACTIONS))
    steps = np.arange(CHUNK_LENGTH)
    for arm in ARMS:
        actions[:, ACTION_INDEX[f"{arm}.dx"]] = 0.001 * steps
        actions[:, ACTION_INDEX[f"{arm}.droll"]] = 0.01 * steps
        actions[:, ACTION_INDEX[f"{arm}.jaw"]] = steps / 15
    executor.GetInputPort("action_chunk").FixValue(context, ActionChunk(1.0, actions, True))
    context.SetTime(1.0)
    executor.ExecuteForcedEvents(context)
    return executor, context, actions


def test_the_executor_plans_the_steps_it_will_send_in_the_tip_frame_measured_now():
    from lapdrake.chunks import ACTION_INDEX
    executor, context, actions = _executor_with_chunk()
    planned = executor.GetOutputPort("planned_actions").Eval(context)
    assert planned.time_s == 1.0 and planned.actions.shape == (16, 11)
    assert planned.committed_until_s == pytest.approx(1.3, abs=1e-5)  # n_exec 3 periods from adoption
    # Adoption timing, j0 = tip 2 / jaw 1, n_exec 3: steps 2, 3, 4 then held at 4 (jaw 1, 2, 3 then 3).
    for arm in ("left", "right"):
        np.testing.assert_allclose(planned.actions[:, ACTION_INDEX[f"{arm}.jaw"]], np.minimum(np.arange(16) + 1, 3) / 15)
        # The measured pose is still the anchor: the tip deltas are the chunk's own.
        np.testing.assert_allclose(planned.actions[:, ACTION_INDEX[f"{arm}.dx"]], 0.001 * np.minimum(np.arange(16) + 2, 4),
                                   atol=1e-12)
        np.testing.assert_allclose(planned.actions[:, ACTION_INDEX[f"{arm}.droll"]], 0.01 * np.minimum(np.arange(16) + 2, 4),
                                   atol=1e-12)


def test_an_inpainting_policy_step_continues_the_committed_steps():
    from pydrake.common.value import AbstractValue
    from pydrake.systems.analysis import Simulator

    from lapdrake.chunks import PlannedActions
    from lapdrake.systems.control.policy_system import PolicySystem

    torch.manual_seed(0)
    policy = DiffusionPolicy(tiny_config()).eval()
    committed = np.random.default_rng(1).uniform(-0.9, 0.9, (16, 11))

    def chunk(inpaint, committed_until_s):
        system = PolicySystem(policy, period_s=0.1, synchronous=True, seed=3, inpaint=inpaint)
        context = system.CreateDefaultContext()
        fix_policy_inputs(system, context)
        system.GetInputPort("planned_actions").FixValue(context, AbstractValue.Make(PlannedActions(
            time_s=0.0, action_period_s=0.1, actions=committed, committed_until_s=committed_until_s)))
        Simulator(system, context).AdvanceTo(0.05)
        return system.GetOutputPort("action_chunk").Eval(context).actions

    free = chunk(False, 0.25)
    continued = chunk(True, 0.25)
    # Steps for 0.0, 0.1, 0.2 s come before the commitment ends at 0.25 s: they are the committed ones.
    np.testing.assert_allclose(continued[:3], committed[:3], rtol=0, atol=1e-6)
    assert not np.allclose(continued[3:], free[3:])
    np.testing.assert_array_equal(chunk(True, -np.inf), free)  # nothing committed: unconditioned


def test_a_scenario_with_inpainting_builds_and_runs(tiny_checkpoint):
    from pydrake.systems.analysis import Simulator

    from lapdrake.builder import build_diagram
    from lapdrake.scenario import load_scenario

    scenario = load_scenario()
    scenario.station.camera.enabled = False
    scenario.control.driver, scenario.control.policy_checkpoint = "policy", str(tiny_checkpoint)
    scenario.control.policy_inpaint = True
    built = build_diagram(scenario, seed=0)
    simulator = Simulator(built.diagram)
    simulator.AdvanceTo(0.5)
    policy = built.systems["policy"]
    chunk = policy.GetOutputPort("action_chunk").Eval(policy.GetMyContextFromRoot(simulator.get_context()))
    assert chunk.valid and policy.last_error(policy.GetMyContextFromRoot(simulator.get_context())) == ""
