"""SimClockPublisher: the sim-driver's simulated time on the bus, for the hardware diagram to follow."""

from pydrake.systems.framework import LeafSystem


class SimClockPublisher(LeafSystem):
    """
    .. pydrake_system::

        name: SimClockPublisher

    Every `period_s` a publish event sends drake's `lcmt_header` on `channel`: utime = this diagram's
    time in µs (the sim-driver's clock, the one its status utimes and logger board clocks are on), seq =
    the tick count, frame_name "lapdrake_sim_driver". lapdrake.hardware.clock.FollowedClock follows it.
    """

    def __init__(self, lcm, channel: str, period_s: float = 0.002):
        super().__init__()
        self._lcm, self._channel, self._period_s = lcm, channel, float(period_s)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)

    def _publish(self, context):
        from drake import lcmt_header
        t = float(context.get_time())
        m = lcmt_header()
        m.seq = int(round(t / self._period_s))
        m.utime = int(round(t * 1e6))
        m.frame_name = "lapdrake_sim_driver"
        self._lcm.Publish(self._channel, m.encode())
