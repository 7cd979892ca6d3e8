"""PhasePredictorSystem: the causal TCN phase predictor on the endoscope stream (docs/design.md §5)."""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lapdrake.contract import ENDOSCOPE_IMAGE, TimestampedImage


class PhasePredictorSystem(LeafSystem):
    """
    .. pydrake_system::

        name: PhasePredictorSystem
        input_ports:
        - endoscope_image
        output_ports:
        - predicted_phase

    Every `frame_dt_s` of the predictor's config (the frame spacing it was trained on) it takes the
    newest `endoscope_image` (AbstractValue[TimestampedImage]), adds its frozen-backbone features to
    the TCN's window (`lapdrake.learning.phase_tcn.PhaseTracker`) and sets `predicted_phase` =
    [ordinal 0..3, fraction of the phase elapsed, normalised time to the next boundary], the layout
    `PhaseSource`'s `predicted_phase` input reads. The ordinal never decreases (the tracker latches it,
    and PhaseSource latches again). A frame already seen is not fed twice; before the first frame, or
    when inference fails or is non-finite, the output is NaN, which PhaseSource answers by holding.

    Inference runs on the simulation thread: one small-CNN frame feature and a 16-step TCN are a few
    milliseconds on this CPU, well inside the 100 ms frame spacing.

    Args:
        checkpoint: path of a `lapdrake train-phase` checkpoint, or a loaded PhasePredictor.
    """

    def __init__(self, checkpoint, initial_phase: int = 0):
        LeafSystem.__init__(self)
        from lapdrake.learning.phase_tcn import PhasePredictor, PhaseTracker, TrackerState, load_phase_predictor
        predictor = checkpoint if isinstance(checkpoint, PhasePredictor) else load_phase_predictor(checkpoint)
        self._tracker = PhaseTracker(predictor)
        self._initial_phase = int(initial_phase)
        self._image = self.DeclareAbstractInputPort(ENDOSCOPE_IMAGE, AbstractValue.Make(TimestampedImage()))
        # [predicted phase (3), frame_index of the last frame fed]
        self._state = self.DeclareDiscreteState(np.array([np.nan, np.nan, np.nan, -1.0]))
        # The TCN's window and latched ordinal: in the Context, so a cloned or reset Context has its own.
        self._tracker_state = self.DeclareAbstractState(AbstractValue.Make(TrackerState(phase=self._initial_phase)))
        self.DeclareVectorOutputPort(
            "predicted_phase", 3,
            lambda context, output: output.SetFromVector(context.get_discrete_state(self._state).value()[:3]),
            prerequisites_of_calc={self.discrete_state_ticket(self._state)})
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(predictor.config.frame_dt_s, 0.0, self._update)

    def _initialize(self, context, state):
        from lapdrake.learning.phase_tcn import TrackerState
        # A new episode: the window starts empty.
        state.get_mutable_abstract_state(self._tracker_state).set_value(TrackerState(phase=self._initial_phase))
        state.get_mutable_discrete_state(self._state).SetFromVector([np.nan, np.nan, np.nan, -1.0])

    def _update(self, context, state):
        x = np.array(context.get_discrete_state(self._state).value())
        image = self._image.Eval(context)
        if image.rgb is None or image.frame_index <= x[3]:
            return
        tracker_state = context.get_abstract_state(self._tracker_state).get_value()
        try:
            tracker_state, estimate = self._tracker.step(tracker_state, image.rgb, float(image.capture_time_s))
            predicted = np.array([estimate.phase, estimate.phase_fraction, estimate.time_to_boundary], float)
        except Exception:  # noqa: BLE001 — a failed inference holds the phase, it must not end the run
            predicted = np.full(3, np.nan)
        x[:3] = predicted if np.all(np.isfinite(predicted)) else np.nan
        x[3] = image.frame_index
        state.get_mutable_abstract_state(self._tracker_state).set_value(tracker_state)
        state.get_mutable_discrete_state(self._state).SetFromVector(x)
