"""Endoscope video: lazy OpenCV decoding by frame index, and an mp4 writer for synthetic corpora."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


class VideoFrames:
    """Decodes frames of an mp4 by index, lazily, reading forward and seeking only to go back or jump.

    Frames come back RGB uint8 (H, W, 3), resized to `size` = (width, height) when given. The last
    decoded frame is memoised: a frame index is a pure function of the file, so repeated reads of the
    same index (several output evaluations per step) cost nothing.
    """

    _SEEK_AHEAD = 30  # Reading forward beats a seek for jumps shorter than this many frames.

    def __init__(self, path: str | Path, size: tuple[int, int] | None = None):
        self.path = Path(path)
        self.size = size
        self._capture = None
        self._next_index = 0
        self._cached = (-1, None)

    def __len__(self) -> int:
        self._open()
        return int(self._capture.get(cv2.CAP_PROP_FRAME_COUNT))

    def _open(self):
        if self._capture is None:
            self._capture = cv2.VideoCapture(str(self.path))
            if not self._capture.isOpened():
                raise OSError(f"cannot open video {self.path}")
            self._next_index = 0

    def frame(self, index: int) -> np.ndarray | None:
        """RGB frame `index`, or None past the end of the video."""
        if index == self._cached[0]:
            return self._cached[1]
        self._open()
        if index < self._next_index or index > self._next_index + self._SEEK_AHEAD:
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, index)
            self._next_index = index
        bgr = None
        while self._next_index <= index:
            ok, bgr = self._capture.read()
            self._next_index += 1
            if not ok:
                return None
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if self.size is not None and (rgb.shape[1], rgb.shape[0]) != tuple(self.size):
            rgb = cv2.resize(rgb, tuple(self.size), interpolation=cv2.INTER_AREA)
        self._cached = (index, rgb)
        return rgb

    def close(self):
        if self._capture is not None:
            self._capture.release()
            self._capture = None


class McapFrames:
    """The endoscope frames of a lapdrake MCAP recording (`/endoscope/image`, JPEG) by index.

    The compressed frames are read once (an episode's JPEGs are a few MB) and decoded on demand, with
    the same `frame(index)` / `len()` / `close()` as VideoFrames and the same memoised last frame.
    """

    def __init__(self, path: str | Path, size: tuple[int, int] | None = None, topic: str | None = None):
        from lapdrake.recording.schemas import ENDOSCOPE_IMAGE_TOPIC
        self.path = Path(path)
        self.size = size
        self._topic = topic or ENDOSCOPE_IMAGE_TOPIC
        self._messages = None
        self._cached = (-1, None)

    def _load(self):
        if self._messages is None:
            from lapdrake.recording.mcap_reader import iter_messages
            self._messages = [m.message for m in iter_messages(self.path, self._topic, log_time_order=False)]
        return self._messages

    def __len__(self) -> int:
        return len(self._load())

    def frame(self, index: int) -> np.ndarray | None:
        if index == self._cached[0]:
            return self._cached[1]
        messages = self._load()
        if not 0 <= index < len(messages):
            return None
        from lapdrake.recording.mcap_reader import decode_image
        rgb = decode_image(messages[index])
        if self.size is not None and (rgb.shape[1], rgb.shape[0]) != tuple(self.size):
            rgb = cv2.resize(rgb, tuple(self.size), interpolation=cv2.INTER_AREA)
        self._cached = (index, rgb)
        return rgb

    def close(self):
        self._messages = None


def open_frames(path: str | Path, size: tuple[int, int] | None = None):
    """The frame reader for an episode's video: an mp4 (VideoFrames) or a lapdrake MCAP recording."""
    return McapFrames(path, size) if Path(path).suffix == ".mcap" else VideoFrames(path, size)


def write_mp4(path: str | Path, frames, fps: float) -> int:
    """Writes RGB uint8 frames to an mp4 (mp4v); returns the number written."""
    writer = None
    n = 0
    for rgb in frames:
        if writer is None:
            h, w = rgb.shape[:2]
            writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
        writer.write(cv2.cvtColor(np.asarray(rgb, np.uint8), cv2.COLOR_RGB2BGR))
        n += 1
    if writer is not None:
        writer.release()
    return n
