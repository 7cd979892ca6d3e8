"""SimStation `latency_faithful`: the FR3's command response and the policy's inference time.

With the option on, a position command reaches the plant's desired state through the FR3's measured
response (85 ms pure delay + 205 ms first-order lag, paper) and a policy chunk reaches the executor only
after an inference delay drawn from the Context's random generator; off, both are as before.
"""

import dataclasses

import numpy as np
import pytest
import torch
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, RandomSource
from pydrake.common import RandomDistribution, RandomGenerator

from lapdrake import contract
from lapdrake.latency import policy_step_latency_ms
from lapdrake.scenario import DEFAULT_SCENARIO, ScenarioError, load_scenario
from lapdrake.stations.config import LatencyFaithfulConfig
from lapdrake.stations.fr3_response import response_period_s
from lapdrake.stations.rig import resolve_rig
from lapdrake.stations.sim_station import make_sim_station
from lapdrake.systems.control.policy_system import PolicySystem
from policy_inputs import fix_policy_inputs

torch.set_num_threads(1)
STEP_RAD = 0.02
STEP_AT_S = 0.1
JOINT = 6  # the wrist roll turns the instrument about its shaft: no contact with the trocar


def _light_station(enabled: bool):
    scenario = load_scenario(DEFAULT_SCENARIO)
    # No camera (nothing here looks). The appendix stays: without it SAP fails to converge as soon as an
    # arm moves (seen at 0.17 s after a 0.5 mrad step, with or without this option).
    station = dataclasses.replace(
        scenario.station, camera=dataclasses.replace(scenario.station.camera, enabled=False),
        latency_faithful=LatencyFaithfulConfig(enabled=enabled))
    return make_sim_station(station, resolve_rig(scenario.rig), seed=0)


def desired_joint_after_a_step(enabled: bool):
    """(times, fraction of the step in the left arm's wrist-roll desired position) after a STEP_RAD step
    in the commanded position at STEP_AT_S, sampled every 1 ms."""
    station, handles = _light_station(enabled)
    simulator = Simulator(station)
    context = simulator.get_mutable_context()
    q0 = {arm: np.asarray(handles.q0[arm], float) for arm in contract.ARMS}
    for arm in contract.ARMS:
        station.GetInputPort(contract.position_command_port(arm)).FixValue(context, q0[arm])
        station.GetInputPort(contract.jaw_command_port(arm)).FixValue(context, [0.5])
    station.GetInputPort(contract.ENERGY_COMMAND).FixValue(context, [0.0])
    interpolator = handles.interpolators["left"]
    interpolator_context = interpolator.GetMyContextFromRoot(context)
    simulator.AdvanceTo(STEP_AT_S)
    station.GetInputPort(contract.position_command_port("left")).FixValue(context, q0["left"] + STEP_RAD * np.eye(7)[JOINT])
    times, fraction = [], []
    for t in np.arange(STEP_AT_S + 1e-3, STEP_AT_S + 0.6, 1e-3):
        simulator.AdvanceTo(t)
        times.append(t - STEP_AT_S)
        fraction.append((interpolator.get_output_port().Eval(interpolator_context)[JOINT] - q0["left"][JOINT]) / STEP_RAD)
    return np.array(times), np.array(fraction)


@pytest.fixture(scope="module")
def step_responses():
    return {enabled: desired_joint_after_a_step(enabled) for enabled in (False, True)}


def _first(times, fraction, level):
    return times[np.argmax(fraction >= level)]


def test_fr3_response_delays_the_desired_state_by_85_ms(step_responses):
    (t_off, f_off), (t_on, f_on) = step_responses[False], step_responses[True]
    started_off, started_on = _first(t_off, f_off, 1e-6), _first(t_on, f_on, 1e-6)
    # Off: the interpolator's one ramp period (10 ms), as before. On: 85 ms later; the command
    # interpolator samples the delayed command on its 10 ms grid, so up to one period more (+1 ms sampling).
    assert started_off <= 0.011
    assert 0.085 <= started_on - started_off <= 0.085 + 0.010 + 0.001
    assert np.all(np.abs(f_on[t_on < 0.085]) < 1e-9)  # nothing moves before the pure delay


def test_fr3_response_reaches_63_percent_after_85_plus_205_ms(step_responses):
    (t_off, f_off), (t_on, f_on) = step_responses[False], step_responses[True]
    t63 = _first(t_on, f_on, 1.0 - np.exp(-1.0))
    # 85 + 205 ms after the command, within the interpolator's period and the chain's 5 ms update.
    assert t63 == pytest.approx(0.085 + 0.205, abs=0.010 + response_period_s(0.085) + 0.001)
    assert f_on[-1] == pytest.approx(1.0 - np.exp(-(0.6 - 0.085) / 0.205), abs=0.05)
    assert f_off[t_off >= 0.02].min() == pytest.approx(1.0)  # off: there within a period, as before


def test_response_period_divides_the_delay():
    assert response_period_s(0.085) == pytest.approx(0.005)
    assert response_period_s(0.087) * round(0.087 / response_period_s(0.087)) == pytest.approx(0.087)


def _policy_diagram(policy, delay_ms):
    builder = DiagramBuilder()
    system = builder.AddSystem(PolicySystem(policy, period_s=0.1, synchronous=True, seed=1,
                                            inference_delay_ms=delay_ms))
    if delay_ms is not None:
        noise = builder.AddSystem(RandomSource(RandomDistribution.kGaussian, 1, 0.1))
        builder.Connect(noise.get_output_port(), system.GetInputPort("inference_delay_noise"))
    for name in ("observation", "endoscope_image", "phase"):
        builder.ExportInput(system.GetInputPort(name), name)
    builder.ExportOutput(system.GetOutputPort("action_chunk"), "action_chunk")
    return builder.Build(), system


def chunk_arrival_s(policy, delay_ms, random_seed=None):
    """(first time the chunk of the t = 0 step is published, the delay the system drew for it)."""
    diagram, system = _policy_diagram(policy, delay_ms)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    if random_seed is not None:
        diagram.SetRandomContext(context, RandomGenerator(random_seed))
    fix_policy_inputs(diagram, context)
    system_context = system.GetMyContextFromRoot(context)
    drawn = system.inference_delay_s(system_context) if delay_ms is not None else 0.0
    simulator.Initialize()
    for t in np.arange(0.0, 1.0, 1e-3):
        simulator.AdvanceTo(t)
        if diagram.GetOutputPort("action_chunk").Eval(context).valid:
            return t, drawn
    return np.inf, drawn


def test_chunk_arrives_after_the_drawn_inference_delay(policy):
    arrived, drawn = chunk_arrival_s(policy, (90.0, 120.0))
    assert 0.03 < drawn < 0.5  # log-normal through p50 90 ms, p95 120 ms: this draw is plausible
    assert arrived == pytest.approx(drawn, abs=1e-3)  # sampled every 1 ms


def test_inference_delay_comes_from_the_contexts_random_generator(policy):
    delays = {seed: chunk_arrival_s(policy, (90.0, 120.0), random_seed=seed)[1] for seed in (1, 2, 3)}
    assert len({round(d, 9) for d in delays.values()}) == 3
    assert chunk_arrival_s(policy, (90.0, 120.0), random_seed=2)[1] == delays[2]  # reproducible


def test_no_new_step_starts_while_a_chunk_is_in_flight(policy):
    diagram, system = _policy_diagram(policy, (250.0, 250.0))  # longer than the 100 ms period
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    anchors = []
    for k, t in enumerate(np.arange(0.0, 0.95, 0.05)):
        fix_policy_inputs(diagram, context, t, frame_index=k)
        simulator.AdvanceTo(t + 0.049)
        chunk = diagram.GetOutputPort("action_chunk").Eval(context)
        anchor = round(chunk.anchor_time_s, 3)
        if chunk.valid and (not anchors or anchors[-1][1] != anchor):
            anchors.append((round(t + 0.049, 3), anchor))  # (first seen at, anchored at)
    # Steps at 0.0 (published 0.25), 0.3 (0.55), 0.6 (0.85): the steps at 0.1 and 0.2, 0.4 and 0.5 find
    # the worker busy; each chunk is seen at the first sample after its publication.
    assert anchors == [(0.299, 0.0), (0.599, 0.3), (0.899, 0.6)]


def test_off_publishes_at_once(policy):
    assert chunk_arrival_s(policy, None)[0] == 0.0


def test_delay_needs_synchronous_inference(policy):
    with pytest.raises(ValueError, match="synchronous"):
        PolicySystem(policy, synchronous=False, inference_delay_ms=(20.0, 30.0))


def test_measured_latency_table_has_the_default_encoder_on_this_cpu():
    p50, p95 = policy_step_latency_ms("small_cnn", "cpu")
    assert 0 < p50 <= p95
    with pytest.raises(ValueError, match="no measured step latency for encoder 'resnet18' on 'cuda'"):
        policy_step_latency_ms("resnet18", "cuda")


def test_scenario_builds_the_faithful_chain_with_a_policy(tiny_checkpoint):
    from lapdrake.builder import build_diagram
    scenario = load_scenario(DEFAULT_SCENARIO)
    scenario.control.driver, scenario.control.policy_checkpoint = "policy", str(tiny_checkpoint)
    scenario.station.latency_faithful = LatencyFaithfulConfig(enabled=True, inference_ms=[40.0, 60.0])
    built = build_diagram(scenario, seed=0)
    assert built.systems["policy"].has_inference_delay
    station_systems = {s.get_name() for s in built.systems["station"].GetSystems()}
    assert {"left_fr3_response_lag", "left_fr3_response_delay", "right_fr3_response_offset"} <= station_systems
    scenario.station.latency_faithful = LatencyFaithfulConfig(enabled=True, inference_device="tpu")
    with pytest.raises(ScenarioError, match="station.latency_faithful: .*no measured step latency"):
        build_diagram(scenario, seed=0)
