"""DemonstrationCollector: gathers a demonstration's streams in the Context, for `lapdrake demos`."""

from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lapdrake import contract
from lapdrake.contract import ImmutableValue, LoggerChannelSamples, instrument_state_port

DEMONSTRATION = "demonstration"


class SamplesLost(Exception):
    """A stream moved on past what the collector had gathered: samples or frames were lost.

    Not a RuntimeError: the episode runner takes a RuntimeError out of AdvanceTo for Drake stopping the
    plant (an episode "ended by simulator error"), and a lost sample is the collector's fault, not the
    episode's."""


def new_samples(samples: LoggerChannelSamples, last_host_s: float, where: str) -> LoggerChannelSamples | None:
    """The samples of a bounded channel buffer newer than `last_host_s` (None when there are none).
    Raises SamplesLost when the buffer no longer holds the sample at `last_host_s` (it evicted samples
    that were never gathered); `where` names the stream in the message."""
    if len(samples) == 0:
        return None
    host = np.asarray(samples.host_time_s, float)
    if math.isfinite(last_host_s) and host[0] > last_host_s:
        raise SamplesLost(
            f"{where}: the port buffer no longer holds the last collected sample (t = {last_host_s:.4f} s, "
            f"oldest now {host[0]:.4f} s); collect more often")
    new = host > last_host_s
    if not new.any():
        return None
    return LoggerChannelSamples(host[new], np.asarray(samples.board_time_s, float)[new],
                                np.asarray(samples.values, float)[new])


@dataclasses.dataclass(frozen=True)
class _Piece(ImmutableValue):
    """What one collection gathered at `time_s`: the logger samples new since the last one
    ((arm, channel) -> LoggerChannelSamples), the true instrument state (arm -> (5,) array, empty when
    unconnected), a new endoscope frame (a TimestampedImage holding its own copy of the pixels, or None) and a pedal change (TimestampedPedal
    or None)."""

    time_s: float
    logger: dict
    truth: dict
    frame: object = None
    pedal: object = None


@dataclasses.dataclass(frozen=True)
class _Collected(ImmutableValue):
    """Everything gathered so far, as a chain: the newest piece and the collection before it (appending
    shares the past instead of copying it), with the watermarks the next collection starts from."""

    piece: _Piece | None = None
    before: _Collected | None = None
    logger_host_s: tuple = ()   # ((arm, channel, newest gathered host time), ...)
    frame_index: int = -1       # the last gathered endoscope frame
    pressed: bool = False       # the pedal's state after the last gathered change

    def last_host_s(self, arm: str, channel: str) -> float:
        for a, c, t in self.logger_host_s:
            if (a, c) == (arm, channel):
                return t
        return -math.inf

    def pieces(self) -> list:
        """The pieces, oldest first."""
        out, node = [], self
        while node is not None and node.piece is not None:
            out.append(node.piece)
            node = node.before
        return out[::-1]


@dataclasses.dataclass(frozen=True)
class DemonstrationStreams(ImmutableValue):
    """The `demonstration` output: every stream gathered since the start, oldest first.

    logger: arm -> channel -> LoggerChannelSamples, each sample once (including samples that carry no
        value yet, NaN, as the logger sent them).
    truth_time_s (N,), truth_state: arm -> (N, 5) — the true instrument state at each collection.
    frames: RGB uint8 endoscope frames, frame i captured at frame_times_s[i] (one per frame_index).
    pedal_times_s, pedal_pressed: the pedal's changes of state, at their host times.
    """

    logger: dict
    truth_time_s: np.ndarray
    truth_state: dict
    frames: tuple
    frame_times_s: np.ndarray
    pedal_times_s: np.ndarray
    pedal_pressed: np.ndarray


class DemonstrationCollector(LeafSystem):
    """
    .. pydrake_system::

        name: DemonstrationCollector
        input_ports:
        - left_logger
        - left_instrument_state (optional)
        - right_logger
        - right_instrument_state (optional)
        - pedal
        - endoscope_image (optional)
        output_ports:
        - demonstration

    Gathers what a demonstration recording keeps, in the Context, so that a demonstration is collected
    by the diagram itself and read once when the episode ends. Every `period_s` (a periodic unrestricted
    update; `lapdrake demos` uses half a camera period) it appends to its abstract state the samples of
    each `{arm}_logger` channel (AbstractValue[LoggerBuffer], a bounded buffer) newer than the last one
    gathered on that channel, the `{arm}_instrument_state` (BasicVector(5)), a change of `pedal`
    (AbstractValue[TimestampedPedal]) and a new `endoscope_image` frame (AbstractValue[TimestampedImage],
    one per `frame_index`). It gathers nothing at time 0: the first collection is one period in.

    A logger buffer that evicted a sample before it was gathered, or two frames delivered within one
    period, raise SamplesLost: the period is too long for the stream.

    `demonstration` (AbstractValue[DemonstrationStreams]) is everything gathered, plus what the inputs
    hold now that the next collection would gather: read at the end of a run, it holds the streams up to
    the run's last instant. It is meant to be read once; each read joins the whole collection.

    The state is immutable and shared between Contexts (contract.ImmutableValue), and each collection
    keeps the collection before it by reference, so appending costs the same at any episode length.
    """

    def __init__(self, period_s: float, arms: Sequence[str] = contract.ARMS):
        super().__init__()
        self._arms = tuple(arms)
        self._loggers, self._truth = {}, {}
        for arm in self._arms:
            self._loggers[arm] = self.DeclareAbstractInputPort(
                contract.logger_port(arm), AbstractValue.Make(contract.LoggerBuffer()))
            self._truth[arm] = self.DeclareVectorInputPort(instrument_state_port(arm), 5)
        self._pedal = self.DeclareAbstractInputPort(contract.PEDAL, AbstractValue.Make(contract.TimestampedPedal()))
        self._image = self.DeclareAbstractInputPort(
            contract.ENDOSCOPE_IMAGE, AbstractValue.Make(contract.TimestampedImage()))
        self._collected = self.DeclareAbstractState(AbstractValue.Make(_Collected()))
        # Offset 0: the collections fall on k · period_s, the same doubles as the episode runner's chunk
        # ends of that length, so a collection sees what a caller reading the ports there would.
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            DEMONSTRATION, lambda: AbstractValue.Make(_streams([], self._arms)), self._calc_streams)

    def _gather(self, context, collected: _Collected) -> _Collected:
        """`collected` with what the inputs hold now appended (and its watermarks moved on)."""
        t = float(context.get_time())
        logger, marks = {}, []
        for arm in self._arms:
            buffer = self._loggers[arm].Eval(context)
            for channel, samples in buffer.channels.items():
                last = collected.last_host_s(arm, channel)
                new = new_samples(samples, last, f"{arm} logger {channel}")
                if new is not None:
                    logger[(arm, channel)] = new
                    last = float(new.host_time_s[-1])
                marks.append((arm, channel, last))
        truth = {arm: np.array(self._truth[arm].Eval(context), float)
                 for arm in self._arms if self._truth[arm].HasValue(context)}
        pedal = self._pedal.Eval(context)
        change = pedal if bool(pedal.pressed) != collected.pressed else None
        frame, frame_index = None, collected.frame_index
        if self._image.HasValue(context):
            image = self._image.Eval(context)
            if image.frame_index > frame_index:
                if image.frame_index != frame_index + 1:
                    raise SamplesLost(f"endoscope frames {frame_index + 1}..{image.frame_index - 1} were "
                                      "delivered within one collection period and missed")
                # A plain TimestampedImage with its pixels copied (a frame rendered on read renders here).
                frame = contract.TimestampedImage(capture_time_s=image.capture_time_s, frame_index=image.frame_index,
                                                  rgb=np.array(image.rgb, np.uint8, copy=True))
                frame_index = image.frame_index
        return _Collected(piece=_Piece(t, logger, truth, frame, change), before=collected,
                          logger_host_s=tuple(marks), frame_index=frame_index,
                          pressed=collected.pressed if change is None else bool(change.pressed))

    def _update(self, context, state):
        if context.get_time() <= 0.0:
            return
        collected = context.get_abstract_state(self._collected).get_value()
        state.get_mutable_abstract_state(self._collected).set_value(self._gather(context, collected))

    def _calc_streams(self, context, output):
        collected = context.get_abstract_state(self._collected).get_value()
        newest = collected.piece.time_s if collected.piece is not None else 0.0
        if context.get_time() > newest:  # the collection the next update would make
            collected = self._gather(context, collected)
        output.set_value(_streams(collected.pieces(), self._arms))


def _streams(pieces: list, arms: Sequence[str]) -> DemonstrationStreams:
    """The pieces joined into whole streams."""
    logger = {}
    for arm in arms:
        logger[arm] = {}
        for channel in contract.LOGGER_CHANNELS:
            parts = [p.logger[(arm, channel)] for p in pieces if (arm, channel) in p.logger]
            logger[arm][channel] = (LoggerChannelSamples(
                np.concatenate([s.host_time_s for s in parts]), np.concatenate([s.board_time_s for s in parts]),
                np.concatenate([s.values for s in parts])) if parts else LoggerChannelSamples.empty(channel))
    truth = [p for p in pieces if p.truth]
    frames = [p.frame for p in pieces if p.frame is not None]
    pedal = [p.pedal for p in pieces if p.pedal is not None]
    return DemonstrationStreams(
        logger=logger, truth_time_s=np.array([p.time_s for p in truth], float),
        truth_state={arm: np.array([p.truth[arm] for p in truth], float).reshape(-1, 5) for arm in arms
                     if all(arm in p.truth for p in truth)},
        frames=tuple(f.rgb for f in frames),
        frame_times_s=np.array([float(f.capture_time_s) for f in frames], float),
        pedal_times_s=np.array([float(p.host_time_s) for p in pedal], float),
        pedal_pressed=np.array([bool(p.pressed) for p in pedal], bool))
