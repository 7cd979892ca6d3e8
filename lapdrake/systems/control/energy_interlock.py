"""The energy interlock: five gates between the policy's energy request and the generator (docs/design.md §6)."""

# No `from __future__ import annotations`: yaml_load_typed needs real field types, not strings.
import copy
import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem
from lapdrake.contract import ImmutableValue


class InterlockReason:
    """Reason codes of an interlock decision (plain strings, so logs and YAML stay readable)."""

    GRANTED = "GRANTED"
    IDLE = "IDLE"  # Request below the activation threshold: neither a grant nor a denial.
    STALE = "STALE"
    DISARMED = "DISARMED"
    NO_OPERATOR = "NO_OPERATOR"
    JAW_OPEN = "JAW_OPEN"
    SINGLE_REQUEST = "SINGLE_REQUEST"


# When several gates fail, the decision reports the first failing gate in this order: first whether the
# data can be trusted at all, then the system-level gates (armed, operator), then the instrument (jaw),
# then the request pattern.
DENIAL_ORDER = (
    InterlockReason.STALE,
    InterlockReason.DISARMED,
    InterlockReason.NO_OPERATOR,
    InterlockReason.JAW_OPEN,
    InterlockReason.SINGLE_REQUEST,
)


@dataclasses.dataclass
class EnergyInterlockParams:
    """Scenario parameters (loaded with `yaml_load_typed`, hence a plain, non-frozen dataclass).

    period_s: the decision rate; the action rate of the policy (10 Hz).
    activation_threshold: a request counts when `energy_request >= activation_threshold`.
    jaw_closed_max: the cutting (right) jaw counts as closed when its measured aperture (0 closed … 1
        open) is at most this.
    """

    period_s: float = 0.1
    activation_threshold: float = 0.5
    jaw_closed_max: float = 0.1


@dataclasses.dataclass(frozen=True)
class InterlockDecision(ImmutableValue):
    """One tick's decision: `granted` is True only with reason GRANTED."""

    time_s: float = 0.0
    granted: bool = False
    reason: str = InterlockReason.IDLE


@dataclasses.dataclass(frozen=True)
class InterlockLog(ImmutableValue):
    """Every grant and denial (idle ticks are not logged), with running totals.

    entries: decisions with reason != IDLE, oldest first.
    granted_s: total time energised (ticks granted × period).
    granted_with_jaw_open_s: time energised while the measured jaw aperture exceeded jaw_closed_max,
        computed from the jaw input separately from the gate logic, as a check. Must stay 0.
    denial_counts: (reason, count) pairs in DENIAL_ORDER; see `denials_by_reason`.
    """

    entries: tuple = ()
    granted_s: float = 0.0
    granted_with_jaw_open_s: float = 0.0
    denial_counts: tuple = tuple((reason, 0) for reason in DENIAL_ORDER)


    @property
    def denials_by_reason(self) -> dict[str, int]:
        return dict(self.denial_counts)

    @property
    def num_denials(self) -> int:
        return sum(count for _, count in self.denial_counts)

    @property
    def num_grants(self) -> int:
        return sum(1 for e in self.entries if e.granted)

    def appended(self, decision: InterlockDecision, period_s: float, jaw_open: bool) -> "InterlockLog":
        if decision.reason == InterlockReason.IDLE:
            return self
        granted_s = self.granted_s
        granted_with_jaw_open_s = self.granted_with_jaw_open_s
        counts = self.denial_counts
        if decision.granted:
            granted_s += period_s
            if jaw_open:
                granted_with_jaw_open_s += period_s
        else:
            counts = tuple((r, c + (r == decision.reason)) for r, c in counts)
        return InterlockLog(self.entries + (decision,), granted_s, granted_with_jaw_open_s, counts)


@dataclasses.dataclass(frozen=True)
class _InterlockState(ImmutableValue):
    previous_request: bool = False
    decision: InterlockDecision = InterlockDecision()
    log: InterlockLog = InterlockLog()


def _is_true(x: float) -> bool:
    """A boolean-valued input: true at ≥ 0.5. NaN is false."""
    return bool(x >= 0.5)


class EnergyInterlock(LeafSystem):
    """
    .. pydrake_system::

        name: EnergyInterlock
        input_ports:
        - energy_request
        - cutting_jaw_aperture
        - armed
        - operator_enable
        - stale
        output_ports:
        - energy_command
        - decision
        - log

    Every `period_s` (default 0.1 s, the action rate) decides whether to energise the cutting
    instrument. A grant needs all five gates of docs/design.md §6:

    1. activation threshold: `energy_request` ≥ `activation_threshold`;
    2. two consecutive requests: this tick's and the previous tick's requests both above threshold (a
       tick with stale data does not count as a previous request);
    3. cutting jaw closed: `cutting_jaw_aperture` ≤ `jaw_closed_max`;
    4. `armed` ≥ 0.5;
    5. `operator_enable` (dead-man) ≥ 0.5;

    and fresh data: `stale` ≥ 0.5 (a logger or robot stream silent past its bound) disarms energy.
    A tick whose request is below threshold is IDLE (neither grant nor denial). Otherwise the decision
    is GRANTED or the first failing gate in `DENIAL_ORDER`. Every input is fail-safe on NaN.

    `energy_command` (BasicVector(1), 0 or 1) and `decision` (InterlockDecision) hold the latest
    decision until the next tick; `log` (InterlockLog) holds every grant and denial with its reason and
    the running totals. Outputs depend on state only (no direct feedthrough).

    The update is also declared as a forced event, so a driver or test can decide "now" with
    `ExecuteForcedEvents`.
    """

    def __init__(self, params: EnergyInterlockParams = EnergyInterlockParams()):
        LeafSystem.__init__(self)
        # However the parameters came (a scenario checks them too), none may defeat a gate: a threshold
        # at or below zero grants with no request, a closed-jaw bound at 1 grants with the jaw open.
        if not (params.period_s > 0 and 0 < params.activation_threshold <= 1 and 0 <= params.jaw_closed_max < 1):
            raise ValueError(f"EnergyInterlockParams {params} would defeat a gate: need period_s > 0, "
                             "0 < activation_threshold ≤ 1, 0 ≤ jaw_closed_max < 1")
        self._params = copy.deepcopy(params)
        self._request = self.DeclareVectorInputPort("energy_request", 1)
        self._jaw = self.DeclareVectorInputPort("cutting_jaw_aperture", 1)
        self._armed = self.DeclareVectorInputPort("armed", 1)
        self._operator = self.DeclareVectorInputPort("operator_enable", 1)
        self._stale = self.DeclareVectorInputPort("stale", 1)

        self._state_index = self.DeclareAbstractState(AbstractValue.Make(_InterlockState()))
        state_ticket = {self.abstract_state_ticket(self._state_index)}
        self.DeclareVectorOutputPort("energy_command", 1, self._calc_energy_command,
                                     prerequisites_of_calc=state_ticket)
        self.DeclareAbstractOutputPort("decision", lambda: AbstractValue.Make(InterlockDecision()),
                                       self._calc_decision, prerequisites_of_calc=state_ticket)
        self.DeclareAbstractOutputPort("log", lambda: AbstractValue.Make(InterlockLog()),
                                       self._calc_log, prerequisites_of_calc=state_ticket)

        self.DeclarePeriodicUnrestrictedUpdateEvent(self._params.period_s, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    @property
    def params(self) -> EnergyInterlockParams:
        return copy.deepcopy(self._params)

    def _decide(self, request_above: bool, previous_request: bool, jaw_aperture: float, armed: bool,
                operator: bool, stale: bool) -> str:
        if not request_above:
            return InterlockReason.IDLE
        failed = {
            InterlockReason.STALE: stale,
            InterlockReason.DISARMED: not armed,
            InterlockReason.NO_OPERATOR: not operator,
            InterlockReason.JAW_OPEN: not bool(jaw_aperture <= self._params.jaw_closed_max),
            InterlockReason.SINGLE_REQUEST: not previous_request,
        }
        for reason in DENIAL_ORDER:
            if failed[reason]:
                return reason
        return InterlockReason.GRANTED

    def _update(self, context, state):
        old = context.get_abstract_state(self._state_index).get_value()
        request = float(self._request.Eval(context)[0])
        jaw_aperture = float(self._jaw.Eval(context)[0])
        armed = _is_true(float(self._armed.Eval(context)[0]))
        operator = _is_true(float(self._operator.Eval(context)[0]))
        stale = not bool(float(self._stale.Eval(context)[0]) < 0.5)  # NaN counts as stale.

        request_above = bool(request >= self._params.activation_threshold)
        reason = self._decide(request_above, old.previous_request, jaw_aperture, armed, operator, stale)
        decision = InterlockDecision(float(context.get_time()), reason == InterlockReason.GRANTED, reason)
        # The independent check: re-read the raw aperture, not the gate's verdict.
        jaw_open = not (np.isfinite(jaw_aperture) and jaw_aperture <= self._params.jaw_closed_max)
        log = old.log.appended(decision, self._params.period_s, jaw_open)
        new = _InterlockState(previous_request=request_above and not stale, decision=decision, log=log)
        state.get_mutable_abstract_state(self._state_index).set_value(new)

    def _state(self, context) -> _InterlockState:
        return context.get_abstract_state(self._state_index).get_value()

    def _calc_energy_command(self, context, output: BasicVector):
        output.SetAtIndex(0, 1.0 if self._state(context).decision.granted else 0.0)

    def _calc_decision(self, context, output):
        output.set_value(self._state(context).decision)

    def _calc_log(self, context, output):
        output.set_value(self._state(context).log)
