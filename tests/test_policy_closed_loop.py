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


def test_oracle_phase_runs_on_the_clock_of_the_policy_s_training_corpus(tiny_checkpoint):
    from lapdrake.builder import build_diagram, oracle_phase_durations
    from lapdrake.learning.policy import checkpoint_phase_durations
    from lapdrake.phases import NOMINAL_PHASE_DURATIONS_S
    scenario = load_scenario(DEFAULT_SCENARIO)
    assert oracle_phase_durations(scenario.control) == NOMINAL_PHASE_DURATIONS_S  # the scripted surgeon
    scenario.control.driver = "policy"
    scenario.control.policy_checkpoint = str(tiny_checkpoint)
    corpus_clock = checkpoint_phase_durations(tiny_checkpoint)
    assert len(corpus_clock) == 4 and abs(corpus_clock[0] - NOMINAL_PHASE_DURATIONS_S[0]) > 0.5
    built = build_diagram(scenario, seed=0)
    monitor = built.systems["stage_monitor"]
    context = built.diagram.CreateDefaultContext()
    context.SetTime(0.2)
    oracle = monitor.GetOutputPort("oracle_phase").Eval(monitor.GetMyContextFromRoot(context))
    assert oracle[0] == 0 and oracle[1] == pytest.approx(0.2 / corpus_clock[0])
    # A scenario that names the durations wins over the checkpoint.
    scenario.control.oracle_phase_durations_s = [3.5, 2.0, 3.0, 5.0]
    assert oracle_phase_durations(scenario.control) == (3.5, 2.0, 3.0, 5.0)


def _run_counting_inferences(checkpoint, on_demand: bool, until_s: float):
    from pydrake.systems.analysis import Simulator
    from lapdrake.builder import build_diagram
    scenario = load_scenario(DEFAULT_SCENARIO)
    scenario.control.driver = "policy"
    scenario.control.policy_checkpoint = str(checkpoint)
    scenario.control.policy_on_demand = on_demand
    built = build_diagram(scenario, seed=0)
    policy, executor = built.systems["policy"], built.systems["chunk_executor"]
    inferred, adopted = [], []
    infer = policy._infer

    def counting_infer(request):
        inferred.append(request.anchor_time_s)
        return infer(request)

    policy._infer = counting_infer  # instrumentation only: the system runs unchanged
    sim = Simulator(built.diagram)
    executor_context = executor.GetMyContextFromRoot(sim.get_mutable_context())

    def monitor(root_context):
        chunk = executor._state(executor_context).chunk
        if chunk.valid and (not adopted or adopted[-1][0] != chunk.anchor_time_s):
            adopted.append((chunk.anchor_time_s, np.array(chunk.actions)))

    sim.set_monitor(monitor)
    sim.AdvanceTo(until_s)
    discrete = sim.get_context().get_discrete_state()
    state = np.concatenate([discrete.get_vector(i).CopyToVector() for i in range(discrete.num_groups())])
    return inferred, adopted, state


def test_on_demand_inference_adopts_the_same_chunks_with_a_third_of_the_inferences(tiny_checkpoint):
    every_inferred, every_adopted, every_state = _run_counting_inferences(tiny_checkpoint, False, 2.5)
    demand_inferred, demand_adopted, demand_state = _run_counting_inferences(tiny_checkpoint, True, 2.5)
    assert len(every_adopted) >= 5
    assert [a for a, _ in demand_adopted] == [a for a, _ in every_adopted]
    for (_, every), (_, demand) in zip(every_adopted, demand_adopted):
        np.testing.assert_array_equal(demand, every)
    np.testing.assert_array_equal(demand_state, every_state)   # the plant and every discrete state
    # n_exec = 3 at the action rate: one inference per commitment, plus the ones before the first chunk.
    assert len(demand_inferred) <= len(every_inferred) / 3 + 3
    assert set(a for a, _ in demand_adopted) <= set(demand_inferred)
