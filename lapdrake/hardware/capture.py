"""The endoscope through OpenCV capture on its own thread, host stamp at grab (docs/design.md §8).

`EndoscopeGrabber(source, clock)` opens `cv2.VideoCapture` on a device index ("0"), a file or a
stream URL, and grabs continuously on a daemon thread: each frame is stamped with `clock()` right
after `grab()` returns (the earliest host point at which the frame exists), decoded, converted to RGB,
resized to the contract's 320×192 and kept as the newest frame. A stream URL is read with a 0.5 s read
timeout: a stream silent past it (a paused simulator) is opened again, and never holds `stop()`. A file
is paced at its own frame rate (`CAP_PROP_FPS`) so that it plays like a camera; at its end it stops (`ended`) or loops. `newest()`
returns (stamp, index, rgb) or None, without blocking the diagram.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from lapdrake.contract import IMAGE_HEIGHT, IMAGE_WIDTH


STREAM_READ_TIMEOUT_MS = 500  # a network stream's grab gives up after this (stop() is never held longer)


def _is_stream(source: str) -> bool:
    return "://" in source


def _open(source: str):
    import cv2
    src = int(source) if source.isdigit() else source
    if _is_stream(source):  # FFmpeg's read timeout, so that a silent stream never blocks a grab for good
        cap = cv2.VideoCapture(src, cv2.CAP_FFMPEG, [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 1000,
                                                    cv2.CAP_PROP_READ_TIMEOUT_MSEC, STREAM_READ_TIMEOUT_MS])
    else:
        cap = cv2.VideoCapture(src)
    if not cap.isOpened():
        raise FileNotFoundError(f"endoscope capture could not open {source!r}")
    return cap


class EndoscopeGrabber:
    def __init__(self, source: str, clock, loop: bool = False, pace: bool | None = None):
        self.source = str(source)
        self._clock = clock
        self._loop = loop
        self._cap = _open(self.source)
        import cv2
        self._cv2 = cv2
        fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        is_file = Path(self.source).exists()
        self._period_s = 1.0 / fps if (pace if pace is not None else is_file) and fps > 0 else 0.0
        self._lock = threading.Lock()
        self._newest = None
        self.frames = 0
        self.reconnects = 0
        self.ended = False
        self.stalled_for_test = False  # a test's stalled camera: the thread stops delivering
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lapdrake-endoscope", daemon=True)

    def start(self):
        self._thread.start()
        return self

    def _run(self):
        next_s = time.monotonic()
        while not self._stop.is_set():
            if self.stalled_for_test:
                time.sleep(0.01)
                continue
            if self._period_s:
                delay = next_s - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                next_s = max(next_s + self._period_s, time.monotonic() - self._period_s)
            ok = self._cap.grab()
            stamp = self._clock()
            if not ok:
                if self._loop and Path(self.source).exists():
                    self._cap.set(self._cv2.CAP_PROP_POS_FRAMES, 0)
                    continue
                if _is_stream(self.source):
                    self._reopen()  # silent past the read timeout (a paused simulator): FFmpeg gave up on it
                    continue
                self.ended = True
                return
            ok, bgr = self._cap.retrieve()
            if not ok or bgr is None:
                continue
            if bgr.shape[:2] != (IMAGE_HEIGHT, IMAGE_WIDTH):
                bgr = self._cv2.resize(bgr, (IMAGE_WIDTH, IMAGE_HEIGHT), interpolation=self._cv2.INTER_AREA)
            rgb = np.ascontiguousarray(bgr[:, :, ::-1])
            rgb.setflags(write=False)
            with self._lock:
                self._newest = (stamp, self.frames, rgb)
                self.frames += 1

    def _reopen(self):
        """A stream again, after FFmpeg gave up on it; until it answers, every 0.2 s (or until stop)."""
        self._cap.release()
        while not self._stop.is_set():
            try:
                self._cap = _open(self.source)
                self.reconnects += 1
                return
            except FileNotFoundError:
                self._stop.wait(0.2)

    def newest(self):
        with self._lock:
            return self._newest

    def stop(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        if not self._thread.is_alive():
            self._cap.release()  # never under a grab still blocked on a stream (the daemon thread keeps it)
