"""LatencyCompensator: per-channel latency matching of the loggers onto the endoscope clock."""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from lapdrake.corpus.compensation import CompensatedObservation, LatencyCompensatorParams, compensate_frames
from lapdrake.contract import ARMS, ENDOSCOPE_IMAGE, ImmutableValue, LoggerBuffer, TimestampedImage, logger_port
from lapdrake.corpus.align import reached_mask
from lapdrake.latency import LatencyTable


@dataclasses.dataclass(frozen=True)
class _State(ImmutableValue):
    observation: CompensatedObservation = CompensatedObservation()
    pending: tuple = ()  # frames seen but not yet emitted: (capture time, frame index, image), oldest first
    recent: tuple = ()  # emitted (time, obs) kept for the history, oldest first
    last_seen: tuple = (-np.inf, -1)  # (capture time, frame index) of the newest frame seen


class LatencyCompensator(LeafSystem):
    """Rewinds each logger channel by its own latency and resamples it on the endoscope clock.

    .. pydrake_system::

        name: LatencyCompensator
        input_ports:
        - endoscope_image
        - left_logger
        - right_logger
        output_ports:
        - observation
        - newest_sample_age_s

    Every `update_period_s` it looks at `endoscope_image`; a frame with a new index joins a short queue
    in the Context. It then emits the newest queued frame whose channels can be read at the frame's
    query times (lapdrake.corpus.align: attitude at t_img − 17 ms, depth at t_img + 307 ms, jaw at
    t_img + 37 ms with the ex-vivo table), as a CompensatedObservation on `observation` (abstract state,
    so it holds between frames). `newest_sample_age_s` is the time since the newest sample of the most
    silent channel of either logger (inf when a channel has none), for stale-data handling. Logger host
    times must be on the diagram's clock.
    """

    def __init__(self, latency_table: LatencyTable, params: LatencyCompensatorParams = LatencyCompensatorParams()):
        super().__init__()
        self._table = latency_table
        self._params = params
        self._image = self.DeclareAbstractInputPort(ENDOSCOPE_IMAGE, AbstractValue.Make(TimestampedImage()))
        self._loggers = [self.DeclareAbstractInputPort(logger_port(arm), AbstractValue.Make(LoggerBuffer()))
                         for arm in ARMS]
        self._state = self.DeclareAbstractState(AbstractValue.Make(_State()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(params.update_period_s, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "observation", lambda: AbstractValue.Make(CompensatedObservation()), self._calc_observation,
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})
        self.DeclareVectorOutputPort(
            "newest_sample_age_s", 1, self._calc_age,
            prerequisites_of_calc={self.time_ticket()} | {p.ticket() for p in self._loggers})

    @property
    def params(self) -> LatencyCompensatorParams:
        return self._params

    def _update(self, context, state):
        p = self._params
        now = context.get_time()
        s: _State = context.get_abstract_state(self._state).get_value()
        image: TimestampedImage = self._image.Eval(context)
        pending, last_seen = s.pending, s.last_seen
        if np.isfinite(image.capture_time_s) and (image.frame_index, image.capture_time_s) != \
                (last_seen[1], last_seen[0]) and image.capture_time_s > last_seen[0]:
            pending = pending + ((image.capture_time_s, image.frame_index, image),)  # pixels unread
            last_seen = (image.capture_time_s, image.frame_index)
        if not pending:
            return
        buffers = {arm: port.Eval(context).channels for arm, port in zip(ARMS, self._loggers)}
        t_pending = np.array([f[0] for f in pending])
        ready = np.ones(len(pending), bool)
        if p.wait_for_samples:
            ready = np.logical_and.reduce([reached_mask(buffers[arm], t_pending, self._table, p.align)
                                           for arm in ARMS])
        ready |= now - t_pending > p.max_wait_s
        if not np.any(ready):
            state.get_mutable_abstract_state(self._state).set_value(
                dataclasses.replace(s, pending=pending, last_seen=last_seen))
            return
        k = int(np.flatnonzero(ready)[-1])
        obs, tip_state, jaw, reached, valid = compensate_frames(buffers, t_pending[k:k + 1], self._table, p)
        obs, tip_state, jaw, reached, valid = obs[0], tip_state[0], jaw[0], reached[0], valid[0]
        t_k = float(t_pending[k])
        horizon = t_k - p.n_obs * p.history_period_s - p.update_period_s
        recent = tuple(r for r in s.recent if horizon <= r[0] < t_k) + ((t_k, obs),)
        observation = CompensatedObservation(
            time_s=t_k, frame_index=int(pending[k][1]), obs=obs,
            history=self._history(recent, t_k), tip_state=tip_state, jaw=jaw,
            valid=bool(valid and (reached or not p.wait_for_samples)), image=pending[k][2])
        state.get_mutable_abstract_state(self._state).set_value(
            _State(observation=observation, pending=pending[k + 1:], recent=recent, last_seen=last_seen))

    def _history(self, recent: tuple, t_s: float) -> np.ndarray:
        p = self._params
        times = np.array([r[0] for r in recent])
        targets = t_s - p.history_period_s * np.arange(p.n_obs - 1, -1, -1)
        # 1 ms of slack: frame stamps are sums of rounded periods, not exactly on the history grid.
        idx = np.clip(np.searchsorted(times, targets + 1e-3, side="right") - 1, 0, None)
        return np.stack([recent[i][1] for i in idx])

    def _calc_observation(self, context, output):
        output.set_value(context.get_abstract_state(self._state).get_value().observation)

    def _calc_age(self, context, output: BasicVector):
        newest = min(c.host_time_s[-1] if len(c) else -np.inf
                     for port in self._loggers for c in port.Eval(context).channels.values())
        output.SetAtIndex(0, context.get_time() - newest)
