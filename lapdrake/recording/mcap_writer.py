"""Writing lapdrake recordings as MCAP (JSON messages, jsonschema schemas; see `schemas`).

`McapWriter` wraps `mcap.writer.Writer` so that a recording is always finished on a clean shutdown:
use it as a context manager, or call `close()`; failing both, a `weakref.finalize` finaliser (which
also runs at interpreter exit) calls `finish()`. A process that is killed (SIGKILL, `os._exit`, a
segfault) cannot finish the file; to bound what that loses, the writer closes and flushes the chunk in
progress every `flush_period_s` of wall time, and `mcap_reader` recovers every complete chunk of such
a file.

Schemas and channels are registered lazily, on a topic's first message.

Times: `log_time` is the host receive time (simulation time in simulation), in integer nanoseconds;
helpers take seconds. Negative times (the −∞ of "no sample yet") are not written.
"""

from __future__ import annotations

import base64
import json
import math
import os
import time
import weakref
from typing import Any, Iterable, Mapping, Sequence

import cv2
import numpy as np
from mcap.writer import CompressionType, Writer

from lapdrake.contract import LOGGER_CHANNELS, LoggerChannelSamples
from lapdrake.recording import schemas

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
PROFILE = ""  # No ROS profile: plain JSON channels.


def to_ns(time_s: float) -> int:
    """Seconds -> integer nanoseconds (rounded)."""
    return int(round(time_s * 1e9))


def foxglove_time(time_s: float) -> dict:
    """Seconds -> Foxglove's {sec, nsec} time (non-negative; −∞ and NaN map to 0)."""
    ns = max(to_ns(time_s), 0) if math.isfinite(time_s) else 0
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _finite_list(values: Iterable[float]) -> list:
    """Floats as a JSON list, NaN/inf as null (JSON has no NaN)."""
    return [float(x) if math.isfinite(x) else None for x in np.asarray(values, dtype=float).ravel()]


def _finite(value: float | None):
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _finish(writer: Writer, stream) -> None:
    """The finaliser: must not reference the McapWriter itself."""
    try:
        writer.finish()
    finally:
        stream.close()


class McapWriter:
    """An MCAP file of lapdrake channels, finished on close, on garbage collection and at exit.

    Args:
        path: output file (overwritten).
        chunk_size: bytes of uncompressed messages per chunk.
        flush_period_s: wall-clock seconds between forced chunk flushes (what a killed writer loses at
            most); None flushes only on chunk size.
        compression: "zstd", "lz4" or "" (none).
        metadata: optional name -> {key: value} metadata records written at start.
    """

    def __init__(self, path: str | os.PathLike, *, chunk_size: int = 1 << 20,
                 flush_period_s: float | None = 1.0, compression: str = "zstd",
                 metadata: Mapping[str, Mapping[str, str]] | None = None):
        self.path = os.fspath(path)
        self._stream = open(self.path, "wb")
        self._writer = Writer(self._stream, chunk_size=chunk_size, compression={
            "zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}[compression])
        self._writer.start(profile=PROFILE, library="lapdrake")
        self._finalizer = weakref.finalize(self, _finish, self._writer, self._stream)
        self._schema_ids: dict[str, int] = {}
        self._channel_ids: dict[str, int] = {}
        self._flush_period_s = flush_period_s
        self._last_flush = time.monotonic()
        self.message_count = 0
        for name, data in (metadata or {}).items():
            self.write_metadata(name, data)

    def write_metadata(self, name: str, data: Mapping[str, Any]) -> None:
        """One MCAP metadata record (string keys and values)."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    # --- lifecycle ----------------------------------------------------------------------------------

    @property
    def closed(self) -> bool:
        return not self._finalizer.alive

    def close(self) -> None:
        """Finishes the file (summary, footer) and closes it; safe to call twice."""
        self._finalizer()

    def __enter__(self) -> "McapWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def flush(self) -> None:
        """Writes the chunk in progress and flushes the file to the OS."""
        if not self.closed:
            self._writer.flush()
            self._last_flush = time.monotonic()

    # --- generic ------------------------------------------------------------------------------------

    def _channel_id(self, topic: str, schema_name: str) -> int:
        channel_id = self._channel_ids.get(topic)
        if channel_id is None:
            schema_id = self._schema_ids.get(schema_name)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=schema_name, encoding=SCHEMA_ENCODING, data=schemas.schema_bytes(schema_name))
                self._schema_ids[schema_name] = schema_id
            channel_id = self._writer.register_channel(
                topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id)
            self._channel_ids[topic] = channel_id
        return channel_id

    def write(self, topic: str, schema_name: str, message: Mapping[str, Any], log_time_s: float,
              publish_time_s: float | None = None) -> bool:
        """Writes one JSON message; returns False (and writes nothing) for a negative/non-finite time."""
        if self.closed:
            raise ValueError(f"{self.path}: write after close")
        if not math.isfinite(log_time_s) or log_time_s < 0:
            return False
        if publish_time_s is None or not math.isfinite(publish_time_s) or publish_time_s < 0:
            publish_time_s = log_time_s
        channel_id = self._channel_id(topic, schema_name)
        data = json.dumps(message, separators=(",", ":"), allow_nan=False).encode()
        self._writer.add_message(channel_id=channel_id, log_time=to_ns(log_time_s), data=data,
                                 publish_time=to_ns(publish_time_s))
        self.message_count += 1
        if self._flush_period_s is not None and time.monotonic() - self._last_flush > self._flush_period_s:
            self.flush()
        return True

    # --- typed helpers ------------------------------------------------------------------------------

    def write_pose(self, topic: str, X_FE, time_s: float, frame_id: str = "world") -> bool:
        """foxglove.PoseInFrame of a RigidTransform X_FE (pose of E in frame `frame_id` = F); a
        non-finite pose (an arm not yet measured) is not written (False)."""
        if not np.isfinite(X_FE.GetAsMatrix4()).all():
            return False
        p, q = _position_quaternion(X_FE)
        return self.write(topic, schemas.POSE_IN_FRAME, {
            "timestamp": foxglove_time(time_s), "frame_id": frame_id,
            "pose": {"position": p, "orientation": q}}, time_s)

    def write_transform(self, parent_frame_id: str, child_frame_id: str, X_PC, time_s: float,
                        topic: str = "/tf") -> bool:
        """foxglove.FrameTransform: the pose X_PC of the child frame C in the parent P (not written,
        False, when non-finite)."""
        if not np.isfinite(X_PC.GetAsMatrix4()).all():
            return False
        p, q = _position_quaternion(X_PC)
        return self.write(topic, schemas.FRAME_TRANSFORM, {
            "timestamp": foxglove_time(time_s), "parent_frame_id": parent_frame_id,
            "child_frame_id": child_frame_id, "translation": p, "rotation": q}, time_s)

    def write_image(self, topic: str, rgb: np.ndarray, time_s: float, frame_id: str = "endoscope",
                    jpeg_quality: int = 85, image_format: str = "jpeg") -> bool:
        """foxglove.CompressedImage: an RGB uint8 (H, W, 3) image as base64 JPEG (or lossless PNG)."""
        bgr = cv2.cvtColor(np.ascontiguousarray(rgb, np.uint8), cv2.COLOR_RGB2BGR)
        if image_format == "png":
            ok, data = cv2.imencode(".png", bgr)
        else:
            ok, data = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise ValueError(f"{image_format} encoding failed for an image of shape {np.shape(rgb)}")
        return self.write(topic, schemas.COMPRESSED_IMAGE, {
            "timestamp": foxglove_time(time_s), "frame_id": frame_id,
            "data": base64.b64encode(data.tobytes()).decode("ascii"), "format": image_format}, time_s)

    def write_log(self, message: str, time_s: float, level: int = schemas.LOG_INFO, name: str = "lapdrake",
                  topic: str = "/log", file: str = "", line: int = 0) -> bool:
        """foxglove.Log."""
        return self.write(topic, schemas.LOG, {
            "timestamp": foxglove_time(time_s), "level": int(level), "message": str(message),
            "name": name, "file": file, "line": int(line)}, time_s)

    def write_robot_state(self, arm: str, q: Sequence[float], v: Sequence[float], time_s: float) -> bool:
        """lapdrake.RobotState on `/{arm}/robot_state`."""
        return self.write(f"/{arm}/robot_state", schemas.ROBOT_STATE, {
            "timestamp": foxglove_time(time_s), "arm": arm, "q": _finite_list(q), "v": _finite_list(v)},
            time_s)

    def write_joint_command(self, arm: str, position: Sequence[float] | None, jaw: float | None,
                            time_s: float) -> bool:
        """lapdrake.JointCommand on `/{arm}/command`."""
        return self.write(f"/{arm}/command", schemas.JOINT_COMMAND, {
            "timestamp": foxglove_time(time_s), "arm": arm,
            "position": None if position is None else _finite_list(position), "jaw": _finite(jaw)}, time_s)

    def write_energy(self, request: float | None, command: float | None, time_s: float,
                     reason: str = "") -> bool:
        """lapdrake.Energy on `/energy`."""
        return self.write("/energy", schemas.ENERGY, {
            "timestamp": foxglove_time(time_s), "request": _finite(request), "command": _finite(command),
            "reason": reason}, time_s)

    def write_stages(self, names: Sequence[str], flags: Sequence[float], time_s: float) -> bool:
        """lapdrake.StageFlags on `/stages` (a flag is set when its value is > 0.5)."""
        return self.write("/stages", schemas.STAGE_FLAGS, {
            "timestamp": foxglove_time(time_s),
            "flags": {name: bool(flag > 0.5) for name, flag in zip(names, flags)}}, time_s)

    def write_pedal(self, pressed: bool, time_s: float) -> bool:
        """lapdrake.Pedal on `/pedal`: the pedal's new state at the host time of the change."""
        return self.write(schemas.PEDAL_TOPIC, schemas.PEDAL, {"timestamp": foxglove_time(time_s), "pressed": bool(pressed)},
                          time_s)

    def write_logger_samples(self, arm: str, channel: str, samples: LoggerChannelSamples,
                             after_host_time_s: float = -math.inf) -> int:
        """One lapdrake.{Channel}Sample per sample newer than `after_host_time_s`, on
        `/{arm}/logger/{channel}`, with log_time = the sample's host receive time. Returns the count."""
        fields = LOGGER_CHANNELS[channel]
        schema_name = schemas.logger_schema_name(channel)
        topic = schemas.logger_topic(arm, channel)
        written = 0
        for host_s, board_s, values in zip(samples.host_time_s, samples.board_time_s, samples.values):
            if not host_s > after_host_time_s:
                continue
            message = {"timestamp": foxglove_time(host_s), "arm": arm, "board_time_s": float(board_s)}
            message.update((field, _finite(x)) for field, x in zip(fields, values))
            written += self.write(topic, schema_name, message, float(host_s))
        return written


def _position_quaternion(X) -> tuple[dict, dict]:
    p = X.translation()
    q = X.rotation().ToQuaternion()
    return ({"x": float(p[0]), "y": float(p[1]), "z": float(p[2])},
            {"x": float(q.x()), "y": float(q.y()), "z": float(q.z()), "w": float(q.w())})
