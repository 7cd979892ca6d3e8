"""Endoscope video: lazy OpenCV decoding by frame index, and an mp4 writer for synthetic corpora.

Decoding is sized for the published clips (ex vivo 3840×2160 at 60 fps, in vivo 1920×1080 at ~30 fps)
and the policy's 320×192 image: frames that are only passed over are `grab()`bed (decoded, never
converted to BGR), a wanted frame is `retrieve()`d, resized once, straight to the target size with the
area filter, and only then converted BGR → RGB (a channel swap: resizing first gives the same pixels as
`lapdrake.learning.dataset.resize_rgb` of the full-size RGB frame, without a full-size conversion).
`benchmarks/bench_video.py` measures it; on 4K the codec and the one area resize are what remain.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import cv2
import numpy as np


@dataclass(frozen=True)
class VideoInfo:
    """What the container says about a video (`VideoFrames.check`)."""

    path: Path
    width: int
    height: int
    fps: float
    frame_count: int

    @property
    def duration_s(self) -> float:
        return self.frame_count / self.fps if self.fps > 0 else float("nan")


def downscale_bgr_to_rgb(bgr: np.ndarray, size: tuple[int, int] | None) -> np.ndarray:
    """BGR uint8 frame → RGB uint8 at `size` = (width, height) (area filter; as is when None or equal).

    The resize comes first, so the colour conversion runs on the small image; the result equals
    cv2.resize(cv2.cvtColor(bgr, BGR2RGB), size, INTER_AREA) exactly (the filter is per channel)."""
    if size is not None and (bgr.shape[1], bgr.shape[0]) != tuple(size):
        bgr = cv2.resize(bgr, tuple(size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


class VideoFrames:
    """Decodes frames of an mp4 by index, lazily, reading forward and seeking only to go back or jump.

    Frames come back RGB uint8 (H, W, 3), resized to `size` = (width, height) when given. Frames passed
    over on the way to a wanted one are grabbed only (decoded, not converted), so reading every 6th frame
    of a 60 fps clip costs the codec and one conversion per wanted frame. `frames(indices)` reads a
    batch (fastest in increasing order). The last decoded frame is memoised: a frame index is a pure
    function of the file, so repeated reads of the same index (several output evaluations per step)
    cost nothing.

    Errors: a missing, unreadable or corrupt file raises OSError naming the file — when it is first
    read, or up front with `check()`; a frame the container lists but the codec cannot decode (a
    truncated or damaged stream) raises OSError naming the file and the frame. An index at or past
    `len()` returns None.
    """

    _SEEK_AHEAD = 30  # Grabbing forward beats a seek for jumps shorter than this many frames.

    def __init__(self, path: str | Path, size: tuple[int, int] | None = None):
        self.path = Path(path)
        self.size = None if size is None else (int(size[0]), int(size[1]))
        self._capture = None
        self._count = 0
        self._next_index = 0
        self._cached = (-1, None)

    def __len__(self) -> int:
        self._open()
        return self._count

    @property
    def fps(self) -> float:
        self._open()
        return float(self._capture.get(cv2.CAP_PROP_FPS))

    def _open(self):
        if self._capture is None:
            if not self.path.is_file():
                raise FileNotFoundError(f"cannot open video {self.path}: no such file")
            capture = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
            if not capture.isOpened():
                capture.release()
                raise OSError(f"cannot open video {self.path}: not a readable video container "
                              "(truncated or corrupt?)")
            count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
            width, height = int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
            if count <= 0 or width <= 0 or height <= 0:
                capture.release()
                raise OSError(f"cannot open video {self.path}: {count} frames of {width}×{height}")
            self._capture, self._count, self._next_index = capture, count, 0

    def check(self, last: bool = True) -> VideoInfo:
        """Opens the video and decodes its first frame (and, with `last`, its last one, which finds a
        truncated stream behind an intact header); raises OSError naming the file if it cannot."""
        self._open()
        capture = self._capture
        info = VideoInfo(self.path, int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
                         int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)), float(capture.get(cv2.CAP_PROP_FPS)),
                         self._count)
        for index in ((0, self._count - 1) if last else (0,)):
            self._decode(index)
        return info

    def _skip_to(self, index: int):
        """Positions the capture so that the next grab() decodes frame `index`."""
        if index < self._next_index or index > self._next_index + self._SEEK_AHEAD:
            self._capture.set(cv2.CAP_PROP_POS_FRAMES, index)
            self._next_index = index
        while self._next_index < index:
            if not self._capture.grab():
                self._fail(self._next_index)
            self._next_index += 1

    def _fail(self, index: int):
        self._next_index = self._count + 1  # Unknown position: the next read seeks.
        raise OSError(f"video {self.path}: frame {index} of {self._count} cannot be decoded "
                      "(truncated or corrupt stream)")

    def _decode(self, index: int) -> np.ndarray:
        self._skip_to(index)
        ok = self._capture.grab()
        bgr = self._capture.retrieve()[1] if ok else None
        if bgr is None:
            self._fail(index)
        self._next_index = index + 1
        rgb = downscale_bgr_to_rgb(bgr, self.size)
        self._cached = (index, rgb)
        return rgb

    def frame(self, index: int) -> np.ndarray | None:
        """RGB frame `index`, or None past the end of the video."""
        if index == self._cached[0]:
            return self._cached[1]
        self._open()
        if not 0 <= index < self._count:
            return None
        return self._decode(int(index))

    def frames(self, indices: Iterable[int]) -> Iterator[np.ndarray | None]:
        """The frames `indices`, in the order given (None for one past the end). Increasing indices read
        the file once, forward, decoding each frame up to the last index once and converting only the
        wanted ones; any other order works, seeking back where it must."""
        for index in indices:
            yield self.frame(int(index))

    def close(self):
        if self._capture is not None:
            self._capture.release()
            self._capture = None
        self._cached = (-1, None)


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

    def frames(self, indices: Iterable[int]) -> Iterator[np.ndarray | None]:
        """The frames `indices`, in the order given (None for one past the end), as VideoFrames.frames."""
        for index in indices:
            yield self.frame(int(index))

    def close(self):
        self._messages = None


def container_facts(path: str | Path) -> tuple[VideoInfo | None, str | None]:
    """What a video's container says (no frame is decoded), or None and the reason it cannot be opened;
    the readers compare its frame count with the clip's timestamps."""
    frames = VideoFrames(path)
    try:
        frames._open()
        capture = frames._capture
        return VideoInfo(Path(path), int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
                         int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)), float(capture.get(cv2.CAP_PROP_FPS)),
                         len(frames)), None
    except OSError as e:
        return None, str(e)
    finally:
        frames.close()


def checked_video(video: Path | None, shown: str, issues: list, *,
                  absent: str) -> tuple[Path | None, VideoInfo | None, str | None]:
    """An episode's video (the policy's image) as the corpus readers take it: `video` (what
    checks.file_inside made of the file's path) when it is a regular file, and what its container says.

    Returns (video or None, its VideoInfo or None, the episode's `video_problem` or None). No file: the
    problem `no {absent} (the policy's image)`. Not a regular file (a FIFO, a folder): not opened, an
    issue `{shown} is …, not a regular file; not read` and the problem `{shown} is not a regular file`
    (the episode has no image either way). A container OpenCV cannot open: the issue `unreadable video: …`
    (the video is still returned; its VideoInfo is None).
    """
    from lapdrake.corpus import checks
    if video is None:
        return None, None, f"no {absent} (the policy's image)"
    if not checks.is_regular_file(video):
        issues.append(f"{shown} is {checks.describe_kind(video)}, not a regular file; not read")
        return None, None, f"{shown} is not a regular file"
    info, problem = container_facts(video)
    if info is None:
        issues.append(f"unreadable video: {problem}")
    return video, info, None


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
