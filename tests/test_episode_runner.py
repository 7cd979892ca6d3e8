"""The one episode runner (lapdrake.episode_runner): chunks, stopping, limits, errors and Ctrl-C."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from lapdrake.episode_runner import DURATION, INTERRUPTED, STOPPED, WALL_LIMIT, chunk_ends, run_chunks


class _Clock(LeafSystem):
    """A 1 kHz periodic update that raises `error` once time passes `fail_at_s`."""

    def __init__(self, fail_at_s=np.inf, error=RuntimeError("A mesh field element was degenerate.\nmore")):
        super().__init__()
        self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(1e-3, 0.0, self._update)
        self._fail_at_s, self._error = fail_at_s, error

    def _update(self, context, state):
        if context.get_time() >= self._fail_at_s:
            raise self._error
        state.get_mutable_vector().SetAtIndex(0, context.get_time())
        return EventStatus.Succeeded()


def _simulator(**kw):
    builder = DiagramBuilder()
    builder.AddSystem(_Clock(**kw))
    simulator = Simulator(builder.Build())
    simulator.Initialize()
    return simulator


def test_chunks_end_exactly_at_the_end_time():
    np.testing.assert_allclose(chunk_ends(0.0, 0.35, 0.1), [0.1, 0.2, 0.3, 0.35])
    np.testing.assert_allclose(chunk_ends(1.0, 1.2, 0.1), [1.1, 1.2])


def test_run_reports_each_chunk_and_reaches_the_end():
    seen = []
    outcome = run_chunks(_simulator(), 0.3, chunk_s=0.1, on_chunk=lambda t, wall: seen.append(t))
    assert outcome.ended_by == DURATION and not outcome.interrupted
    np.testing.assert_allclose(seen, [0.1, 0.2, 0.3])
    assert outcome.time_s == pytest.approx(0.3)


def test_on_chunk_returning_true_stops_the_run_there():
    outcome = run_chunks(_simulator(), 1.0, chunk_s=0.1, on_chunk=lambda t, wall: t >= 0.2 - 1e-9)
    assert outcome.ended_by == STOPPED and outcome.time_s == pytest.approx(0.2)


def test_a_wall_time_limit_ends_the_run_early():
    outcome = run_chunks(_simulator(), 100.0, chunk_s=0.05, wall_limit_s=0.0)
    assert outcome.ended_by == WALL_LIMIT and outcome.time_s == pytest.approx(0.05)


def test_drakes_error_becomes_the_episodes_ending_in_one_line():
    outcome = run_chunks(_simulator(fail_at_s=0.15), 1.0, chunk_s=0.1)
    assert outcome.ended_by == "simulator error: A mesh field element was degenerate."
    assert outcome.time_s < 0.2


def test_a_python_systems_own_exception_keeps_its_type():
    with pytest.raises(ValueError, match="bad value"):
        run_chunks(_simulator(fail_at_s=0.05, error=ValueError("bad value")), 1.0, chunk_s=0.1)


def test_ctrl_c_ends_the_run_as_interrupted_or_propagates_when_asked():
    def interrupt(t, wall):
        raise KeyboardInterrupt
    outcome = run_chunks(_simulator(), 1.0, chunk_s=0.1, on_chunk=interrupt)
    assert outcome.ended_by == INTERRUPTED and outcome.interrupted and outcome.time_s == pytest.approx(0.1)
    with pytest.raises(KeyboardInterrupt):
        run_chunks(_simulator(), 1.0, chunk_s=0.1, on_chunk=interrupt, catch_interrupt=False)


def test_a_custom_advance_is_what_moves_the_diagram():
    simulator = _simulator()
    asked = []
    outcome = run_chunks(simulator, 0.2, chunk_s=0.1,
                         advance=lambda t: (asked.append(t), simulator.AdvanceTo(t))[1])
    assert outcome.ended_by == DURATION
    np.testing.assert_allclose(asked, [0.1, 0.2])


def test_the_built_diagram_exports_what_callers_read():
    from pydrake.systems.analysis import Simulator as S
    from lapdrake.builder import build_diagram
    from lapdrake.scenario import load_scenario
    built = build_diagram(load_scenario().with_overrides({"station.camera.enabled": False}), seed=0)
    for name in ("stages", "stage_times", "max_rcm_error", "grasp_depth", "energy_log",
                 "left_governor_status", "right_governor_status"):
        assert built.has_output(name), name
    assert not built.has_output("hardware_report")  # a SimStation has no wire
    simulator = S(built.diagram)
    simulator.Initialize()
    stages = built.output(simulator.get_context(), "stages")
    assert len(stages) >= 6 and not any(stages)
    assert built.recorder is None and built.scripted_surgeon is not None


def test_on_chunk_may_name_the_ending_and_its_own_errors_propagate():
    outcome = run_chunks(_simulator(), 1.0, chunk_s=0.1, on_chunk=lambda t, wall: "trocar violation" if t > 0.25 else None)
    assert outcome.ended_by == "trocar violation" and outcome.time_s == pytest.approx(0.3)

    def broken(t, wall):
        raise RuntimeError("frames were missed")
    with pytest.raises(RuntimeError, match="frames were missed"):  # not Drake's: never a "simulator error"
        run_chunks(_simulator(), 1.0, chunk_s=0.1, on_chunk=broken)
