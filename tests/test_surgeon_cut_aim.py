"""The scripted surgeon's cut aim (`control.surgeon.cut_aim`): "plan" aims at the plan's model of the
lifted cut site, "look" re-aims the dissector's last approach at the site it sees.

On sim_wide.yaml's scene the model sits ~3 mm below the lifted site in seeds 2 and 3 (the cut missed
there, docs/scene_randomisation.md); "look" must shift exactly the dissector's remaining plan by what it
sees, change nothing else in the plan, and stay off in the default scene.
"""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from lapdrake.contract import ARMS
from lapdrake.geometry import trocar_from_tip_position
from lapdrake.resources import diagram_file
from lapdrake.scenario import ScenarioError, load_scenario, validate_scenario
from lapdrake.stations.placement import placement_for_seed, plan_from_placement
from lapdrake.stations.rig import resolve_rig
from lapdrake.systems.sim.scripted_surgeon import ScriptedSurgeon


def _wide_plans(seed: int = 2):
    scenario = load_scenario(diagram_file("sim_wide.yaml"))
    rig = resolve_rig(scenario.rig)
    placement = placement_for_seed(scenario.station, rig, seed)
    surgeon = scenario.control.surgeon
    look = plan_from_placement(placement, rig, surgeon, scenario.duration_s)
    plan = plan_from_placement(placement, rig, dataclasses.replace(surgeon, cut_aim="plan"), scenario.duration_s)
    return plan, look


def test_default_scene_plans_and_wide_scene_looks():
    assert load_scenario().control.surgeon.cut_aim == "plan"
    assert load_scenario(diagram_file("sim_wide.yaml")).control.surgeon.cut_aim == "look"


def test_cut_aim_choice_is_checked():
    scenario = load_scenario()
    scenario.control.surgeon.cut_aim = "peek"
    with pytest.raises(ScenarioError, match="control.surgeon.cut_aim"):
        validate_scenario(scenario)


def test_look_adds_a_reaim_and_leaves_the_plan_as_it_was():
    plan, look = _wide_plans()
    assert plan.reaim is None and look.reaim is not None
    np.testing.assert_array_equal(plan.phase_boundaries_s, look.phase_boundaries_s)
    assert plan.energy_intervals == look.energy_intervals
    for arm in ARMS:
        for a, b in zip(plan.waypoints[arm], look.waypoints[arm], strict=True):
            np.testing.assert_array_equal(a.p_WE, b.p_WE)
            assert (a.time_s, a.roll, a.jaw) == (b.time_s, b.roll, b.jaw)
        for a, b in zip(plan.tremor[arm], look.tremor[arm]):
            np.testing.assert_array_equal(a, b)  # no extra random draw
    # It looks while the dissector pauses 15 mm back on its shaft line, before it goes in.
    right = {w.time_s: w.p_WE for w in look.waypoints["right"]}
    r = look.reaim
    assert r.look_s < r.ramp_end_s < look.phase_boundaries_s[3]
    assert np.linalg.norm(right[r.ramp_end_s] - right[r.look_s]) == pytest.approx(0.015, abs=1e-9)


def _surgeon_at(plan, p_WS_seen, t: float):
    """The right arm's trocar target from a looking ScriptedSurgeon that sees `p_WS_seen` from t = 0."""
    builder = DiagramBuilder()
    surgeon = builder.AddSystem(ScriptedSurgeon(plan, looks=True))
    site = builder.AddSystem(ConstantVectorSource(np.asarray(p_WS_seen, float)))
    builder.Connect(site.get_output_port(), surgeon.GetInputPort("cut_site"))
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(t)
    context = surgeon.GetMyContextFromRoot(simulator.get_context())
    return surgeon.GetOutputPort("right_trocar_target").Eval(context), surgeon.cut_reaim(context)


def test_looking_surgeon_shifts_the_dissector_by_the_seen_site():
    _, look = _wide_plans()
    r = look.reaim
    # The site of seed 2 at the look, measured in simulation: 0.3 mm off in x, y and 3.2 mm above the model.
    shift = np.array([-0.0003, 0.0007, 0.0032])
    p_WS_seen = r.p_WS_model + shift
    before, offset = _surgeon_at(look, p_WS_seen, r.look_s - 0.05)
    assert offset is None  # it has not looked yet: the plan's own target
    p, roll, _ = look.sample("right", r.look_s - 0.05)
    np.testing.assert_allclose(before, trocar_from_tip_position(look.trocars["right"], p, roll).as_array(),
                               atol=1e-12)
    t = r.ramp_end_s + 0.1  # after the last approach: the whole shift
    after, offset = _surgeon_at(look, p_WS_seen, t)
    # The aim drops the plan's 1.2 mm above the site and goes 0.5 mm past it along the shaft instead.
    s = look.waypoints["right"][4].p_WE - look.trocars["right"]
    s /= np.linalg.norm(s)
    expected = shift - [0, 0, 0.0012] + 0.0005 * s
    np.testing.assert_allclose(r.aim_correction_W, expected - shift, atol=1e-15)
    np.testing.assert_allclose(offset, expected, atol=1e-12)
    p, roll, _ = look.sample("right", t)
    np.testing.assert_allclose(after, trocar_from_tip_position(look.trocars["right"], p + expected, roll).as_array(),
                               atol=1e-12)
    # A site seen below the bed clearance is not followed into the bed.
    _, low = _surgeon_at(look, r.p_WS_model - r.aim_correction_W - [0, 0, 0.02], t)
    assert r.target_z + low[2] == pytest.approx(max(r.min_target_z, r.target_z - 0.02), abs=1e-12)


@pytest.mark.slow
def test_wide_seed_2_site_is_off_the_model_and_the_reaim_lands_on_it():
    """Seed 2 of sim_wide.yaml (~30 s): at the look the seen site lies > 2 mm above the plan's model
    (the cause of the missed cut), and when the re-aimed dissector is about to close its jaws (1.75 mm
    half-width) are centred on it within 1.75 mm across the shaft and 2 mm along it (the open jaws press
    it 1.6 mm distal here; the 12 mm jaws hold it within 6 mm)."""
    from lapdrake.builder import build_diagram
    scenario = load_scenario(diagram_file("sim_wide.yaml"))
    scenario.station.camera.enabled = False
    built = build_diagram(scenario, seed=2)
    r = built.surgeon_plan.reaim
    simulator = Simulator(built.diagram)
    root = simulator.get_mutable_context()
    monitor = built.systems["stage_monitor"]
    mc = monitor.GetMyContextFromRoot(root)
    simulator.AdvanceTo(r.look_s + 0.02)
    assert monitor.cut_site(mc)[2] - r.p_WS_model[2] > 0.002
    simulator.AdvanceTo(built.surgeon_plan.waypoints["right"][5].time_s)  # in place, about to close
    X_WE = monitor.tip_pose(mc, "right")
    p_ES = X_WE.rotation().matrix().T @ (monitor.cut_site(mc) - X_WE.translation())
    assert np.abs(p_ES[:2]).max() < 0.00175 and abs(p_ES[2]) < 0.002
