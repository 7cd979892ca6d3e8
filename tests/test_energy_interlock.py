"""EnergyInterlock: the five gates of docs/design.md §6, exercised through Drake contexts."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from pydrake.systems.analysis import Simulator

from lapdrake.systems.control.energy_interlock import (
    DENIAL_ORDER, EnergyInterlock, EnergyInterlockParams, InterlockDecision, InterlockLog,
    InterlockReason)

R = InterlockReason
PARAMS = EnergyInterlockParams()
INTERLOCK = EnergyInterlock(PARAMS)  # Stateless itself: one system, a fresh context per test.


def _fix(system, context, request, jaw, armed, operator, stale):
    for name, value in [("energy_request", request), ("cutting_jaw_aperture", jaw), ("armed", armed),
                        ("operator_enable", operator), ("stale", stale)]:
        system.GetInputPort(name).FixValue(context, [float(value)])


def _tick(system, context, t, **inputs):
    """One interlock decision at time t, through the forced update event."""
    context.SetTime(t)
    _fix(system, context, **inputs)
    system.ExecuteForcedEvents(context)
    decision = system.GetOutputPort("decision").Eval(context)
    command = system.GetOutputPort("energy_command").Eval(context)[0]
    assert command == (1.0 if decision.granted else 0.0)
    return decision


GOOD = dict(request=1.0, jaw=0.0, armed=1.0, operator=1.0, stale=0.0)


def _expected(request, previous, jaw_closed, armed, operator, stale):
    if not request:
        return R.IDLE
    failed = {R.STALE: stale, R.DISARMED: not armed, R.NO_OPERATOR: not operator,
              R.JAW_OPEN: not jaw_closed, R.SINGLE_REQUEST: not previous}
    return next((r for r in DENIAL_ORDER if failed[r]), R.GRANTED)


@pytest.mark.parametrize("request_, previous, jaw_closed, armed, operator, stale",
                         list(itertools.product([False, True], repeat=6)))
def test_interlock_truth_table(request_, previous, jaw_closed, armed, operator, stale):
    context = INTERLOCK.CreateDefaultContext()
    # Previous tick: everything good except possibly the request.
    _tick(INTERLOCK, context, 0.0, **{**GOOD, "request": 1.0 if previous else 0.0})
    decision = _tick(INTERLOCK, context, 0.1, request=0.9 if request_ else 0.1,
                     jaw=0.05 if jaw_closed else 0.3, armed=1.0 if armed else 0.0,
                     operator=1.0 if operator else 0.0, stale=1.0 if stale else 0.0)
    expected = _expected(request_, previous, jaw_closed, armed, operator, stale)
    assert decision == InterlockDecision(0.1, expected == R.GRANTED, expected)


def test_interlock_denies_single_request():
    context = INTERLOCK.CreateDefaultContext()
    assert _tick(INTERLOCK, context, 0.0, **GOOD).reason == R.SINGLE_REQUEST
    assert _tick(INTERLOCK, context, 0.1, **GOOD).reason == R.GRANTED
    assert _tick(INTERLOCK, context, 0.2, **{**GOOD, "request": 0.0}).reason == R.IDLE
    assert _tick(INTERLOCK, context, 0.3, **GOOD).reason == R.SINGLE_REQUEST


def test_interlock_thresholds_are_inclusive_and_configurable():
    system = EnergyInterlock(EnergyInterlockParams(activation_threshold=0.8, jaw_closed_max=0.2))
    context = system.CreateDefaultContext()
    assert _tick(system, context, 0.0, **{**GOOD, "request": 0.79}).reason == R.IDLE
    _tick(system, context, 0.1, **{**GOOD, "request": 0.8})
    assert _tick(system, context, 0.2, **{**GOOD, "request": 0.8, "jaw": 0.2}).granted
    assert _tick(system, context, 0.3, **{**GOOD, "jaw": 0.21}).reason == R.JAW_OPEN


def test_interlock_stale_tick_breaks_consecutive_requests():
    context = INTERLOCK.CreateDefaultContext()
    _tick(INTERLOCK, context, 0.0, **GOOD)
    assert _tick(INTERLOCK, context, 0.1, **{**GOOD, "stale": 1.0}).reason == R.STALE
    assert _tick(INTERLOCK, context, 0.2, **GOOD).reason == R.SINGLE_REQUEST
    assert _tick(INTERLOCK, context, 0.3, **GOOD).granted


def test_interlock_nan_inputs_fail_safe():
    context = INTERLOCK.CreateDefaultContext()
    _tick(INTERLOCK, context, 0.0, **GOOD)
    for key, reason in [("stale", R.STALE), ("armed", R.DISARMED), ("operator", R.NO_OPERATOR),
                        ("jaw", R.JAW_OPEN)]:
        assert _tick(INTERLOCK, context, 0.1, **{**GOOD, key: np.nan}).reason == reason
        _tick(INTERLOCK, context, 0.1, **GOOD)
    assert _tick(INTERLOCK, context, 0.2, **{**GOOD, "request": np.nan}).reason == R.IDLE


def test_interlock_log_records_grants_and_denials_with_totals():
    context = INTERLOCK.CreateDefaultContext()
    sequence = [GOOD, GOOD, GOOD, {**GOOD, "jaw": 0.5}, {**GOOD, "request": 0.0}, {**GOOD, "armed": 0}]
    for k, inputs in enumerate(sequence):
        _tick(INTERLOCK, context, 0.1 * k, **inputs)
    log = INTERLOCK.GetOutputPort("log").Eval(context)
    assert [(e.time_s, e.reason) for e in log.entries] == [
        (0.0, R.SINGLE_REQUEST), (0.1, R.GRANTED), (0.2, R.GRANTED), (pytest.approx(0.3), R.JAW_OPEN),
        (0.5, R.DISARMED)]
    assert log.granted_s == pytest.approx(2 * PARAMS.period_s)
    assert log.granted_with_jaw_open_s == 0.0
    assert log.denials_by_reason == {R.STALE: 0, R.DISARMED: 1, R.NO_OPERATOR: 0, R.JAW_OPEN: 1,
                                     R.SINGLE_REQUEST: 1}
    assert log.num_grants == 2 and log.num_denials == 3


def test_interlock_runs_periodically_at_action_rate_in_simulator():
    system = EnergyInterlock(EnergyInterlockParams(period_s=0.1))
    simulator = Simulator(system)
    context = simulator.get_mutable_context()
    _fix(system, context, **GOOD)
    simulator.AdvanceTo(0.95)
    log = system.GetOutputPort("log").Eval(context)
    # Ticks at 0.0 … 0.9: the first is a single request, the other nine are grants.
    assert [e.time_s for e in log.entries] == pytest.approx(np.arange(10) * 0.1)
    assert log.num_grants == 9
    assert system.GetOutputPort("energy_command").Eval(context)[0] == 1.0
    # Outputs come from state only: no algebraic loop through the interlock.
    assert not any(system.HasDirectFeedthrough(i, o) for i in range(5) for o in range(3))


_value = st.sampled_from([0.0, 0.05, 0.1, 0.3, 0.49, 0.5, 0.9, 1.0, float("nan")])


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(_value, _value, _value, _value, _value), min_size=1, max_size=30))
def test_interlock_never_grants_unsafely(sequence):
    context = INTERLOCK.CreateDefaultContext()
    previous_request_fresh = False
    expected_granted_s = 0.0
    for k, (request, jaw, armed, operator, stale) in enumerate(sequence):
        decision = _tick(INTERLOCK, context, 0.1 * k, request=request, jaw=jaw, armed=armed,
                         operator=operator, stale=stale)
        above = request >= PARAMS.activation_threshold
        if decision.granted:
            assert above and previous_request_fresh, "single request granted"
            assert jaw <= PARAMS.jaw_closed_max, "granted with the jaw open"
            assert armed >= 0.5, "granted while disarmed"
            assert operator >= 0.5, "granted without the operator"
            assert stale < 0.5, "granted on stale data"
            expected_granted_s += PARAMS.period_s
        assert (decision.reason == R.IDLE) == (not above), "idle exactly when below threshold"
        previous_request_fresh = above and stale < 0.5
    log = INTERLOCK.GetOutputPort("log").Eval(context)
    assert log.granted_with_jaw_open_s == 0.0
    assert log.granted_s == pytest.approx(expected_granted_s)
    assert len(log.entries) == log.num_grants + log.num_denials
    assert all(e.reason != R.IDLE for e in log.entries)
    for reason, count in log.denial_counts:
        assert count == sum(1 for e in log.entries if e.reason == reason)


def test_interlock_log_defaults_are_empty():
    log = InterlockLog()
    assert log.entries == () and log.num_denials == 0 and log.granted_s == 0.0


def test_params_load_from_scenario_yaml():
    from pydrake.common.yaml import yaml_load_typed

    params = yaml_load_typed(schema=EnergyInterlockParams, data="jaw_closed_max: 0.15\n")
    assert (params.jaw_closed_max, params.period_s) == (0.15, 0.1)


@pytest.mark.parametrize("bad", [dict(activation_threshold=-1.0), dict(activation_threshold=0.0),
                                 dict(jaw_closed_max=1.0), dict(jaw_closed_max=float("nan")),
                                 dict(period_s=-1.0)])
def test_the_interlock_refuses_parameters_that_defeat_a_gate(bad):
    import dataclasses as _dc
    with pytest.raises(ValueError, match="would defeat a gate"):
        EnergyInterlock(_dc.replace(EnergyInterlockParams(), **bad))
