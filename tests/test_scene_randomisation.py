"""The scene's randomisation: one draw (stations.scene_draw) for station, plan and placement.

The wide scenario (diagrams/sim_wide.yaml) must load and draw scenes that differ far more than the
default's; the default's trocars and start must not move at all (its scenes are the ones before the
wider ranges existed); and the hardware side's Placement of a seed must be the scene the SimStation
builds with that seed.
"""

import dataclasses

import numpy as np
import pytest

from lapdrake.contract import ARMS
from lapdrake.resources import diagram_file
from lapdrake.scenario import ScenarioError, load_scenario, validate_scenario
from lapdrake.stations.placement import Placement, placement_for_seed, plan_from_placement
from lapdrake.stations.rig import resolve_rig
from lapdrake.stations.scene_draw import draw_scene
from lapdrake.stations.sim_station import make_sim_station

SEEDS = range(24)


def _draws(name: str):
    scenario = load_scenario(diagram_file(name))
    rig = resolve_rig(scenario.rig)
    return rig, [draw_scene(scenario.station, rig, seed) for seed in SEEDS]


def _spread(draws, rig):
    """The largest deviation from nominal of each drawn quantity over the seeds."""
    appendix = np.array([d.appendix_xyz[:2] for d in draws])
    yaw = np.array([d.appendix_yaw_rad for d in draws])
    trocar = np.array([[np.subtract(d.trocar_xyz[arm], rig.arms[arm].p_WT) for arm in ARMS] for d in draws])
    depth = np.array([[d.start[arm].depth_m for arm in ARMS] for d in draws])
    roll = np.array([[d.start[arm].roll_rad for arm in ARMS] for d in draws])
    return {"appendix_xy": np.ptp(appendix, axis=0).max(), "yaw": np.ptp(yaw),
            "trocar": np.abs(trocar).max(), "depth": np.ptp(depth, axis=0).max(), "roll": np.ptp(roll, axis=0).max()}


def test_wide_scenario_draws_differ_more_than_the_default():
    rig, default = _draws("sim.yaml")
    _, wide = _draws("sim_wide.yaml")
    d, w = _spread(default, rig), _spread(wide, rig)
    assert d["trocar"] == 0.0 and d["depth"] == 0.0 and d["roll"] == 0.0  # sim.yaml moves only the appendix
    assert d["appendix_xy"] <= 0.006 and d["yaw"] <= 0.24  # its ±3 mm and ±0.12 rad
    # 24 uniform draws span most of their range: the wide ones are several times the default's.
    assert w["appendix_xy"] > 2.5 * d["appendix_xy"]
    assert w["yaw"] > 2.0 * d["yaw"]
    assert w["trocar"] > 0.005 and w["depth"] > 0.008 and w["roll"] > 0.3


def test_default_scene_draw_is_the_appendix_draw_it_always_was():
    """sim.yaml's scenes are unchanged: the appendix draws come first from default_rng(seed), in order."""
    scenario = load_scenario()
    r = scenario.station.randomization
    for seed in (0, 7):
        rng = np.random.default_rng(seed)
        xy = np.array(scenario.station.appendix.base_xyz[:2]) + rng.uniform(-r.appendix_xy_m, r.appendix_xy_m, 2)
        yaw = scenario.station.appendix.yaw_rad + rng.uniform(-r.appendix_yaw_rad, r.appendix_yaw_rad)
        modulus = rng.uniform(*r.youngs_modulus_range_pa)
        scene = draw_scene(scenario.station, resolve_rig(scenario.rig), seed)
        np.testing.assert_allclose(scene.appendix_xyz[:2], xy, rtol=0, atol=0)
        assert (scene.appendix_yaw_rad, scene.youngs_modulus_pa) == (yaw, modulus)


def test_placement_and_station_agree_on_one_seeds_draws():
    scenario = load_scenario(diagram_file("sim_wide.yaml"))
    station = dataclasses.replace(scenario.station, camera=dataclasses.replace(scenario.station.camera, enabled=False))
    rig = resolve_rig(scenario.rig)
    seed = 5
    _, handles = make_sim_station(station, rig, seed)
    placement = placement_for_seed(station, rig, seed)
    X = handles.appendix.X_WA
    np.testing.assert_allclose(placement.appendix_xyz, X.translation(), atol=1e-12)
    assert placement.appendix_youngs_modulus_pa == handles.appendix.youngs_modulus_pa
    for arm in ARMS:
        np.testing.assert_allclose(placement.trocar_xyz[arm], handles.trocars[arm], atol=1e-12)
        np.testing.assert_allclose(placement.trocar_xyz[arm], handles.rig.arms[arm].p_WT, atol=1e-12)
        np.testing.assert_allclose(placement.q0[arm], handles.q0[arm], atol=1e-9)
        assert placement.initial_roll_rad[arm] == handles.scene.start[arm].roll_rad
        # The wide scene moved the trocar off the scenario's rig (else this test shows nothing).
        assert np.linalg.norm(handles.trocars[arm] - rig.arms[arm].p_WT) > 1e-4
    # Through JSON (the sim-driver writes it, the hardware side reads it) nothing is lost, and the
    # hardware's rig section takes the scene's trocars.
    again = Placement.from_json(placement.to_json())
    assert again == placement
    rig_config = again.rig_config(scenario.rig)
    for arm in ARMS:
        np.testing.assert_allclose(getattr(rig_config, arm).trocar_xyz, handles.trocars[arm], atol=1e-12)
    # The plan the hardware side makes from the placement is the one the simulation makes with the seed.
    from lapdrake.builder import build_diagram
    wide = dataclasses.replace(scenario, station=station)
    built = build_diagram(wide, seed=seed)
    plan = plan_from_placement(placement, rig, scenario.control.surgeon, scenario.duration_s)
    np.testing.assert_allclose(plan.phase_boundaries_s, built.surgeon_plan.phase_boundaries_s, atol=1e-12)
    for arm in ARMS:
        np.testing.assert_allclose(built.rig.arms[arm].p_WT, handles.trocars[arm], atol=1e-12)
        np.testing.assert_allclose(plan.trocars[arm], built.surgeon_plan.trocars[arm], atol=1e-12)
        ours, theirs = plan.waypoints[arm], built.surgeon_plan.waypoints[arm]
        assert len(ours) == len(theirs)
        for a, b in zip(ours, theirs):
            np.testing.assert_allclose(a.p_WE, b.p_WE, atol=1e-9)  # the start tips from the same IK
            assert (a.time_s, a.roll, a.jaw) == pytest.approx((b.time_s, b.roll, b.jaw), abs=1e-9)


def test_randomisation_ranges_are_checked():
    scenario = load_scenario(diagram_file("sim_wide.yaml"))
    scenario.station.randomization.trocar_xy_m = -0.001
    with pytest.raises(ScenarioError, match="station.randomization.trocar_xy_m"):
        validate_scenario(scenario)
