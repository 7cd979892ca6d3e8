"""HeldEndoscopeFrame: the endoscope stream with its pixels frozen at the episode's first frame.

The `blind_image` baseline of the evaluation protocol (issue 21): the policy runs as it always does, on
the same observations, phase and frame stamps, but every frame it is shown has the pixels of the first
frame the episode delivered. If it then scores as well as with the live image, the task is done from
memory (the phase clock and the proprioceptive observation), not from sight.

Why the episode's own first frame and not a constant one (black, or one fixed picture for all seeds):
it keeps the input inside the distribution the encoder was trained on (every training window shows a
real endoscope view of this scene), so a blind row that fails fails for want of the image's *feedback*
— the instruments moving, the tissue lifting — and not because the encoder was shown a picture unlike
any it has seen. It does show where the appendix lay at the start; a policy that only needs that is
told apart by the wider scene and by the `open_loop_replay` row, which sees nothing.
"""

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lapdrake.contract import ENDOSCOPE_IMAGE, TimestampedImage


class HeldEndoscopeFrame(LeafSystem):
    """
    .. pydrake_system::

        name: HeldEndoscopeFrame
        input_ports:
        - endoscope_image
        output_ports:
        - endoscope_image

    `endoscope_image` (contract.TimestampedImage) in and out: the output carries each input frame's
    capture time and frame index, with the pixels of the first frame that arrived (the first with a
    finite capture time). Before any frame it passes the input through (no frame yet). The first frame
    is latched into the Context's abstract state by a per-step event (the step after it arrives; until
    then the output passes it through, so every output frame has its pixels).
    """

    def __init__(self):
        super().__init__()
        self._input = self.DeclareAbstractInputPort(ENDOSCOPE_IMAGE, AbstractValue.Make(TimestampedImage()))
        # The latched first frame (a TimestampedImage; capture_time_s −∞ until one arrives).
        self._held = self.DeclareAbstractState(AbstractValue.Make(TimestampedImage()))
        self.DeclarePerStepUnrestrictedUpdateEvent(self._latch)
        self.DeclareAbstractOutputPort(
            ENDOSCOPE_IMAGE, lambda: AbstractValue.Make(TimestampedImage()), self._output,
            prerequisites_of_calc={self.abstract_state_ticket(self._held), self._input.ticket()})

    def _latch(self, context, state):
        if context.get_abstract_state(self._held).get_value().capture_time_s > float("-inf"):
            return
        image = self._input.Eval(context)
        if image.capture_time_s > float("-inf"):
            state.get_mutable_abstract_state(self._held).set_value(image)

    def _output(self, context, output):
        image = self._input.Eval(context)
        held = context.get_abstract_state(self._held).get_value()
        if held.capture_time_s == float("-inf"):
            output.set_value(image)
            return
        output.set_value(TimestampedImage(capture_time_s=image.capture_time_s, rgb=held.rgb,
                                          frame_index=image.frame_index))
