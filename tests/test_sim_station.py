"""The SimStation port contract and short closed-loop runs of the simulated appendectomy."""

import copy

import numpy as np
import pytest

from lapdrake import contract
from lapdrake.scenario import DEFAULT_SCENARIO, load_scenario
from lapdrake.stations.sim_station import make_sim_station


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(DEFAULT_SCENARIO)


def test_sim_station_exposes_the_station_port_contract(scenario):
    from lapdrake.stations.rig import resolve_rig
    station, _ = make_sim_station(scenario.station, resolve_rig(scenario.rig), seed=0)
    outputs = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    inputs = {station.get_input_port(i).get_name() for i in range(station.num_input_ports())}
    for arm in contract.ARMS:
        assert contract.robot_state_port(arm) in outputs
        assert contract.logger_port(arm) in outputs
        assert station.GetOutputPort(contract.robot_state_port(arm)).size() == 14
        assert station.GetInputPort(contract.position_command_port(arm)).size() == 7
        assert station.GetInputPort(contract.jaw_command_port(arm)).size() == 1
    assert contract.ENDOSCOPE_IMAGE in outputs and contract.PEDAL in outputs
    assert contract.ENERGY_COMMAND in inputs
    assert set(contract.station_outputs()) <= outputs and set(contract.station_inputs()) == inputs


def test_endoscope_renders_320x192_frames_late_by_the_capture_latency(scenario):
    from pydrake.systems.analysis import Simulator
    from lapdrake.builder import build_diagram
    scenario = copy.deepcopy(scenario)  # the fixture is the module's
    frames = {}
    for render in ("always", "auto"):
        scenario.station.camera.render = render
        built = build_diagram(scenario, seed=0)
        sim = Simulator(built.diagram)
        sim.AdvanceTo(0.2)
        station = built.systems["station"]
        frames[render] = station.GetOutputPort(contract.ENDOSCOPE_IMAGE).Eval(
            station.GetMyContextFromRoot(sim.get_context()))
    frame = frames["always"]
    assert frame.rgb.shape == (192, 320, 3)
    assert frame.rgb.std() > 5  # the scene is in view, not a blank frame
    latency = scenario.station.camera.capture_latency_ms / 1000
    assert frame.capture_time_s <= 0.2 + 1e-9
    assert frame.capture_time_s >= 0.2 - latency - 2 / scenario.station.camera.rate_hz
    # Nothing in the scripted diagram looks at the pixels: the same stamped stream, black, unrendered.
    skipped = frames["auto"]
    assert (skipped.capture_time_s, skipped.frame_index) == (frame.capture_time_s, frame.frame_index)
    assert skipped.rgb.shape == (192, 320, 3) and skipped.rgb.max() == 0


def test_the_endoscope_is_rendered_wherever_something_looks_at_it(scenario, tmp_path):
    from lapdrake.builder import endoscope_pixels_needed
    scenario = copy.deepcopy(scenario)
    assert not endoscope_pixels_needed(scenario)
    assert endoscope_pixels_needed(scenario, record_path=str(tmp_path / "run.mcap"))
    assert endoscope_pixels_needed(scenario, external_driver=True)
    scenario.control.phase_source = "tcn"
    assert endoscope_pixels_needed(scenario)
    scenario.control.phase_source, scenario.control.driver = "oracle", "policy"
    assert endoscope_pixels_needed(scenario)
    scenario.control.driver, scenario.station.camera.enabled = "scripted", False
    assert not endoscope_pixels_needed(scenario, record_path=str(tmp_path / "run.mcap"))


def test_short_episode_keeps_both_trocars_and_reports_a_summary(scenario):
    from lapdrake.simulation import run_episode
    ep = run_episode(scenario, seed=1, duration_s=1.5)
    assert ep["sim_s"] == pytest.approx(1.5)
    assert not ep["trocar_violation"]
    # Free motion before any contact: the plant follows the RCM-consistent commands closely.
    assert ep["max_rcm_error_mm"]["left"] < 0.3 and ep["max_rcm_error_mm"]["right"] < 0.3
    assert ep["energy"]["granted_with_jaw_open_s"] == 0.0
    assert set(ep["stages"]) == {"grasp", "lift", "at_site", "jaw_on_tissue", "cut"}
    assert ep["grasp_depth_mm"] == {"left": 0.0, "right": 0.0}  # no jaw has closed on tissue yet
    approach = ep["cut_site_approach"]
    # The dissector is on its way: some centimetres from the site, nearest at some time in the episode,
    # and no bite yet.
    assert 6.0 < approach["closest_mm"] < 150.0 and 0.0 <= approach["closest_at_s"] <= 1.5
    assert approach["at_bite_mm"] is None


def test_scripted_surgeon_is_seeded_and_within_its_speed(scenario):
    from lapdrake.builder import build_diagram
    a = build_diagram(scenario, seed=3).surgeon_plan
    b = build_diagram(scenario, seed=3).surgeon_plan
    c = build_diagram(scenario, seed=4).surgeon_plan
    np.testing.assert_array_equal(a.phase_boundaries_s, b.phase_boundaries_s)
    assert not np.allclose(a.phase_boundaries_s, c.phase_boundaries_s)
    t = np.arange(0.0, 12.0, 0.002)
    p = np.array([a.sample("left", ti)[0] for ti in t])
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / 0.002
    # Peak of minimum-jerk segments ≤ max speed; the tremor adds < 2πfA ≈ 15 mm/s.
    assert speed.max() <= scenario.control.surgeon.max_speed_m_s + 0.015
    assert list(np.diff(a.phase_boundaries_s) > 0) == [True] * 4



def test_release_after_the_cut_opens_then_backs_out_along_the_shaft_and_changes_nothing_before(scenario):
    import copy
    from lapdrake.builder import build_diagram
    assert scenario.control.surgeon.release_retract_m == 0.008  # the default
    held_scenario = copy.deepcopy(scenario)
    held_scenario.control.surgeon.release_retract_m = 0.0
    held = build_diagram(held_scenario, seed=3).surgeon_plan
    released = build_diagram(scenario, seed=3).surgeon_plan
    t_off = held.energy_intervals[0][1]
    assert released.energy_intervals == held.energy_intervals
    for t in np.arange(0.0, t_off + 0.1, 0.01):  # the plan up to the pedal's release is the same plan
        for arm in ("left", "right"):
            a, b = held.sample(arm, t), released.sample(arm, t)
            np.testing.assert_allclose(a[0], b[0], atol=1e-15)
            assert a[1:] == pytest.approx(b[1:], abs=1e-15)
    p_cut, _, jaw_cut = held.sample("right", t_off)
    assert held.sample("right", t_off + 2.0)[2] == pytest.approx(jaw_cut)  # 0: clamped to the end
    assert released.sample("right", t_off + 0.5)[2] == pytest.approx(1.0)  # open ...
    p_back = released.sample("right", t_off + 1.5)[0]
    tremor = 2 * scenario.control.surgeon.tremor_amplitude_m
    assert np.linalg.norm(p_back - p_cut) == pytest.approx(0.008, abs=tremor)
    s_back = (held.trocars["right"] - p_cut) / np.linalg.norm(held.trocars["right"] - p_cut)
    assert (p_back - p_cut) @ s_back == pytest.approx(0.008, abs=tremor)  # ... then out toward the trocar

def build_jaw_length_m(scenario, arm: str) -> float:
    from lapdrake.modeling.instruments import DISSECTOR, GRASPER
    return {"grasper": GRASPER, "dissector": DISSECTOR}[getattr(scenario.rig, arm).instrument].jaw_length_m


@pytest.mark.slow
def test_full_fifteen_second_episode(scenario):
    from lapdrake.simulation import run_episode
    ep = run_episode(scenario, seed=0)
    assert ep["sim_s"] == pytest.approx(15.0) or ep["trocar_violation"]
    assert ep["stages"]["grasp"]
    assert not ep["trocar_violation"]
    assert ep["energy"]["granted_with_jaw_open_s"] == 0.0
    # The grasper held tissue somewhere between its jaws: deeper than nothing, no deeper than the jaws.
    jaw_mm = 1e3 * build_jaw_length_m(scenario, "left")
    assert 0.0 < ep["grasp_depth_mm"]["left"] <= jaw_mm
    # The scripted dissector reached the site and bit the tissue there.
    approach = ep["cut_site_approach"]
    assert ep["stages"]["at_site"] == (approach["closest_mm"] <= 6.0)
    assert approach["at_bite_mm"] is not None and approach["closest_mm"] <= approach["at_bite_mm"] + 1e-9


def test_station_logger_streams_arrive_with_host_and_board_stamps(scenario):
    from pydrake.systems.analysis import Simulator
    from lapdrake.builder import build_diagram
    built = build_diagram(scenario, seed=0)
    sim = Simulator(built.diagram)
    sim.AdvanceTo(1.0)
    station = built.systems["station"]
    buffer = station.GetOutputPort(contract.logger_port("left")).Eval(station.GetMyContextFromRoot(sim.get_context()))
    for channel in ("imu", "tof", "hall"):
        samples = buffer.channels[channel]
        assert len(samples) > 10, channel
        assert np.all(np.diff(samples.host_time_s) >= 0)
        assert samples.host_time_s[-1] <= 1.0 + 1e-9
    # The ToF range is board-to-trocar, ℓ − depth; it lags the true depth by the in-vivo ~60 ms, and
    # the tip moves at up to 110 mm/s, so within 10 mm.
    ell = built.station.arms["left"].geometry.board_to_tip_m
    true_depth = station.GetOutputPort("left_instrument_state").Eval(station.GetMyContextFromRoot(sim.get_context()))[3]
    assert abs(ell - buffer.channels["tof"].values[-1, 0] - true_depth) < 0.010


@pytest.mark.parametrize("requested", [1, 2])
def test_fem_threads_reach_the_deformable_model(requested):
    from pydrake.systems.framework import DiagramBuilder
    from lapdrake.scenario import load_scenario
    from lapdrake.stations.rig import resolve_rig
    from lapdrake.stations.sim_station import add_sim_station
    s = load_scenario().with_overrides({"station.fem_threads": requested})
    _, handles = add_sim_station(DiagramBuilder(), s.station, resolve_rig(s.rig), 0, plant_only=True)
    assert handles.plant.deformable_model()._parallelism().num_threads() == requested


def test_plant_only_station_has_no_python_system():
    from pydrake.systems.framework import DiagramBuilder
    from lapdrake.scenario import load_scenario
    from lapdrake.stations.rig import resolve_rig
    from lapdrake.stations.sim_station import add_sim_station
    s = load_scenario()
    builder = DiagramBuilder()
    ports, _ = add_sim_station(builder, s.station, resolve_rig(s.rig), 0, plant_only=True)
    # A leaf system whose class is defined outside pydrake computes in Python (a Diagram subclass of C++
    # systems, like the CommandInterpolator, does not: its leaves are walked).
    def leaves(systems):
        for system in systems:
            if hasattr(system, "GetSystems"):
                yield from leaves(system.GetSystems())
            else:
                yield system
    python_systems = [s.get_name() for s in leaves(builder.GetSystems())
                      if not type(s).__module__.startswith("pydrake")]
    assert python_systems == []
    assert {"left_position_command", "right_jaw_command"} <= set(ports)
    full = DiagramBuilder()
    add_sim_station(full, s.station, resolve_rig(s.rig), 0)
    assert any(not type(x).__module__.startswith("pydrake") for x in leaves(full.GetSystems()))
