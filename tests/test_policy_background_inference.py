"""Synchronous inference beside the simulation (issue 23 item 6): a policy step's network runs on a
background thread while the plant steps, and the chunks, the arms' commands and the episode are the
ones foreground inference gives, in the instant loop and with the rig's simulated inference time."""

import threading

import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator

from lapdrake.systems.control.policy_system import PolicySystem
from policy_inputs import fix_policy_inputs

torch.set_num_threads(1)


def _chunks(policy, background: bool, **kwargs):
    system = PolicySystem(policy, period_s=0.1, synchronous=True, seed=4, background_inference=background,
                          **kwargs)
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    fix_policy_inputs(system, context)
    out = []
    for t in np.arange(0.02, 0.6, 0.05):
        simulator.AdvanceTo(t)
        chunk = system.GetOutputPort("action_chunk").Eval(context)
        out.append((chunk.valid, chunk.anchor_time_s, None if chunk.actions is None else chunk.actions.copy()))
    return system, out


@pytest.mark.parametrize("delay_ms", [None, (60.0, 90.0)])
def test_background_inference_publishes_the_foreground_chunks(policy, delay_ms):
    background, ahead = _chunks(policy, True, inference_delay_ms=delay_ms)
    foreground, inside = _chunks(policy, False, inference_delay_ms=delay_ms)
    assert background.background_inference and not foreground.background_inference
    assert any(t.name.startswith("PolicySystem-ahead") for t in threading.enumerate())  # a thread ran it
    assert sum(valid for valid, _, _ in ahead) >= 5
    for (va, ta, xa), (vb, tb, xb) in zip(ahead, inside):
        assert va == vb and ta == tb
        if va:
            np.testing.assert_array_equal(xa, xb)  # bit-identical
    background.close()


def test_a_failed_background_inference_holds_and_is_reported(policy):
    system = PolicySystem(policy, period_s=0.1, synchronous=True, background_inference=True)

    def broken(*args, **kwargs):
        raise RuntimeError("simulated inference failure")

    system._runner = broken
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    fix_policy_inputs(system, context)
    simulator.AdvanceTo(0.25)
    assert not system.GetOutputPort("action_chunk").Eval(context).valid
    assert "simulated inference failure" in system.last_error(context)
    system.close()


def test_background_inference_needs_the_synchronous_mode(policy):
    with pytest.raises(ValueError, match="synchronous"):
        PolicySystem(policy, synchronous=False, background_inference=True)


@pytest.mark.parametrize("latency_faithful", [False, True])
def test_a_policy_episode_is_the_same_with_inference_beside_the_plant(tiny_checkpoint, latency_faithful):
    """The whole diagram, 1.2 s of a policy episode: every chunk the executor could adopt, both arms'
    joint positions and the RCM errors agree exactly with background inference on and off."""
    from lapdrake.builder import build_diagram
    from lapdrake.scenario import load_scenario

    overrides = {"control.driver": "policy", "control.policy_checkpoint": str(tiny_checkpoint),
                 "station.camera.enabled": False}
    if latency_faithful:
        overrides.update({"station.latency_faithful.enabled": True,
                          "station.latency_faithful.inference_ms": [40.0, 60.0]})

    def run(choice):
        built = build_diagram(load_scenario().with_overrides(
            {**overrides, "control.policy_background_inference": choice}), seed=2)
        simulator = Simulator(built.diagram)
        simulator.Initialize()
        context = simulator.get_context()
        policy = built.policy
        trace = []
        for t in np.arange(0.05, 1.2, 0.05):
            simulator.AdvanceTo(t)
            chunk = policy.GetOutputPort("action_chunk").Eval(policy.GetMyContextFromRoot(context))
            trace.append((chunk.valid, chunk.anchor_time_s, None if chunk.actions is None else chunk.actions.copy()))
        plant_positions = np.array(context.get_continuous_state_vector().CopyToVector()) \
            if context.num_continuous_states() else np.array([])
        state = np.concatenate([plant_positions] + [
            np.asarray(context.get_discrete_state(i).get_value()) for i in range(context.num_discrete_state_groups())])
        rcm = [built.output(context, f"{arm}_rcm_error") for arm in ("left", "right")]
        return policy.background_inference, trace, state, np.concatenate([np.ravel(r) for r in rcm])

    on, trace_on, state_on, rcm_on = run("on")
    off, trace_off, state_off, rcm_off = run("off")
    assert on and not off
    assert sum(valid for valid, _, _ in trace_on) >= 3
    for (va, ta, xa), (vb, tb, xb) in zip(trace_on, trace_off):
        assert va == vb and ta == tb
        if va:
            np.testing.assert_array_equal(xa, xb)
    np.testing.assert_array_equal(state_on, state_off)
    np.testing.assert_array_equal(rcm_on, rcm_off)
