"""The simulated endoscope renders only the frames something reads (issue 23, item 5), to the pixels an
immediate render gives, so an episode is the same with and without it."""

import numpy as np
import pytest

from lapdrake import contract
from lapdrake.scenario import DEFAULT_SCENARIO, load_scenario


def _capture(built):
    return built.systems["station"].GetSubsystemByName("endoscope_capture")


def _frames_captured(built, root_context) -> int:
    capture = _capture(built)
    return int(capture.GetMyContextFromRoot(root_context).get_discrete_state(0).GetAtIndex(0))


def _delivered_frames(render_on_read: bool, times_s):
    from pydrake.systems.analysis import Simulator
    from lapdrake.builder import build_diagram
    scenario = load_scenario(DEFAULT_SCENARIO)
    scenario.station.camera.render = "always"  # pixels on, though nothing in a scripted diagram reads them
    scenario.station.camera.render_on_read = render_on_read
    built = build_diagram(scenario, seed=0)
    sim = Simulator(built.diagram)
    station = built.systems["station"]
    frames, unread_renders = [], []
    for t in times_s:
        sim.AdvanceTo(t)
        renderer = _capture(built).renderer
        unread_renders.append(None if renderer is None else renderer.render_count)
        frames.append(station.GetOutputPort(contract.ENDOSCOPE_IMAGE).Eval(
            station.GetMyContextFromRoot(sim.get_context())))
    return built, sim, frames, unread_renders


def test_a_frame_is_rendered_when_read_to_the_pixels_an_immediate_render_gives():
    times = (0.3, 1.6)
    _, _, eager, _ = _delivered_frames(False, times)
    built, sim, lazy, unread_renders = _delivered_frames(True, times)
    assert unread_renders == [0, 0]  # ~48 frames captured, none read, none rendered
    assert _frames_captured(built, sim.get_context()) >= 48
    renderer = _capture(built).renderer
    for k, (a, b) in enumerate(zip(eager, lazy)):
        assert (a.capture_time_s, a.frame_index) == (b.capture_time_s, b.frame_index)
        assert not b.rendered
        np.testing.assert_array_equal(b.rgb, a.rgb)  # rendered from the geometry kept at its capture
        assert b.rendered and renderer.render_count == k + 1
    assert lazy[-1].rgb is lazy[-1].rgb and renderer.render_count == len(times)  # kept: no second render
    assert not np.array_equal(lazy[0].rgb, lazy[1].rgb)  # the scene moved between them: a real check


def test_a_scripted_episode_without_a_recorder_renders_nothing():
    from pydrake.systems.analysis import Simulator
    from lapdrake.builder import build_diagram
    built = build_diagram(load_scenario(DEFAULT_SCENARIO), seed=0)  # camera enabled, render: auto
    station = built.systems["station"]
    assert not station.HasSubsystemNamed("endoscope") and _capture(built).renderer is None  # no renderer
    sim = Simulator(built.diagram)
    sim.AdvanceTo(0.5)
    frame = station.GetOutputPort(contract.ENDOSCOPE_IMAGE).Eval(station.GetMyContextFromRoot(sim.get_context()))
    assert frame.frame_index >= 12 and frame.rgb.max() == 0  # the stamped stream still flows, black


def _policy_episode(checkpoint, render_on_read: bool, duration_s: float):
    from lapdrake.builder import build_diagram
    from lapdrake.simulation import simulate_built
    scenario = load_scenario(DEFAULT_SCENARIO)
    scenario.control.driver = "policy"
    scenario.control.policy_checkpoint = str(checkpoint)
    scenario.control.phase_source = "oracle"
    scenario.station.camera.render_on_read = render_on_read
    built = build_diagram(scenario, seed=0)
    context = built.diagram.CreateDefaultContext()
    summary = simulate_built(built, 0, duration_s, context=context)
    discrete = context.get_discrete_state()  # the plant's state (arms, appendix) and every discrete state
    state = np.concatenate([discrete.get_vector(i).CopyToVector() for i in range(discrete.num_groups())])
    return built, summary, state


def test_a_policy_episode_is_the_same_when_only_its_read_frames_render(tiny_checkpoint):
    duration_s = 2.5
    _, eager, eager_state = _policy_episode(tiny_checkpoint, False, duration_s)
    lazy_built, lazy, lazy_state = _policy_episode(tiny_checkpoint, True, duration_s)
    for key in ("stages", "stage_times_s", "trocar_violation", "grasp_depth_mm", "energy", "ended_by"):
        assert lazy[key] == eager[key], key
    for arm in contract.ARMS:
        assert lazy["max_rcm_error_mm"][arm] == pytest.approx(eager["max_rcm_error_mm"][arm], abs=1e-9)
    # Both end together (the one-step policy's random reach may end it early by a trocar violation).
    assert lazy["sim_s"] == eager["sim_s"] >= 1.0
    np.testing.assert_array_equal(lazy_state, eager_state)  # the same pixels in, the same episode out
    renders = _capture(lazy_built).renderer.render_count
    frames = int(round(eager["sim_s"] * 30))  # the 30 Hz camera's captures, every one rendered when eager
    # On-demand inference (n_exec 3: one step in three infers) reads n_obs = 2 frames per inference, the
    # older of which the step before may have read: far fewer renders than frames, and some.
    assert 0 < renders <= frames / 3 + 2, renders
