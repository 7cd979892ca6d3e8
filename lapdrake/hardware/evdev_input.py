"""A foot switch through Linux evdev: real key-down and key-up, read from the device file (docs/design.md §6, §8).

A terminal only ever sees key *presses*, so lapdrake.hardware.operator_input reads a held key as one
pressed within its hold timeout (the auto-repeat), and letting go releases it only after that timeout.
A surgeon's foot switch (a USB HID device) reaches Linux as an input device, `/dev/input/eventN`
(stable names under `/dev/input/by-id/`), whose file delivers the kernel's `struct input_event`s:

    struct input_event { struct timeval time; __u16 type; __u16 code; __s32 value; };

native byte order, `timeval` two C longs (24 bytes on 64-bit Linux: `INPUT_EVENT`). `type` EV_KEY (1)
carries `code` (the key or button: `evtest` shows a switch's codes) with value 1 down, 0 up, 2
auto-repeat; EV_SYN (0) ends a report, and its code SYN_DROPPED (3) says the kernel's buffer overflowed
and events were lost. lapdrake parses them itself (no dependency; the `evdev` package does the same).

`EvdevKeys(device, dead_man_code, pedal_code)` is an OperatorInput whose dead-man and pedal are the
switch's *state*: held from its key-down to its key-up, released at the key-up at once (the console
samples it at its period, 10 ms). Safety first: a lost event report (SYN_DROPPED) or a device that
goes away (unplugged: the read fails) releases both until the next key-down — the operator gate and
the pedal then deny, as they do when the foot comes off. Optional codes for the toggles (`arm_code`,
`next_phase_code`, `take_over_code`, `estop_code`) act on key-down; the console's keyboard can still
give those (`keyboard`: a lapdrake.hardware.operator_input.TerminalKeys whose presses are forwarded),
but never the dead-man or the pedal.
"""

from __future__ import annotations

import os
import struct
import threading

from lapdrake.hardware.operator_input import OperatorInput

INPUT_EVENT = struct.Struct("@llHHi")  # struct input_event on this machine's ABI (24 bytes on x86-64/arm64)
EV_SYN, EV_KEY = 0x00, 0x01
SYN_REPORT, SYN_DROPPED = 0, 3
KEY_UP, KEY_DOWN, KEY_REPEAT = 0, 1, 2


def input_event(type_: int, code: int, value: int, time_s: float = 0.0) -> bytes:
    """One `struct input_event` as the kernel writes it (tests write recorded streams with it)."""
    sec = int(time_s)
    return INPUT_EVENT.pack(sec, int(round((time_s - sec) * 1e6)), type_, code, value)


def key_events(code: int, value: int, time_s: float = 0.0) -> bytes:
    """A key report: the EV_KEY event and its SYN_REPORT."""
    return input_event(EV_KEY, code, value, time_s) + input_event(EV_SYN, SYN_REPORT, 0, time_s)


class EvdevKeys(OperatorInput):
    """The dead-man and pedal from an evdev device's key-down/key-up (see the module docstring).

    device: the event device's path, or an open file descriptor (an int: a pipe in tests); clock: the
    station's clock (press stamps); codes: the key codes of the switches."""

    def __init__(self, device, clock, dead_man_code: int, pedal_code: int = -1, arm_code: int = -1,
                 next_phase_code: int = -1, take_over_code: int = -1, estop_code: int = -1, keyboard=None):
        super().__init__()
        self.keyboard = keyboard
        if keyboard is not None:
            keyboard.on_press = lambda key: self.press(key, self._clock())
        self.device = device
        self._clock = clock
        self._codes = {int(dead_man_code): " ", int(pedal_code): "f"}
        self._toggles = {int(c): k for c, k in ((arm_code, "a"), (next_phase_code, "n"), (take_over_code, "t"),
                                                (estop_code, "e")) if int(c) >= 0}
        self._codes.pop(-1, None)
        self._down = {" ": False, "f": False}
        self.events = 0
        self.dropped_reports = 0
        self.device_lost = ""
        self._fd = device if isinstance(device, int) else None
        self._thread = threading.Thread(target=self._run, name="lapdrake-evdev", daemon=True)

    def start(self):
        """Opens the device (a path) and starts reading. A device that cannot be opened is a bad scenario."""
        if self._thread.is_alive():
            return self
        if self._fd is None:
            try:
                self._fd = os.open(self.device, os.O_RDONLY)
            except OSError as e:
                raise FileNotFoundError(f"scenario key `station.evdev.device`: cannot open {self.device!r}: "
                                        f"{e.strerror}") from None
        self._thread.start()
        if self.keyboard is not None:
            self.keyboard.start()
        return self

    def _held(self, key, t):
        return self._down[key]  # the switch's state, not a timeout

    def _release_all(self):
        with self._lock:
            self._down = {" ": False, "f": False}

    def handle(self, type_: int, code: int, value: int):
        """One event (the reader thread's, or a test's)."""
        self.events += 1
        if type_ == EV_SYN and code == SYN_DROPPED:
            self.dropped_reports += 1
            self._release_all()  # the state is unknown until the next key-down: released
            return
        if type_ != EV_KEY:
            return
        if code in self._codes:
            key = self._codes[code]
            if value == KEY_DOWN or value == KEY_REPEAT:
                with self._lock:
                    was = self._down[key]
                    self._down[key] = True
                if not was:
                    self.press(key, self._clock())
            elif value == KEY_UP:
                with self._lock:
                    self._down[key] = False
        elif code in self._toggles and value == KEY_DOWN:
            self.press(self._toggles[code], self._clock())

    def press(self, key: str, t: float):
        if key in (" ", "f") and not self._down.get(key, False):
            return  # the dead-man and pedal come from the switch's state only (never a keyboard's press)
        super().press(key, t)

    def _run(self):
        pending = b""
        while True:
            try:
                chunk = os.read(self._fd, 64 * INPUT_EVENT.size)
            except OSError as e:
                self.device_lost = e.strerror or str(e)
                chunk = b""
            if not chunk:  # unplugged (or the stream ended): the switches are released
                self.device_lost = self.device_lost or "end of stream"
                self._release_all()
                return
            pending += chunk
            n = len(pending) // INPUT_EVENT.size
            for i in range(n):
                _, _, type_, code, value = INPUT_EVENT.unpack_from(pending, i * INPUT_EVENT.size)
                self.handle(type_, code, value)
            pending = pending[n * INPUT_EVENT.size:]
