"""The hardware diagram's clock: diagram time is wall-clock time since the station's epoch.

The hardware diagram runs against the wall clock (`Simulator.set_target_realtime_rate(1)`), with its
time starting at 0 like every other station's, so the control stack's timing is the same everywhere.
`HostClock.now()` is the host's wall clock on that time base: every host stamp (a BLE notification, a
grabbed frame, a key press) is taken with it, so stamps and diagram time compare directly.
`wall_utime(t)` is the Unix time in µs of diagram time t, what drake-franka-driver compares a command's
`utime` with. A test may pass its own `wall` function.

Against `lapdrake sim-driver` (station.clock: sim_driver) the same interface is a `FollowedClock`: the
simulated time the sim-driver publishes takes the wall clock's place (see its docstring).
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


SIM_CLOCK_CHANNEL = "LAPDRAKE_SIM_CLOCK"
# The hardware diagram's progress on the followed clock (lcmt_header, utime = its time on the sim-driver's
# clock, µs), published as it advances: how the sim-driver knows not to outrun it (HardwarePacer).
HARDWARE_PROGRESS_CHANNEL = "LAPDRAKE_HARDWARE_PROGRESS"


class FollowedClock:
    """The sim-driver's clock, followed: the hardware diagram's time base against `lapdrake sim-driver`.

    The simulated rig runs slower than real time here (real-time factor 0.05–0.27 on these machines),
    so a hardware diagram on the wall clock would see every arm, logger and frame arrive 4–20× late and
    every bound (command expiry, stream staleness) would mean something else than on the rig. Instead
    the sim-driver publishes its simulated time (`lcmt_header` on `SIM_CLOCK_CHANNEL`: utime = sim time
    in µs, every status period) and stamps everything it sends with it (status `utime`, logger board
    clocks); this clock follows it, and the hardware diagram advances to `now()` (never past it) instead
    of keeping the wall clock. So command expiry, stream staleness, hold-and-recover and the latency
    budget are all measured in simulated seconds, the seconds the simulated FR3s and tissue live in.

    `wall_s()` plays the wall clock's part: the newest sim time received plus the host time since then
    scaled by the measured rate (sim s per host s, over the last `rate_window` messages), but never more
    than `max_lead_s` ahead of the newest message: when the simulator stalls, so does this clock, as a
    real robot's wall clock never would and a simulated one must. It never goes backwards. When no
    message (a new time, or a paused sim-driver's heartbeat repeating its time) has come for
    `lost_after_s` of host time the sim-driver is gone: from then on the clock runs on at its last rate
    without bound, so every stream goes stale on it and the diagram holds and
    disarms within its bounds (measured on this clock, plus the `lost_after_s` of host time it took to
    declare the loss).

    Its handler runs wherever the bus is handled (the diagram's LcmBusHandler, and the pacing loop
    of lapdrake.stations.hardware_station.advance_to while it waits), which also reports the diagram's
    progress back (`report_progress`), so that the sim-driver does not outrun a slower diagram. Same
    interface as HostClock.
    """

    followed = True

    def __init__(self, lcm, channel: str = SIM_CLOCK_CHANNEL, max_lead_s: float = 0.005,
                 lost_after_s: float = 2.0, rate_window: int = 50, monotonic=time.monotonic):
        import collections
        import threading
        self.channel = channel
        self._lcm = lcm
        self._mono = monotonic
        self.max_lead_s, self.lost_after_s = float(max_lead_s), float(lost_after_s)
        self._lock = threading.Lock()
        self._history = collections.deque(maxlen=int(rate_window))  # (sim s, host monotonic s)
        self._rate = 1.0
        self._last_out = float("-inf")
        self._heard = float("-inf")     # host time of the newest message, new time or not
        self.messages = 0
        self.epoch_s = 0.0
        # (sim s, host monotonic s) of the first messages with a new time: the start-up's trace.
        self.first_messages = []
        self._subscription = lcm.Subscribe(channel, self._handle)

    def _handle(self, data: bytes):
        from drake import lcmt_header
        received = self._mono()
        sim_s = lcmt_header.decode(data).utime * 1e-6
        with self._lock:
            self._heard = received
            if self._history and sim_s <= self._history[-1][0]:
                return  # an old or repeated stamp (a paused sim-driver's heartbeat): alive, no new time
            if not self._history:
                self.epoch_s = sim_s  # until restart(): time since the first message, as HostClock's since construction
            self._history.append((sim_s, received))
            if len(self.first_messages) < 400:
                self.first_messages.append((sim_s, received))
            (s0, h0), (s1, h1) = self._history[0], self._history[-1]
            if h1 - h0 > 0.05:
                self._rate = min(max((s1 - s0) / (h1 - h0), 1e-3), 10.0)
            self.messages += 1

    @property
    def rate(self) -> float:
        """Sim seconds per host second, as last measured (the real-time factor of the sim-driver)."""
        return self._rate

    def last_heard_s(self) -> float:
        """The newest time received, on the diagram's time base (-inf before the first)."""
        with self._lock:
            return self._history[-1][0] - self.epoch_s if self._history else float("-inf")

    def started(self) -> bool:
        return self.messages > 0

    def lost(self) -> bool:
        with self._lock:
            return not self._history or self._mono() - self._heard > self.lost_after_s

    def wall_s(self) -> float:
        with self._lock:
            if not self._history:
                return 0.0
            sim_s, received = self._history[-1]
            now = self._mono()
            lead = self._rate * (now - received)
            if now - self._heard <= self.lost_after_s:
                lead = min(lead, self.max_lead_s)
            else:  # gone: run on from when it was last heard
                lead = min(lead, self.max_lead_s) + self._rate * (now - self._heard - self.lost_after_s)
            out = max(self._last_out, sim_s + lead)
            self._last_out = out
            return out

    def now(self) -> float:
        return self.wall_s() - self.epoch_s

    def wall_utime(self, t: float) -> int:
        return int(round((self.epoch_s + t) * 1e6))

    def restart(self):
        self.epoch_s = self.wall_s()

    def report_progress(self, t: float):
        """Publishes that the diagram has reached its time t (HARDWARE_PROGRESS_CHANNEL)."""
        from drake import lcmt_header
        m = lcmt_header()
        m.utime = self.wall_utime(t)
        m.frame_name = "lapdrake_hardware"
        self._lcm.Publish(HARDWARE_PROGRESS_CHANNEL, m.encode())

    def settle(self, host_s: float = 0.2) -> None:
        """Handles the bus for `host_s` (host seconds) and then forgets the times received before it.

        The process subscribed long before its diagram starts (building it takes seconds), and what the
        bus kept meanwhile is old and partial: over UDP the socket's buffer fills and drops the rest, so
        the first stamps handled are from long ago and the next jump to the present (traced: the first
        clock message handled 150 ms of sim time older than the second, 9 ms of host time later). A
        diagram started on such a stamp begins in the past and then runs through the jump while the
        status it already has is the newest: both arms' status went STALE 70 ms in and held for the
        recovery time. After this the clock's newest stamp is the present and its rate is measured on
        the live stream only."""
        start = self._mono()
        while self._mono() - start < host_s:
            self._lcm.HandleSubscriptions(10)
        with self._lock:
            while len(self._history) > 1 and self._history[0][1] < start:
                self._history.popleft()

    def wait_started(self, timeout_s: float) -> bool:
        """Handles the bus until the first clock message (or timeout, host seconds)."""
        end = self._mono() + timeout_s
        while not self.started() and self._mono() < end:
            self._lcm.HandleSubscriptions(10)
        return self.started()
