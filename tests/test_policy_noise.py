"""The policy's DDIM noise is the episode's (issue 21 item 1): drawn from the episode seed, or from the
Context's random generator in one diagram, so the two build modes give the same chunks."""


import numpy as np
import pytest
import torch
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import RandomSource

from lapdrake.systems.control.policy_system import PolicySystem
from policy_inputs import fix_policy_inputs

torch.set_num_threads(1)


def _first_chunk(policy, seed=0, generator_seed=None):
    """The chunk of the t = 0 step on fixed inputs; with `generator_seed`, the noise seed comes from a
    uniform RandomSource on `episode_seed` that SetRandomContext reseeds. Returns (chunk, noise seed)."""
    builder = DiagramBuilder()
    system = builder.AddSystem(PolicySystem(policy, period_s=0.1, synchronous=True, seed=seed))
    if generator_seed is not None:
        source = builder.AddSystem(RandomSource(RandomDistribution.kUniform, 1, 1e9))
        builder.Connect(source.get_output_port(), system.GetInputPort("episode_seed"))
    for name in ("observation", "endoscope_image", "phase"):
        builder.ExportInput(system.GetInputPort(name), name)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    if generator_seed is not None:
        diagram.SetRandomContext(context, RandomGenerator(generator_seed))
    fix_policy_inputs(diagram, context)
    simulator = Simulator(diagram, context)
    simulator.AdvanceTo(0.05)
    system_context = system.GetMyContextFromRoot(context)
    chunk = system.GetOutputPort("action_chunk").Eval(system_context)
    assert chunk.valid
    return chunk, system.noise_seed(system_context)


def test_two_episode_seeds_give_different_chunks_on_the_same_inputs(policy):
    a, b = _first_chunk(policy, seed=1)[0], _first_chunk(policy, seed=2)[0]
    assert not np.array_equal(a.actions, b.actions)
    np.testing.assert_array_equal(_first_chunk(policy, seed=1)[0].actions, a.actions)  # reproducible


def test_the_contexts_generator_draws_the_noise_of_the_build_with_that_seed(policy):
    one, drawn = _first_chunk(policy, seed=0, generator_seed=3)
    other, drawn_other = _first_chunk(policy, seed=0, generator_seed=4)
    assert drawn != drawn_other and not np.array_equal(one.actions, other.actions)
    per_episode, _ = _first_chunk(policy, seed=drawn)  # a build per episode, seeded as the draw says
    np.testing.assert_array_equal(one.actions, per_episode.actions)  # bit-identical


@pytest.mark.parametrize("latency_faithful", [False, True])
def test_one_diagram_and_a_build_per_episode_publish_the_same_chunks(tiny_checkpoint, latency_faithful):
    from lapdrake.builder import build_diagram
    from lapdrake.scenario import load_scenario
    from lapdrake.stations.config import LatencyFaithfulConfig

    scenario = load_scenario()
    if latency_faithful:  # the simulated inference time is drawn from the episode as well
        scenario.station.latency_faithful = LatencyFaithfulConfig(enabled=True, inference_ms=[40.0, 60.0])
    scenario.station.camera.enabled = False
    scenario.station.randomization.enabled = False  # the appendix is build-time; keep it out of it
    scenario.control.driver, scenario.control.policy_checkpoint = "policy", str(tiny_checkpoint)

    def chunks(built, context):
        simulator = Simulator(built.diagram, context) if context is not None else Simulator(built.diagram)
        simulator.Initialize()
        policy = built.systems["policy"]
        policy_context = policy.GetMyContextFromRoot(simulator.get_context())
        out = []
        for t in np.arange(0.05, 0.6, 0.1):
            simulator.AdvanceTo(t)
            chunk = policy.GetOutputPort("action_chunk").Eval(policy_context)
            if chunk.valid:
                out.append((chunk.anchor_time_s, chunk.actions.copy()))
        return out, policy.noise_seed(policy_context)

    one = build_diagram(scenario, seed=0, random_episodes=True)
    context = one.diagram.CreateDefaultContext()
    one.diagram.SetRandomContext(context, RandomGenerator(3))
    station = one.systems["station"]
    drawn = int(station.GetOutputPort("episode_seed").Eval(station.GetMyContextFromRoot(context))[0] * 2**31)
    a, seed_a = chunks(one, context)
    b, seed_b = chunks(build_diagram(scenario, seed=drawn), None)
    assert seed_a == seed_b == drawn != scenario.seed  # the episode's seed, not the scenario's
    assert len(a) >= 2 and [t for t, _ in a] == [t for t, _ in b]
    for (_, x), (_, y) in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_the_simulated_inference_delay_is_the_episodes_too(policy):
    """Without a noise input the delay's standard normal is drawn from the episode's noise seed and the
    step time: reproducible per seed whatever was built before (a RandomSource's default seed is a
    per-process counter), and the same in one diagram reseeded per episode."""

    def delay(seed=0, generator_seed=None):
        builder = DiagramBuilder()
        system = builder.AddSystem(PolicySystem(policy, period_s=0.1, synchronous=True, seed=seed,
                                                inference_delay_ms=(90.0, 120.0)))
        if generator_seed is not None:
            source = builder.AddSystem(RandomSource(RandomDistribution.kUniform, 1, 1e9))
            builder.Connect(source.get_output_port(), system.GetInputPort("episode_seed"))
        diagram = builder.Build()
        context = diagram.CreateDefaultContext()
        if generator_seed is not None:
            diagram.SetRandomContext(context, RandomGenerator(generator_seed))
        simulator = Simulator(diagram, context)
        simulator.Initialize()
        system_context = system.GetMyContextFromRoot(context)
        return system.inference_delay_s(system_context), system.noise_seed(system_context)

    a, b = delay(seed=1)[0], delay(seed=2)[0]
    assert a != b and delay(seed=1)[0] == a and 0.03 < a < 0.5
    drawn_delay, drawn = delay(generator_seed=3)
    assert delay(seed=drawn)[0] == drawn_delay
