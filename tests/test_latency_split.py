"""station.latency_faithful's two halves switch separately (issue 21 item 2's diagnosis)."""

import pytest

from lapdrake.builder import build_diagram
from lapdrake.scenario import load_scenario
from lapdrake.stations.config import LatencyFaithfulConfig


@pytest.mark.parametrize("arm_response, inference_delay", [(True, False), (False, True), (True, True)])
def test_arm_response_and_inference_delay_are_built_only_when_asked(tiny_checkpoint, arm_response, inference_delay):
    scenario = load_scenario()
    scenario.station.camera.enabled = False
    scenario.control.driver, scenario.control.policy_checkpoint = "policy", str(tiny_checkpoint)
    scenario.station.latency_faithful = LatencyFaithfulConfig(
        enabled=True, inference_ms=[40.0, 60.0], arm_response=arm_response, inference_delay=inference_delay)
    built = build_diagram(scenario, seed=0)
    station_systems = {s.get_name() for s in built.systems["station"].GetSystems()}
    assert ("left_fr3_response_lag" in station_systems) == arm_response
    assert ("right_fr3_response_delay" in station_systems) == arm_response
    assert ("policy_inference_delay_noise" in built.systems) == inference_delay
