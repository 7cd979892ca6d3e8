"""Reading lapdrake MCAP recordings back as decoded (JSON) messages, per topic.

A finished file is read through its summary (`mcap.reader.make_reader` on a seekable stream). A file
whose writer was killed before `finish()` has no summary or footer, and its tail may be a half-written
chunk; such a file is read sequentially with `mcap.stream_reader.StreamReader`, which yields the
records of each complete chunk, and reading stops quietly at the first record that is cut off or
fails its CRC. So every message of every chunk that reached the disk is recovered.
"""

from __future__ import annotations

import base64
import json
import os
from typing import Any, Iterable, Iterator, NamedTuple

import cv2
import numpy as np
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader


class DecodedMessage(NamedTuple):
    topic: str
    schema_name: str
    log_time_ns: int
    publish_time_ns: int
    message: dict

    @property
    def log_time_s(self) -> float:
        return self.log_time_ns * 1e-9


def is_finished(path: str | os.PathLike) -> bool:
    """True when the file ends in a footer and the closing magic (its writer called finish())."""
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        if size < 8 + 9 + 20 + 8:
            return False
        f.seek(-8, os.SEEK_END)
        return f.read(8) == b"\x89MCAP0\r\n"


def _decode(schema: Schema | None, channel: Channel, message: Message) -> DecodedMessage:
    if channel.message_encoding != "json":
        raise McapError(f"{channel.topic}: message encoding {channel.message_encoding!r}, expected json")
    return DecodedMessage(channel.topic, schema.name if schema else "", message.log_time,
                          message.publish_time, json.loads(message.data))


def _iter_recovered(path, topics: set[str] | None) -> Iterator[DecodedMessage]:
    """Sequential read that tolerates a missing summary/footer and a truncated last record."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        records = StreamReader(f, validate_crcs=True).records
        first = True
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except Exception as e:
                # EndOfFile, struct.error, a CRC mismatch or a zstd/lz4 error: the record was cut off
                # mid-write (or is garbage). Everything before it has been yielded.
                if first:
                    raise McapError(f"{path}: not an MCAP file ({e})") from e
                return
            first = False
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                channel = channels.get(record.channel_id)
                if channel is None or (topics is not None and channel.topic not in topics):
                    continue
                yield _decode(schemas.get(channel.schema_id), channel, record)
            elif isinstance(record, Footer):
                return


def iter_messages(path: str | os.PathLike, topics: Iterable[str] | str | None = None,
                  recover: bool | None = None, log_time_order: bool = True) -> Iterator[DecodedMessage]:
    """Decoded messages of `topics` (all when None), in log-time order for a finished file (file
    order with `log_time_order=False`) and in file (write) order for a recovered one.

    recover: None picks by `is_finished`; True forces the sequential recovery read.
    """
    path = os.fspath(path)
    if isinstance(topics, str):
        topics = [topics]
    topic_set = None if topics is None else set(topics)
    if recover is None:
        recover = not is_finished(path)
    if recover:
        yield from _iter_recovered(path, topic_set)
        return
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        for schema, channel, message in reader.iter_messages(topics=topic_set, log_time_order=log_time_order):
            yield _decode(schema, channel, message)


def read_topics(path: str | os.PathLike, topics: Iterable[str] | str | None = None,
                recover: bool | None = None, log_time_order: bool = True) -> dict[str, list[DecodedMessage]]:
    """All decoded messages grouped by topic."""
    out: dict[str, list[DecodedMessage]] = {}
    for m in iter_messages(path, topics, recover, log_time_order):
        out.setdefault(m.topic, []).append(m)
    return out


def logger_channel_samples(messages, channel: str):
    """The `LoggerChannelSamples` of one channel's sample messages (decoded JSON, in the order given):
    host time from `timestamp`, the board clock, the channel's fields with null read back as NaN."""
    from lapdrake.contract import LOGGER_CHANNELS, LoggerChannelSamples
    fields = LOGGER_CHANNELS[channel]
    values = np.array([[np.nan if m[f] is None else m[f] for f in fields] for m in messages], float)
    return LoggerChannelSamples(np.array([time_s(m) for m in messages], float),
                                np.array([m["board_time_s"] for m in messages], float),
                                values.reshape(len(messages), len(fields)))


def read_metadata(path: str | os.PathLike) -> dict[str, dict[str, str]]:
    """Every metadata record, name -> {key: value}; also from an unfinished (recovered) file."""
    path = os.fspath(path)
    out: dict[str, dict[str, str]] = {}
    if is_finished(path):
        with open(path, "rb") as f:
            for record in make_reader(f, validate_crcs=True).iter_metadata():
                out[record.name] = dict(record.metadata)
        return out
    with open(path, "rb") as f:
        records = StreamReader(f, validate_crcs=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except Exception:  # noqa: BLE001 — a cut-off record ends what can be recovered
                break
            if isinstance(record, Metadata):
                out[record.name] = dict(record.metadata)
            elif isinstance(record, Footer):
                break
    return out


def decode_image(message: dict[str, Any]) -> np.ndarray:
    """A foxglove.CompressedImage message (JSON) -> RGB uint8 (H, W, 3)."""
    data = np.frombuffer(base64.b64decode(message["data"]), np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"cannot decode a {message.get('format')!r} image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def time_s(message: dict[str, Any]) -> float:
    """A message's Foxglove `timestamp` {sec, nsec} in seconds."""
    t = message["timestamp"]
    return t["sec"] + t["nsec"] * 1e-9
