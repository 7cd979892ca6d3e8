"""EndoscopeStreamPublisher: the simulated endoscope's frames out to a stream server (the sim-driver's)."""

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lapdrake.contract import ENDOSCOPE_IMAGE, TimestampedImage


class EndoscopeStreamPublisher(LeafSystem):
    """
    .. pydrake_system::

        name: EndoscopeStreamPublisher
        input_ports:
        - endoscope_image

    Every `period_s` (twice the camera rate, so every frame goes out once) a publish event offers the
    station's newest `endoscope_image` to `server` (lapdrake.hardware.mjpeg_server.MjpegServer), which
    ignores a frame index it already has. The frame leaves when the simulated camera delivers it (its
    capture latency already elapsed in simulated time); the receiving capture stamps it again at grab.
    """

    def __init__(self, server, period_s: float):
        super().__init__()
        self._server = server
        self._image = self.DeclareAbstractInputPort(ENDOSCOPE_IMAGE, AbstractValue.Make(TimestampedImage()))
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)

    def _publish(self, context):
        image = self._image.Eval(context)
        if image.rgb is not None and image.frame_index >= 0:
            self._server.offer(image.frame_index, image.rgb)
