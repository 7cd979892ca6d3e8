"""The hardware diagram's clock: diagram time is wall-clock time since the station's epoch.

The hardware diagram runs against the wall clock (`Simulator.set_target_realtime_rate(1)`), with its
time starting at 0 like every other station's, so the control stack's timing is the same everywhere.
`HostClock.now()` is the host's wall clock on that time base: every host stamp (a BLE notification, a
grabbed frame, a key press) is taken with it, so stamps and diagram time compare directly.
`wall_utime(t)` is the Unix time in µs of diagram time t, what drake-franka-driver compares a command's
`utime` with. A test may pass its own `wall` function.
"""

from __future__ import annotations

import time


class HostClock:
    def __init__(self, epoch_s: float | None = None, wall=time.time):
        self._wall = wall
        self.epoch_s = float(wall() if epoch_s is None else epoch_s)

    def now(self) -> float:
        """Seconds since the epoch on the wall clock: the diagram time the wall clock says it is now."""
        return self._wall() - self.epoch_s

    def wall_s(self) -> float:
        return self._wall()

    def wall_utime(self, t: float) -> int:
        return int(round((self.epoch_s + t) * 1e6))

    def restart(self):
        """A new epoch: now() is 0 (call right before the simulator starts)."""
        self.epoch_s = self._wall()
