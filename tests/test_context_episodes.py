"""One built diagram, many seeded episodes: randomness drawn from the Context's generator."""

import numpy as np
import pytest
from pydrake.common import RandomGenerator
from pydrake.systems.analysis import Simulator

from lapdrake.builder import build_diagram
from lapdrake.scenario import load_scenario
from lapdrake.simulation import run_episodes


@pytest.fixture(scope="module")
def scenario():
    s = load_scenario()
    s.station.camera.enabled = False
    s.station.randomization.enabled = False  # the appendix is build-time; keep it out of the comparison
    return s


def _run(built, context, until_s):
    simulator = Simulator(built.diagram, context) if context is not None else Simulator(built.diagram)
    simulator.Initialize()
    simulator.AdvanceTo(until_s)
    station = built.systems["station"]
    station_context = station.GetMyContextFromRoot(simulator.get_context())
    imu = station.GetOutputPort("left_logger").Eval(station_context).channels["imu"].values
    q = station.GetOutputPort("right_robot_state").Eval(station_context)
    return np.array(imu), np.array(q)


def test_an_episode_seeded_in_the_context_equals_a_build_with_that_seed(scenario):
    one = build_diagram(scenario, seed=0, random_episodes=True)
    context = one.diagram.CreateDefaultContext()
    one.diagram.SetRandomContext(context, RandomGenerator(3))
    station = one.systems["station"]
    drawn = int(station.GetOutputPort("episode_seed").Eval(station.GetMyContextFromRoot(context))[0] * 2**31)
    surgeon = one.systems["scripted_surgeon"]
    imu_a, q_a = _run(one, context, 0.5)
    fresh = build_diagram(scenario, seed=drawn)
    imu_b, q_b = _run(fresh, None, 0.5)
    assert imu_a.shape == imu_b.shape and np.array_equal(imu_a, imu_b)  # logger noise: same streams
    assert np.array_equal(q_a, q_b)
    # The surgeon's plan was drawn at initialization for that seed.
    plan = surgeon.plan_in(surgeon.GetMyContextFromRoot(context))
    assert np.allclose(plan.phase_boundaries_s, fresh.surgeon_plan.phase_boundaries_s)
    assert not np.allclose(plan.phase_boundaries_s, one.surgeon_plan.phase_boundaries_s)


def test_different_generator_seeds_give_different_episodes_of_one_diagram(scenario):
    one = build_diagram(scenario, seed=0, random_episodes=True)
    runs = []
    for k in (1, 2, 1):
        context = one.diagram.CreateDefaultContext()
        one.diagram.SetRandomContext(context, RandomGenerator(k))
        runs.append(_run(one, context, 0.3)[0])
    assert np.array_equal(runs[0], runs[2]) and not np.array_equal(runs[0], runs[1])


def test_without_the_option_the_build_seed_fixes_everything(scenario):
    # The default (per-episode build) has no episode_seed source: the seed given to build_diagram alone
    # decides the episode, as before.
    built = build_diagram(scenario, seed=4)
    assert "episode_seed" not in {built.systems["station"].get_output_port(i).get_name()
                                  for i in range(built.systems["station"].num_output_ports())}


def test_run_episodes_in_one_diagram(scenario):
    summary = run_episodes(scenario, [0, 1], duration_s=0.2, show_progress=False, one_diagram=True)
    assert [e["seed"] for e in summary["episodes"]] == [0, 1]
    assert all(e["sim_s"] == pytest.approx(0.2) for e in summary["episodes"])
