"""EndoscopeCapture: turns the rendered endoscope image into the station's timestamped frame stream."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageRgba8U

from lapdrake.contract import TimestampedImage


class EndoscopeCapture(LeafSystem):
    """Samples an RGBA render at the endoscope frame rate and delivers it late, as a capture card would.

    .. pydrake_system::

        name: EndoscopeCapture
        input_ports:
        - color_image
        output_ports:
        - endoscope_image

    A frame rendered at true time t carries the host capture stamp t + latency and becomes visible on
    `endoscope_image` (contract.TimestampedImage, RGB uint8) only at that time: the endoscope path's own
    capture latency (docs/design.md §3, in vivo 55 ms). Frames are sampled by a periodic event at `rate_hz`.
    """

    def __init__(self, rate_hz: float = 30.0, latency_s: float = 0.055):
        super().__init__()
        self._period = 1.0 / rate_hz
        self._latency = latency_s
        self.DeclareAbstractInputPort("color_image", AbstractValue.Make(ImageRgba8U()))
        # In-flight frames (captured, not yet delivered), oldest first, and the delivered frame.
        self._pending = self.DeclareAbstractState(AbstractValue.Make(()))
        self._delivered = self.DeclareAbstractState(AbstractValue.Make(TimestampedImage()))
        self._count = self.DeclareDiscreteState(1)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._capture)
        self.DeclareAbstractOutputPort(
            "endoscope_image", lambda: AbstractValue.Make(TimestampedImage()), self._output,
            prerequisites_of_calc={self.abstract_state_ticket(self._delivered)})

    def _capture(self, context, state):
        t = context.get_time()
        pending = list(context.get_abstract_state(self._pending).get_value())
        rgb = np.array(self.get_input_port(0).Eval(context).data[:, :, :3], copy=True)
        rgb.setflags(write=False)  # TimestampedImage is immutable: consumers copy before they write
        index = int(context.get_discrete_state(self._count).GetAtIndex(0))
        pending.append(TimestampedImage(capture_time_s=t + self._latency, rgb=rgb, frame_index=index))
        state.get_mutable_discrete_state(self._count).SetAtIndex(0, index + 1)
        delivered = context.get_abstract_state(self._delivered).get_value()
        # Deliver everything whose stamp has passed (t is on the capture grid; latency rounds up a tick).
        while pending and pending[0].capture_time_s <= t + 1e-9:
            delivered = pending.pop(0)
        state.get_mutable_abstract_state(self._pending).set_value(tuple(pending))
        state.get_mutable_abstract_state(self._delivered).set_value(delivered)

    def _output(self, context, output):
        output.set_value(context.get_abstract_state(self._delivered).get_value())
