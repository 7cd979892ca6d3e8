"""PhaseSource: oracle pass-through, manual keypress/Meshcat phase, TCN phase that only advances."""

import threading

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from pydrake.systems.analysis import Simulator

from lapdrake.systems.control.phase_source import NEXT_PHASE_BUTTON, PhaseSource


def _tick(system, context, t, oracle=None, predicted=None):
    if oracle is not None:
        system.GetInputPort("oracle_phase").FixValue(context, np.asarray(oracle, float))
    if predicted is not None:
        system.GetInputPort("predicted_phase").FixValue(context, np.asarray(predicted, float))
    context.SetTime(t)
    system.ExecuteForcedEvents(context)
    return system.GetOutputPort("phase").Eval(context).copy()


class FakeMeshcat:
    """Meshcat's button API; clicks arrive from the browser, here from the test."""

    def __init__(self):
        self.buttons, self.clicks = [], 0

    def AddButton(self, name, keycode=""):
        self.buttons.append(name)

    def GetButtonClicks(self, name):
        assert name in self.buttons
        return self.clicks


def test_oracle_passes_through_and_may_go_back():
    system = PhaseSource("oracle")
    context = system.CreateDefaultContext()
    np.testing.assert_array_equal(_tick(system, context, 0.0, oracle=[2, 0.5, 0.3]), [2, 0.5, 0.3])
    np.testing.assert_array_equal(_tick(system, context, 0.1, oracle=[1, 0.1, 0.9]), [1, 0.1, 0.9])


def test_oracle_samples_at_10hz_in_simulator():
    system = PhaseSource("oracle")
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    system.GetInputPort("oracle_phase").FixValue(context, [1.0, 0.25, 0.5])
    simulator.Initialize()
    np.testing.assert_array_equal(system.GetOutputPort("phase").Eval(context), [1.0, 0.25, 0.5])
    simulator.AdvanceTo(0.05)  # Includes the tick at t = 0.
    system.GetInputPort("oracle_phase").FixValue(context, [2.0, 0.0, 1.0])
    np.testing.assert_array_equal(system.GetOutputPort("phase").Eval(context), [1.0, 0.25, 0.5])
    simulator.AdvanceTo(0.15)  # The tick at 0.1 s.
    np.testing.assert_array_equal(system.GetOutputPort("phase").Eval(context), [2.0, 0.0, 1.0])
    assert not system.HasDirectFeedthrough(0, 0) and not system.HasDirectFeedthrough(1, 0)


def test_manual_advances_on_keypress_and_takes_timing_from_prediction():
    system = PhaseSource("manual")
    context = system.CreateDefaultContext()
    # The prediction's ordinal (3) is ignored; its timing channels are kept.
    np.testing.assert_array_equal(_tick(system, context, 0.0, oracle=[2, 0.9, 0.9], predicted=[3, 0.2, 0.7]),
                                  [0, 0.2, 0.7])
    system.advance()
    np.testing.assert_array_equal(_tick(system, context, 0.1), [1, 0.2, 0.7])
    for _ in range(10):
        system.advance()
    assert _tick(system, context, 0.2)[0] == 3  # Stops at the last phase.


def test_manual_timing_falls_back_to_oracle_then_zero():
    system = PhaseSource("manual", initial_phase=1)
    context = system.CreateDefaultContext()
    np.testing.assert_array_equal(_tick(system, context, 0.0, oracle=[3, 0.4, 0.6]), [1, 0.4, 0.6])
    bare = system.CreateDefaultContext()
    np.testing.assert_array_equal(_tick(system, bare, 0.0), [1, 0.0, 0.0])


def test_manual_advance_is_thread_safe():
    system = PhaseSource("manual")
    context = system.CreateDefaultContext()
    _tick(system, context, 0.0)
    threads = [threading.Thread(target=system.advance) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert _tick(system, context, 0.1)[0] == 2


def test_manual_meshcat_button_advances_phase():
    meshcat = FakeMeshcat()
    system = PhaseSource("manual", meshcat=meshcat)
    assert meshcat.buttons == [NEXT_PHASE_BUTTON]
    context = system.CreateDefaultContext()
    assert _tick(system, context, 0.0)[0] == 0
    meshcat.clicks = 1
    assert _tick(system, context, 0.1)[0] == 1
    assert _tick(system, context, 0.2)[0] == 1  # A click counts once.
    meshcat.clicks = 2
    system.advance()
    assert _tick(system, context, 0.3)[0] == 3


def test_manual_with_real_meshcat_polls_button():
    from pydrake.geometry import StartMeshcat

    meshcat = StartMeshcat()
    system = PhaseSource("manual", meshcat=meshcat)
    context = system.CreateDefaultContext()
    assert _tick(system, context, 0.0)[0] == 0
    assert meshcat.GetButtonClicks(NEXT_PHASE_BUTTON) == 0


def test_manual_discards_presses_before_initialization():
    system = PhaseSource("manual")
    system.advance()  # E.g. left over from the previous episode.
    simulator = Simulator(system)
    simulator.Initialize()
    context = simulator.get_context()
    assert system.GetOutputPort("phase").Eval(context)[0] == 0
    system.advance()
    simulator.AdvanceTo(0.15)
    assert system.GetOutputPort("phase").Eval(context)[0] == 1


def test_tcn_passes_prediction_but_phase_only_advances():
    system = PhaseSource("tcn")
    context = system.CreateDefaultContext()
    np.testing.assert_array_equal(_tick(system, context, 0.0, predicted=[0.2, 0.1, 0.8]), [0, 0.1, 0.8])
    np.testing.assert_array_equal(_tick(system, context, 0.1, predicted=[1.6, 0.0, 1.0]), [2, 0.0, 1.0])
    np.testing.assert_array_equal(_tick(system, context, 0.2, predicted=[1.0, 0.5, 0.5]), [2, 0.5, 0.5])
    np.testing.assert_array_equal(_tick(system, context, 0.3, predicted=[np.nan, 0.6, 0.4]), [2, 0.5, 0.5])
    np.testing.assert_array_equal(_tick(system, context, 0.4, predicted=[7.0, 0.6, 0.4]), [3, 0.6, 0.4])


@settings(max_examples=40, deadline=None)
@given(st.lists(st.one_of(st.floats(-2, 6), st.just(float("nan")), st.just("press")), max_size=25))
def test_manual_and_tcn_phase_never_goes_backward(events):
    for mode in ("manual", "tcn"):
        system = PhaseSource(mode)
        context = system.CreateDefaultContext()
        previous = 0.0
        for k, event in enumerate(events):
            if event == "press":
                system.advance()
                predicted = [0.0, 0.0, 0.0]
            else:
                predicted = [event, 0.3, 0.7]
            phase = _tick(system, context, 0.1 * k, predicted=predicted)
            assert previous <= phase[0] <= 3
            assert phase[0] == int(phase[0])
            previous = phase[0]


def test_rejects_unknown_mode():
    with pytest.raises(ValueError, match="phase mode"):
        PhaseSource("keyboard")
