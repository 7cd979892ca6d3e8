"""LcmTap: the newest message on one LCM channel, kept outside the Context.

Drake clones every abstract state value on each unrestricted update; a Python-serialized message held
by an LcmSubscriberSystem (`use_cpp_serializer=False`) is deep-copied each time, which on these
machines cost more than the rest of the hardware diagram's Python together. A tap subscribes on the
DrakeLcm directly (its handler runs inside `HandleSubscriptions`, which the diagram's
LcmBusHandler calls in the diagram's own thread, holding the GIL — never Drake's LcmInterfaceSystem,
which would run this Python handler's allocation without it: lapdrake.systems.hardware.lcm_bus_handler) and keeps only the newest raw message, its
receive time and a count; a system decodes the newest in its own periodic update, as the BLE loggers'
queue is drained. With `keep` > 1 it also keeps the last `keep` messages, so a consumer that samples
slower than a burst arrives can take them in order (`since(count)`: ExpiringCommandLatch, which must
not skip a command because two arrived between two of its samples).
"""

from __future__ import annotations

import threading


class LcmTap:
    def __init__(self, lcm, channel: str, message_type, clock=None, keep: int = 1):
        import collections
        self.channel = channel
        self._recent = collections.deque(maxlen=max(1, int(keep)))
        self._type = message_type
        self._clock = clock
        self._lock = threading.Lock()
        self._newest = None          # (count, receive time, raw bytes)
        self.count = 0
        self._subscription = lcm.Subscribe(channel, self._handle)

    def _handle(self, data: bytes):
        t = self._clock() if self._clock is not None else None
        with self._lock:
            self.count += 1
            self._newest = (self.count, t, data)
            self._recent.append(self._newest)

    def newest(self):
        """(count, receive time, decoded message) of the newest message, or None."""
        with self._lock:
            newest = self._newest
        if newest is None:
            return None
        count, t, data = newest
        return count, t, self._type.decode(data)

    def since(self, count: int) -> list:
        """[(count, receive time, decoded message)] of the kept messages after `count`, oldest first."""
        with self._lock:
            recent = [m for m in self._recent if m[0] > count]
        return [(c, t, self._type.decode(data)) for c, t, data in recent]
