"""The per-arm safety governor between the RCM IK and the station (docs/design.md §6)."""

# No `from __future__ import annotations`: yaml_load_typed needs real field types, not strings.
import copy
import dataclasses
import math
from typing import Callable, Optional

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from lapdrake.contract import ImmutableValue, NUM_JOINTS


class GovernorMode:
    OK = "OK"
    HOLD = "HOLD"  # Holds the last accepted command; recovers when the cause clears.
    ABORT = "ABORT"  # Holds the last accepted command; latched for the life of the Context.


class GovernorReason:
    NONE = "NONE"
    INITIALIZING = "INITIALIZING"  # Before the first update.
    # ABORT reasons, in the order they are checked.
    RCM_ERROR = "RCM_ERROR"
    JOINT_LIMIT_EXCEEDED = "JOINT_LIMIT_EXCEEDED"
    POOR_CONDITIONING = "POOR_CONDITIONING"
    # HOLD reasons, in the order they are checked.
    NAN = "NAN"
    STALE = "STALE"
    NOT_ENGAGED = "NOT_ENGAGED"
    JOINT_LIMIT = "JOINT_LIMIT"


@dataclasses.dataclass
class SafetyGovernorParams:
    """Scenario parameters (loaded with `yaml_load_typed`, hence a plain, non-frozen dataclass).

    period_s: the governor rate (100 Hz).
    abort_rcm_error_m: latched abort while engaged when the RCM error exceeds this (5 mm on hardware).
    joint_limit_margin_rad: no motion toward a joint limit within this distance of it.
    min_inverse_condition: hand-over is refused when conditioning(q) is below this.
    stale_after_s: hold when `input_age_s` reaches this.
    """

    period_s: float = 0.01
    abort_rcm_error_m: float = 0.005
    joint_limit_margin_rad: float = 0.05
    min_inverse_condition: float = 0.02
    stale_after_s: float = 0.25


@dataclasses.dataclass(frozen=True)
class GovernorStatus(ImmutableValue):
    """mode: GovernorMode; reason: GovernorReason; time_s: the tick that decided it; since_s: when this
    mode and reason began."""

    mode: str = GovernorMode.HOLD
    reason: str = GovernorReason.INITIALIZING
    time_s: float = 0.0
    since_s: float = 0.0


@dataclasses.dataclass(frozen=True)
class _GovernorFlags(ImmutableValue):
    status: GovernorStatus = GovernorStatus()
    initialized: bool = False  # The held command has been set from a measured q.
    handed_over: bool = False  # Engaged and accepted at hand-over (reset when engage drops).


class SafetyGovernor(LeafSystem):
    """
    .. pydrake_system::

        name: SafetyGovernor
        input_ports:
        - position_command_in
        - rcm_error
        - robot_state
        - engage
        - input_age_s
        output_ports:
        - position_command
        - status
        - energy_inhibit

    One per arm, every `period_s` (default 10 ms), between the RCM IK (`position_command_in`, 7 joint
    positions) and the station. Each tick it decides a mode, checking in this order:

    ABORT (latched): while engaged, `rcm_error` (metres) > `abort_rcm_error_m` (RCM_ERROR); measured
    q (first 7 of `robot_state`, q then v) beyond [q_min, q_max] (JOINT_LIMIT_EXCEEDED); at hand-over
    (the first valid tick after `engage` rises to ≥ 0.5) `conditioning(q)`, the inverse condition number
    of the task Jacobian at the measured q, below `min_inverse_condition` or non-finite
    (POOR_CONDITIONING: refused to take a poorly conditioned IK branch).

    HOLD (recovers when the cause clears): NaN in any input (NAN); `input_age_s`, the age of the
    freshest observation feeding the controller, ≥ `stale_after_s` (STALE); `engage` < 0.5
    (NOT_ENGAGED); a command that moves a joint toward its limit while within `joint_limit_margin_rad`
    of it, i.e. the command's clearance is inside the margin and not larger than the measured clearance
    (JOINT_LIMIT: the arm stops near limits but may back away).

    OK: the command is accepted. `position_command` is the last command accepted while OK (before any,
    the first finite measured q), so it lags the input by one tick and has no direct feedthrough.
    `energy_inhibit` is 1 unless the mode is OK; `status` is a GovernorStatus. `conditioning=None`
    skips the hand-over check. The update is also a forced event (for `ExecuteForcedEvents`).
    """

    def __init__(self, params: SafetyGovernorParams, q_min, q_max,
                 conditioning: Optional[Callable[[np.ndarray], float]] = None, q_initial=None):
        LeafSystem.__init__(self)
        # However the parameters came (a scenario checks its tighter ranges too), none may defeat a gate:
        # a non-positive or non-finite abort never aborts, a conditioning minimum of 0 accepts a singular
        # hand-over, a negative margin lets the arm reach its limit, an infinite stale time never holds.
        p = params
        if not (0 < p.period_s < math.inf and 0 < p.abort_rcm_error_m < math.inf
                and 0 <= p.joint_limit_margin_rad < math.inf and 0 < p.min_inverse_condition < math.inf
                and 0 < p.stale_after_s < math.inf):
            raise ValueError(f"SafetyGovernorParams {params} would defeat a gate: need period_s, "
                             "abort_rcm_error_m, min_inverse_condition and stale_after_s finite and > 0, "
                             "joint_limit_margin_rad finite and ≥ 0")
        self._params = copy.deepcopy(params)
        self._q_min = np.asarray(q_min, float).reshape(NUM_JOINTS)
        self._q_max = np.asarray(q_max, float).reshape(NUM_JOINTS)
        self._conditioning = conditioning
        q_default = (0.5 * (self._q_min + self._q_max) if q_initial is None
                     else np.asarray(q_initial, float).reshape(NUM_JOINTS))

        self._command_in = self.DeclareVectorInputPort("position_command_in", NUM_JOINTS)
        self._rcm_error = self.DeclareVectorInputPort("rcm_error", 1)
        self._robot_state = self.DeclareVectorInputPort("robot_state", 2 * NUM_JOINTS)
        self._engage = self.DeclareVectorInputPort("engage", 1)
        self._input_age = self.DeclareVectorInputPort("input_age_s", 1)

        self._command_index = self.DeclareDiscreteState(q_default)
        self._flags_index = self.DeclareAbstractState(AbstractValue.Make(_GovernorFlags()))
        command_ticket = {self.discrete_state_ticket(self._command_index)}
        flags_ticket = {self.abstract_state_ticket(self._flags_index)}
        self.DeclareVectorOutputPort("position_command", NUM_JOINTS, self._calc_position_command,
                                     prerequisites_of_calc=command_ticket)
        self.DeclareAbstractOutputPort("status", lambda: AbstractValue.Make(GovernorStatus()),
                                       self._calc_status, prerequisites_of_calc=flags_ticket)
        self.DeclareVectorOutputPort("energy_inhibit", 1, self._calc_energy_inhibit,
                                     prerequisites_of_calc=flags_ticket)

        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._params.period_s, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)

    def _clearance(self, q: np.ndarray) -> np.ndarray:
        """Per joint distance to the nearer limit (negative beyond it)."""
        return np.minimum(q - self._q_min, self._q_max - q)

    def _initialize(self, context, state):
        q = np.asarray(self._robot_state.Eval(context))[:NUM_JOINTS]
        if np.all(np.isfinite(q)):
            state.get_mutable_discrete_state(self._command_index).SetFromVector(q)
            state.get_mutable_abstract_state(self._flags_index).set_value(_GovernorFlags(initialized=True))

    def _update(self, context, state):
        p = self._params
        t = float(context.get_time())
        flags = context.get_abstract_state(self._flags_index).get_value()
        held = np.array(context.get_discrete_state(self._command_index).value())
        command = np.asarray(self._command_in.Eval(context), float)
        rcm_error = float(self._rcm_error.Eval(context)[0])
        x = np.asarray(self._robot_state.Eval(context), float)
        q = x[:NUM_JOINTS]
        engage = float(self._engage.Eval(context)[0])
        input_age = float(self._input_age.Eval(context)[0])

        initialized = flags.initialized
        if not initialized and np.all(np.isfinite(q)):
            held, initialized = q.copy(), True
        engaged = bool(engage >= 0.5)
        handed_over = flags.handed_over and engaged

        mode, reason = self._decide(flags.status, command, rcm_error, x, engage, input_age)
        if mode == GovernorMode.OK and not handed_over:
            value = self._conditioning(q) if self._conditioning is not None else np.inf
            if not bool(value >= p.min_inverse_condition):
                mode, reason = GovernorMode.ABORT, GovernorReason.POOR_CONDITIONING
            else:
                handed_over = True
        if mode == GovernorMode.OK:
            clearance_command = self._clearance(command)
            if np.any((clearance_command < p.joint_limit_margin_rad)
                      & (clearance_command <= self._clearance(q))):
                mode, reason = GovernorMode.HOLD, GovernorReason.JOINT_LIMIT
        if mode == GovernorMode.OK:
            held = command.copy()

        old = flags.status
        since = old.since_s if (old.mode, old.reason) == (mode, reason) else t
        status = GovernorStatus(mode, reason, t, since)
        state.get_mutable_discrete_state(self._command_index).SetFromVector(held)
        state.get_mutable_abstract_state(self._flags_index).set_value(
            _GovernorFlags(status, initialized, handed_over))

    def _decide(self, old: GovernorStatus, command, rcm_error, x, engage, input_age):
        """Mode and reason from the latch and the checks that need no hand-over bookkeeping."""
        p = self._params
        if old.mode == GovernorMode.ABORT:
            return old.mode, old.reason
        q = x[:NUM_JOINTS]
        engaged = bool(engage >= 0.5)
        if engaged and np.isfinite(rcm_error) and rcm_error > p.abort_rcm_error_m:
            return GovernorMode.ABORT, GovernorReason.RCM_ERROR
        if np.all(np.isfinite(q)) and np.any(self._clearance(q) < 0.0):
            return GovernorMode.ABORT, GovernorReason.JOINT_LIMIT_EXCEEDED
        inputs = np.concatenate([command, [rcm_error], x, [engage], [input_age]])
        if not np.all(np.isfinite(inputs)):
            return GovernorMode.HOLD, GovernorReason.NAN
        if not input_age < p.stale_after_s:
            return GovernorMode.HOLD, GovernorReason.STALE
        if not engaged:
            return GovernorMode.HOLD, GovernorReason.NOT_ENGAGED
        return GovernorMode.OK, GovernorReason.NONE

    def _status(self, context) -> GovernorStatus:
        return context.get_abstract_state(self._flags_index).get_value().status

    def _calc_position_command(self, context, output: BasicVector):
        output.SetFromVector(context.get_discrete_state(self._command_index).value())

    def _calc_status(self, context, output):
        output.set_value(self._status(context))

    def _calc_energy_inhibit(self, context, output: BasicVector):
        output.SetAtIndex(0, 0.0 if self._status(context).mode == GovernorMode.OK else 1.0)
