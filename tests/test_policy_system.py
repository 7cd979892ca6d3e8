"""PolicySystem: periodic policy steps, synchronous and worker-thread inference, holds on bad inputs."""

import types

import numpy as np
import pytest
import torch
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator

from lapdrake.chunks import ActionChunk
from lapdrake.contract import TimestampedImage
from lapdrake.systems.control.policy_system import PolicySystem

torch.set_num_threads(1)


def observation(time_s=0.0, valid=True, history=None):
    history = np.zeros((2, 8)) if history is None else history
    return types.SimpleNamespace(time_s=time_s, obs=history[-1], history=history, valid=valid)


def image(time_s=0.0, value=100):
    return TimestampedImage(capture_time_s=time_s, rgb=np.full((192, 320, 3), value, np.uint8), frame_index=0)


def simulate(system, obs, img, phase=(1.0, 0.5, 0.2), until=0.15):
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    system.GetInputPort("observation").FixValue(context, AbstractValue.Make(obs))
    system.GetInputPort("endoscope_image").FixValue(context, AbstractValue.Make(img))
    system.GetInputPort("phase").FixValue(context, np.asarray(phase, float))
    simulator.AdvanceTo(until)
    return simulator, system.GetOutputPort("action_chunk").Eval(context)


def test_docstring_opens_with_the_pydrake_system_block(policy):
    doc = PolicySystem.__doc__.strip().splitlines()
    assert doc[0] == ".. pydrake_system::"
    system = PolicySystem(policy, synchronous=True)
    assert [system.get_input_port(i).get_name() for i in range(system.num_input_ports())] == \
        ["observation", "endoscope_image", "phase", "next_adoption_s", "episode_seed", "planned_actions"]
    assert system.get_output_port(0).get_name() == "action_chunk"


def test_on_demand_skips_the_steps_whose_chunk_the_executor_would_not_adopt(policy):
    def chunk_with_next_adoption(next_adoption_s, on_demand=True):
        system = PolicySystem(policy, period_s=0.1, synchronous=True, seed=3, on_demand=on_demand)
        simulator = Simulator(system)
        context = simulator.get_mutable_context()
        system.GetInputPort("observation").FixValue(context, AbstractValue.Make(observation(0.05)))
        system.GetInputPort("endoscope_image").FixValue(context, AbstractValue.Make(image(0.05)))
        system.GetInputPort("phase").FixValue(context, np.array([1.0, 0.5, 0.2]))
        if next_adoption_s is not None:
            system.GetInputPort("next_adoption_s").FixValue(context, [next_adoption_s])
        simulator.AdvanceTo(0.05)  # the step at t = 0 only
        return system.GetOutputPort("action_chunk").Eval(context)

    every = chunk_with_next_adoption(None, on_demand=False)
    assert every.valid
    # The executor adopts within the next period (or takes any chunk): the step infers, the same chunk.
    for wanted in (-np.inf, 0.05, 0.1 - 1e-7):
        chunk = chunk_with_next_adoption(wanted)
        assert chunk.valid and chunk.anchor_time_s == every.anchor_time_s
        np.testing.assert_array_equal(chunk.actions, every.actions)
    # The next step comes before the commitment ends: this step's chunk would never be adopted.
    assert not chunk_with_next_adoption(0.25).valid
    assert chunk_with_next_adoption(None).valid  # unconnected: every step infers
    with pytest.raises(ValueError, match="on_demand"):
        PolicySystem(policy, synchronous=False, on_demand=True)


def test_synchronous_step_publishes_a_valid_deterministic_chunk(policy):
    chunks = [simulate(PolicySystem(policy, period_s=0.1, synchronous=True, seed=3),
                       observation(0.05), image(0.05))[1] for _ in range(2)]
    chunk = chunks[0]
    assert isinstance(chunk, ActionChunk) and chunk.valid and chunk.is_usable()
    assert chunk.anchor_time_s == 0.05 and chunk.actions.shape == (16, 11)
    np.testing.assert_array_equal(chunks[0].actions, chunks[1].actions)  # seeded from seed + anchor time


def test_invalid_observation_holds(policy):
    _, chunk = simulate(PolicySystem(policy, synchronous=True), observation(0.0, valid=False), image(0.0))
    assert not chunk.valid


def test_non_finite_phase_or_history_or_missing_image_holds(policy):
    system = PolicySystem(policy, synchronous=True)
    assert not simulate(system, observation(), image(), phase=(np.nan, 0, 0))[1].valid
    bad = np.zeros((2, 8))
    bad[0, 3] = np.inf
    assert not simulate(system, observation(history=bad), image())[1].valid
    assert not simulate(system, observation(), TimestampedImage())[1].valid  # no frame captured yet


def test_failed_or_non_finite_inference_holds(policy):
    system = PolicySystem(policy, synchronous=True)

    def broken(*args, **kwargs):
        raise RuntimeError("simulated inference failure")

    system._runner = broken
    simulator, chunk = simulate(system, observation(), image())
    # The error is kept in the Context, not on the system: a fresh Context starts without it.
    assert not chunk.valid and "simulated inference failure" in system.last_error(simulator.get_context())
    assert system.last_error(system.CreateDefaultContext()) == ""
    system._runner = lambda *args, **kwargs: np.full((16, 11), np.nan)
    assert not simulate(system, observation(), image())[1].valid


def test_asynchronous_mode_publishes_the_worker_result_at_a_later_tick(policy):
    system = PolicySystem(policy, period_s=0.1, synchronous=False)
    simulator, chunk = simulate(system, observation(0.0), image(0.0), until=0.05)
    assert not chunk.valid  # submitted at the t = 0 tick; nothing had finished then
    assert system.wait_for_inference(30.0)
    simulator.AdvanceTo(0.15)  # the t = 0.1 tick publishes the finished chunk
    chunk = system.GetOutputPort("action_chunk").Eval(simulator.get_context())
    assert chunk.valid and chunk.anchor_time_s == 0.0
    # The adopted chunk's inference time on this machine, once (the hardware run reports them).
    simulator.AdvanceTo(0.25)
    times = system.inference_wall_s(simulator.get_context())
    assert len(times) in (1, 2) and all(0.0 < t < 30.0 for t in times)
    system.close()


def test_frames_are_picked_at_the_observation_history_times(policy):
    system = PolicySystem(policy, synchronous=True)
    frames = tuple((t, np.full((4, 4, 3), i, np.uint8)) for i, t in enumerate(np.arange(0.0, 0.5, 1 / 30)))
    request = system._request(observation(0.4), frames, np.array([0.0, 0.0, 0.0]), session=1, noise_seed=0)
    assert [round(t, 4) for t, _ in request.frames] == [0.3, 0.4]  # frames 9 and 12 of a 30 Hz camera


def test_wires_to_the_latency_compensators_observation_type_in_a_diagram(policy):
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

    from lapdrake.systems.control.latency_compensator import CompensatedObservation

    builder = DiagramBuilder()
    system = builder.AddSystem(PolicySystem(policy, period_s=0.2, synchronous=True))
    obs = CompensatedObservation(time_s=0.0, obs=np.zeros(8), history=np.zeros((2, 8)), valid=True)
    for name, value in (("observation", obs), ("endoscope_image", image(0.0))):
        source = builder.AddSystem(ConstantValueSource(AbstractValue.Make(value)))
        builder.Connect(source.get_output_port(), system.GetInputPort(name))
    phase = builder.AddSystem(ConstantVectorSource(np.array([2.0, 0.1, 0.3])))
    builder.Connect(phase.get_output_port(), system.GetInputPort("phase"))
    builder.ExportOutput(system.GetOutputPort("action_chunk"), "action_chunk")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(0.25)
    chunk = diagram.GetOutputPort("action_chunk").Eval(simulator.get_context())
    assert chunk.valid and chunk.anchor_time_s == 0.0


def test_feature_cache_tells_apart_frames_with_the_same_capture_time(policy):
    # Capture times repeat from episode to episode: the cache must not hand back the other frame.
    from lapdrake.learning.policy import PolicyRunner
    runner = PolicyRunner(policy)
    a = np.zeros((48, 80, 3), np.uint8)
    b = np.full((48, 80, 3), 200, np.uint8)
    fa = runner._features([(0.1, a)])
    fb = runner._features([(0.1, b)])
    assert not torch.allclose(fa, fb)
    torch.testing.assert_close(runner._features([(0.1, a)]), fa)
