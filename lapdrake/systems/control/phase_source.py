"""The phase conditioning of the policy: oracle, manual (shared autonomy) or TCN (docs/design.md §5)."""

from __future__ import annotations

import threading

import numpy as np
from pydrake.systems.framework import LeafSystem

from lapdrake.contract import PHASES

PHASE_MODES = ("oracle", "manual", "tcn")
NEXT_PHASE_BUTTON = "Next phase"
_LAST_PHASE = len(PHASES) - 1

# Discrete state layout.
_PHASE = slice(0, 3)  # The output: ordinal, fraction of phase elapsed, normalised time to next boundary.
_ORDINAL = 3  # The latched ordinal (manual and tcn modes).
_PRESSES_SEEN = 4  # advance() calls already applied.
_CLICKS_SEEN = 5  # Meshcat button clicks already applied.


class PhaseSource(LeafSystem):
    """
    .. pydrake_system::

        name: PhaseSource
        input_ports:
        - oracle_phase
        - predicted_phase
        output_ports:
        - phase

    Every `period_s` (default 0.1 s, the action rate) it samples the policy's phase conditioning,
    `phase` = [ordinal index 0..3 of contract.PHASES as a float, fraction of the phase elapsed,
    normalised time to the next boundary]. Both inputs have that layout.

    - "oracle": `oracle_phase` (from the simulator's state) passes through.
    - "manual" (shared autonomy): the ordinal starts at `initial_phase` and advances by one per call of
      the thread-safe `advance()` (e.g. from a keyboard thread) and per click of the Meshcat button
      "Next phase" (polled each period with `meshcat.GetButtonClicks`) when a Meshcat is given; it
      stops at the last phase and never goes back. Manual replaces only the ordinal: the timing
      channels come from `predicted_phase` when it is connected, else from `oracle_phase` when that is,
      else are 0.
    - "tcn": `predicted_phase` passes through, except that the ordinal (rounded, clipped to 0..3) may
      only advance: the state keeps the largest ordinal seen. A non-finite prediction holds the output.

    Only the inputs a mode reads need be connected. The output comes from state only (no
    feedthrough); an initialization event samples once at the start, and the update is also a forced
    event (for `ExecuteForcedEvents`). Presses and clicks made before the initialization event are
    discarded (they belong to a previous episode).

    The press counter behind `advance()` is the one value kept outside the Context, on purpose: it is
    the button itself (a device, like Meshcat's click count), written from another thread. What an
    episode has consumed of it lives in the Context (discrete state), so every Context, cloned or
    reset, applies each press once, from its own initialization on.
    """

    def __init__(self, mode: str, meshcat=None, period_s: float = 0.1, initial_phase: int = 0):
        LeafSystem.__init__(self)
        if mode not in PHASE_MODES:
            raise ValueError(f"phase mode {mode!r} is not one of {PHASE_MODES}")
        if not 0 <= int(initial_phase) <= _LAST_PHASE:
            raise ValueError(f"initial_phase {initial_phase} is not in 0..{_LAST_PHASE}")
        self._mode = mode
        self._meshcat = meshcat if mode == "manual" else None
        self._lock = threading.Lock()
        self._presses = 0  # Written by advance() from any thread; read by the update. Not state.

        self._oracle = self.DeclareVectorInputPort("oracle_phase", 3)
        self._predicted = self.DeclareVectorInputPort("predicted_phase", 3)
        x0 = np.zeros(6)
        x0[0] = x0[_ORDINAL] = float(initial_phase)
        self._state_index = self.DeclareDiscreteState(x0)
        self.DeclareVectorOutputPort(
            "phase", 3,
            lambda context, output: output.SetFromVector(
                context.get_discrete_state(self._state_index).value()[_PHASE]),
            prerequisites_of_calc={self.discrete_state_ticket(self._state_index)})

        if self._meshcat is not None:
            self._meshcat.AddButton(NEXT_PHASE_BUTTON)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareForcedDiscreteUpdateEvent(self._update)

    @property
    def mode(self) -> str:
        return self._mode

    def advance(self) -> None:
        """Requests the next phase (manual mode). Safe to call from any thread."""
        with self._lock:
            self._presses += 1

    def _counters(self) -> tuple[int, int]:
        with self._lock:
            presses = self._presses
        clicks = self._meshcat.GetButtonClicks(NEXT_PHASE_BUTTON) if self._meshcat is not None else 0
        return presses, clicks

    def _initialize(self, context, discrete_state):
        x = np.array(context.get_discrete_state(self._state_index).value())
        x[_PRESSES_SEEN], x[_CLICKS_SEEN] = self._counters()
        self._sample(context, x)
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(x)

    def _update(self, context, discrete_state):
        x = np.array(context.get_discrete_state(self._state_index).value())
        self._sample(context, x)
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(x)

    def _sample(self, context, x: np.ndarray) -> None:
        """Updates the state vector x in place from the inputs (and, in manual mode, the counters)."""
        if self._mode == "oracle":
            x[_PHASE] = self._oracle.Eval(context)
        elif self._mode == "manual":
            presses, clicks = self._counters()
            steps = (presses - x[_PRESSES_SEEN]) + (clicks - x[_CLICKS_SEEN])
            x[_ORDINAL] = min(x[_ORDINAL] + max(steps, 0), _LAST_PHASE)
            x[_PRESSES_SEEN], x[_CLICKS_SEEN] = presses, clicks
            if self._predicted.HasValue(context):
                timing = np.asarray(self._predicted.Eval(context))[1:]
            elif self._oracle.HasValue(context):
                timing = np.asarray(self._oracle.Eval(context))[1:]
            else:
                timing = np.zeros(2)
            x[_PHASE] = [x[_ORDINAL], *timing]
        else:  # tcn
            predicted = np.asarray(self._predicted.Eval(context), float)
            if not np.all(np.isfinite(predicted)):
                return
            ordinal = float(np.clip(np.round(predicted[0]), 0, _LAST_PHASE))
            x[_ORDINAL] = max(x[_ORDINAL], ordinal)
            x[_PHASE] = [x[_ORDINAL], predicted[1], predicted[2]]
