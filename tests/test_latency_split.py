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
    assert built.systems["policy"].has_inference_delay == inference_delay


def test_the_diagnosis_benchmark_builds_each_cells_scenario(tiny_checkpoint):
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "bench_latency_execution.py"
    spec = importlib.util.spec_from_file_location("bench_latency_execution", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    base = load_scenario()
    checkpoints = {"main": str(tiny_checkpoint), "rtc": str(tiny_checkpoint), "relabel": str(tiny_checkpoint)}
    cells = {name: bench.cell_scenario(base, name, checkpoints) for name in bench.CELLS}
    lf = {name: s.station.latency_faithful for name, s in cells.items()}
    assert not lf["instant"].enabled
    assert (lf["inference_only"].inference_delay, lf["inference_only"].arm_response) == (True, False)
    assert (lf["arm_only"].inference_delay, lf["arm_only"].arm_response) == (False, True)
    assert lf["both"].enabled and lf["both"].inference_delay and lf["both"].arm_response
    assert cells["both_umi"].control.executor.timing == "anchor" and not cells["both_umi"].control.executor.lead_lag
    assert cells["both_umi_lag"].control.executor.lead_lag
    assert cells["both_inpaint"].control.policy_inpaint and not cells["both"].control.policy_inpaint
    assert all(s.control.driver == "policy" and s.control.phase_source == "oracle" for s in cells.values())
    assert base.control.executor.timing == "adoption"  # the base scenario is not modified
