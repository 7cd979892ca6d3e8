"""The console's keys: dead-man, energy pedal, key switch, phase, take-over, e-stop (docs/design.md §6, §8).

A keyboard or a USB foot switch presented as a keyboard delivers key presses, and a key held down
repeats (the terminal's or the switch's auto-repeat, ~30 Hz after ~0.3–0.5 s). So a *held* key is one
pressed within the last `hold_timeout_s`: the dead-man and the pedal read that way, and letting go
releases them within the timeout. Keys (`KEYS`):

- space — operator dead-man (held): the interlock's operator gate;
- f — energy pedal (held);
- a — arm / disarm (the key switch, toggles; starts disarmed);
- n — next surgical phase (shared autonomy: only the ordinal is replaced);
- t — take over (the arms hold and energy is disarmed; t again hands back);
- e or Esc — e-stop (latched for the run: hold, disarmed).

`OperatorInput.press(key, t)` is thread-safe (and calls `on_press(key)`, e.g. to advance the phase); `state(t)` is what the station reads each tick.
`ScriptedKeys` plays a list of (time, key) presses (tests; `held(key, t0, t1)` writes the repeats of
a held key); `TerminalKeys` reads a terminal in cbreak mode on a daemon thread.
"""

from __future__ import annotations

import dataclasses
import threading
from lapdrake.contract import ImmutableValue

KEYS = {" ": "dead-man (hold)", "f": "energy pedal (hold)", "a": "arm/disarm", "n": "next phase",
        "t": "take over / hand back", "e": "e-stop", "\x1b": "e-stop"}


@dataclasses.dataclass(frozen=True)
class OperatorState(ImmutableValue):
    operator_enable: bool = False
    pedal: bool = False
    pedal_changed_s: float = float("-inf")
    armed: bool = False
    take_over: bool = False
    estop: bool = False
    phase_presses: int = 0


class OperatorInput:
    def __init__(self, hold_timeout_s: float = 0.6):
        self.hold_timeout_s = float(hold_timeout_s)
        self._lock = threading.Lock()
        self._last = {" ": float("-inf"), "f": float("-inf")}
        self._armed = False
        self._take_over = False
        self._estop = False
        self._phase = 0
        self._pedal = False
        self._pedal_changed_s = float("-inf")
        self.presses: list = []
        self.on_press = None  # callback(key), e.g. the phase source's advance() for "n"

    def press(self, key: str, t: float):
        with self._lock:
            self.presses.append((t, key))
            if key in self._last:
                self._last[key] = t
            elif key == "a":
                self._armed = not self._armed
            elif key == "n":
                self._phase += 1
            elif key == "t":
                self._take_over = not self._take_over
            elif key in ("e", "\x1b"):
                self._estop = True
        if self.on_press is not None:
            self.on_press(key)

    def _held(self, key, t):
        return 0.0 <= t - self._last[key] <= self.hold_timeout_s

    def state(self, t: float) -> OperatorState:
        self.poll(t)
        with self._lock:
            pedal = self._held("f", t)
            if pedal != self._pedal:
                self._pedal, self._pedal_changed_s = pedal, t
            return OperatorState(operator_enable=self._held(" ", t) and not self._estop, pedal=pedal,
                                 pedal_changed_s=self._pedal_changed_s, armed=self._armed and not self._estop,
                                 take_over=self._take_over, estop=self._estop, phase_presses=self._phase)

    def poll(self, t: float):
        """Hook for sources that deliver presses by time (ScriptedKeys)."""


class ScriptedKeys(OperatorInput):
    """Presses (time, key), delivered once the station's time reaches them."""

    def __init__(self, presses=(), hold_timeout_s: float = 0.6):
        super().__init__(hold_timeout_s)
        self._script = sorted(presses, key=lambda p: p[0])
        self._next = 0

    @staticmethod
    def held(key: str, t0: float, t1: float, repeat_hz: float = 30.0) -> list:
        n = max(1, int((t1 - t0) * repeat_hz) + 1)
        return [(t0 + i / repeat_hz, key) for i in range(n) if t0 + i / repeat_hz <= t1]

    def poll(self, t: float):
        while self._next < len(self._script) and self._script[self._next][0] <= t:
            ts, key = self._script[self._next]
            self._next += 1
            self.press(key, ts)


class TerminalKeys(OperatorInput):
    """Reads single key presses from a terminal (stdin in cbreak mode) on a daemon thread."""

    def __init__(self, clock, hold_timeout_s: float = 0.6, stream=None):
        super().__init__(hold_timeout_s)
        import sys
        self._clock = clock
        self._stream = stream or sys.stdin
        self._thread = threading.Thread(target=self._run, name="lapdrake-keys", daemon=True)

    def start(self):
        """Puts the terminal in cbreak mode (restored at exit, however the process ends normally) and
        starts reading."""
        import atexit
        import termios
        import tty
        if self._thread.is_alive():
            return self
        fd = self._stream.fileno()
        old = termios.tcgetattr(fd)
        atexit.register(termios.tcsetattr, fd, termios.TCSADRAIN, old)
        tty.setcbreak(fd)
        self._thread.start()
        return self

    def _run(self):
        while True:
            ch = self._stream.read(1)
            if not ch:
                return
            self.press(ch.lower() if ch != " " else ch, self._clock())
