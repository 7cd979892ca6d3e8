"""The trained policy drives the simulated diagram through the same executor, RCM IK and interlock."""

import numpy as np
import pytest

from lapdrake.scenario import DEFAULT_SCENARIO, load_scenario


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    from lapdrake.learning.synthetic import tiny_config, write_corpus
    from lapdrake.learning.train import train_policy
    root = tmp_path_factory.mktemp("policy")
    write_corpus(root / "data", num_episodes=3, num_frames=40)
    train_policy(root / "data", tiny_config(), root / "ckpt.pt", progress=False)
    return root / "ckpt.pt"


def test_policy_drives_the_simulated_diagram(tiny_checkpoint):
    from pydrake.systems.analysis import Simulator
    from lapdrake.builder import build_diagram
    scenario = load_scenario(DEFAULT_SCENARIO)
    scenario.control.driver = "policy"
    scenario.control.policy_checkpoint = str(tiny_checkpoint)
    built = build_diagram(scenario, seed=0)
    for name in ("latency_compensator", "policy", "chunk_executor", "phase_source"):
        assert name in built.systems
    sim = Simulator(built.diagram)
    sim.AdvanceTo(0.9)
    root = sim.get_context()
    policy = built.systems["policy"]
    chunk = policy.GetOutputPort("action_chunk").Eval(policy.GetMyContextFromRoot(root))
    # With the in-vivo compensator's wait for samples, observations flow within a few frames.
    assert chunk.valid and chunk.actions.shape == (16, 11) and np.all(np.isfinite(chunk.actions))
    executor = built.systems["chunk_executor"]
    target = executor.GetOutputPort("left_trocar_target").Eval(executor.GetMyContextFromRoot(root))
    assert np.all(np.isfinite(target))
    phase = built.systems["phase_source"]
    assert phase.GetOutputPort("phase").Eval(phase.GetMyContextFromRoot(root))[0] == 0  # oracle: grasp approach
    # The interlock, not the policy, owns energy: nothing is granted with an open cutting jaw.
    log = built.systems["energy_interlock"].GetOutputPort("log").Eval(
        built.systems["energy_interlock"].GetMyContextFromRoot(root))
    assert log.granted_with_jaw_open_s == 0.0
