"""EndoscopeGrabberSource: the capture thread's newest frame as the station's `endoscope_image`."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lapdrake.contract import ENDOSCOPE_IMAGE, TimestampedImage


class EndoscopeGrabberSource(LeafSystem):
    """
    .. pydrake_system::

        name: EndoscopeGrabberSource
        output_ports:
        - endoscope_image
        - endoscope_healthy

    Every `period_s` it takes the newest frame of a lapdrake.hardware.capture.EndoscopeGrabber (already
    320×192 RGB, stamped at grab on the diagram's clock) into state, so `endoscope_image` holds between
    frames. Without a grabber (no camera configured) the image is the contract's black frame and the
    camera counts as healthy; with one, `endoscope_healthy` is 1 while the newest frame is younger than
    `stale_after_s` at `now()` (the station clock's wall reading; default the diagram's time): a
    stalled camera holds the arms.
    """

    def __init__(self, grabber=None, period_s: float = 0.01, stale_after_s: float = 0.25, now=None):
        super().__init__()
        self._grabber = grabber
        self._now = now
        self._stale_after_s = float(stale_after_s)
        self._image = self.DeclareAbstractState(AbstractValue.Make(TimestampedImage()))
        self._healthy = self.DeclareDiscreteState([1.0 if grabber is None else 0.0])
        self.DeclareStateOutputPort(ENDOSCOPE_IMAGE, self._image)
        self.DeclareStateOutputPort("endoscope_healthy", self._healthy)
        if grabber is not None:
            self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)

    def _update(self, context, state):
        t = float(context.get_time())
        image = context.get_abstract_state(self._image).get_value()
        newest = self._grabber.newest()
        if newest is not None and newest[1] != image.frame_index:
            stamp, index, rgb = newest
            image = TimestampedImage(capture_time_s=float(stamp), rgb=rgb, frame_index=int(index))
            state.get_mutable_abstract_state(self._image).set_value(image)
        now = self._now() if self._now is not None else t
        fresh = np.isfinite(image.capture_time_s) and now - image.capture_time_s <= self._stale_after_s
        state.get_mutable_discrete_state(self._healthy).SetFromVector([1.0 if fresh else 0.0])
