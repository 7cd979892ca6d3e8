"""LatencyCompensator: per-channel latency matching of the loggers onto the endoscope clock."""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from lapdrake.contract import (ACTION_RATE_HZ, ARMS, ENDOSCOPE_IMAGE, N_OBS, OBS_NAMES, LoggerBuffer,
                               TimestampedImage, logger_port)
from lapdrake.corpus.align import AlignParams, align_arm, observation_from_tip_state, reached_mask
from lapdrake.corpus.episode import DEFAULT_SHAFT_LENGTH_M
from lapdrake.latency import LatencyTable


class _Immutable:
    """Port and state values here are never mutated: share them instead of deep-copying on Clone."""

    def __deepcopy__(self, memo):
        return self


@dataclasses.dataclass(frozen=True)
class CompensatedObservation(_Immutable):
    """The `observation` output: the latency-matched state of both arms at one endoscope frame.

    time_s: the frame's capture stamp (host clock) — the observation describes that moment.
    frame_index: the frame's index (TimestampedImage.frame_index); rgb: that frame's image.
    obs: (8,) in contract.OBS_NAMES order, per arm [cos ρ, sin ρ, θ, d/d_max].
    history: (n_obs, 8) observations at time_s − k·history_period_s, k = n_obs−1 … 0 (oldest first; each
        the newest frame at or before that time, the oldest one kept when none is).
    tip_state: (2, 4) per arm roll, depression, heading (rad), depth (m) — for action labels.
    jaw: (2,) per arm jaw aperture 0 … 1 (not an observation; for labels).
    valid: every observation channel of both arms bracketed the frame's query times.
    """

    time_s: float = -np.inf
    frame_index: int = -1
    obs: np.ndarray = dataclasses.field(default_factory=lambda: np.full(len(OBS_NAMES), np.nan))
    history: np.ndarray = dataclasses.field(default_factory=lambda: np.full((N_OBS, len(OBS_NAMES)), np.nan))
    tip_state: np.ndarray = dataclasses.field(default_factory=lambda: np.full((len(ARMS), 4), np.nan))
    jaw: np.ndarray = dataclasses.field(default_factory=lambda: np.full(len(ARMS), np.nan))
    valid: bool = False
    rgb: np.ndarray | None = None


@dataclasses.dataclass(frozen=True)
class LatencyCompensatorParams:
    """shaft_length_m: ℓ per arm (ARMS order), board to tip: depth = ℓ − ToF range.
    d_max_m: depth normalisation of the observation.
    imu_mount_roll_rad: the board's mount roll about the shaft (ex vivo: π).
    update_period_s: how often the system looks for a new frame (at least the camera rate).
    wait_for_samples: emit a frame only once every observation channel has samples past its query time
        (the newest such frame; the result then equals offline replay exactly, at the cost of observation
        age ≈ the largest positive shift). Otherwise emit the newest frame, holding the newest samples.
    max_wait_s: a frame waited on longer than this is emitted anyway, with valid = False.
    """

    shaft_length_m: tuple[float, float] = (DEFAULT_SHAFT_LENGTH_M, DEFAULT_SHAFT_LENGTH_M)
    d_max_m: float = 0.20
    imu_mount_roll_rad: float = 0.0
    align: AlignParams = AlignParams()
    n_obs: int = N_OBS
    history_period_s: float = 1.0 / ACTION_RATE_HZ
    update_period_s: float = 1.0 / 60.0
    wait_for_samples: bool = True
    max_wait_s: float = 0.6


@dataclasses.dataclass(frozen=True)
class _State(_Immutable):
    observation: CompensatedObservation = CompensatedObservation()
    pending: tuple = ()  # frames seen but not yet emitted: (capture time, frame index, rgb), oldest first
    recent: tuple = ()  # emitted (time, obs) kept for the history, oldest first
    last_seen: tuple = (-np.inf, -1)  # (capture time, frame index) of the newest frame seen


def compensate_frames(buffers: dict, t_image_s: np.ndarray, table: LatencyTable,
                      params: LatencyCompensatorParams) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                                 np.ndarray, np.ndarray]:
    """Both arms at image stamps: (obs (N, 8), tip_state (N, 2, 4), jaw (N, 2), reached (N,), valid (N,)).

    buffers: arm -> {channel: LoggerChannelSamples}. The one function the system and offline export share.
    """
    tracks = [align_arm(buffers[arm], t_image_s, table, params.shaft_length_m[i],
                        params.imu_mount_roll_rad, params.align) for i, arm in enumerate(ARMS)]
    tip_state = np.stack([tr.tip_state for tr in tracks], axis=1)
    obs = observation_from_tip_state(tip_state, params.d_max_m).reshape(len(t_image_s), -1)
    jaw = np.stack([tr.jaw for tr in tracks], axis=1)
    reached = np.logical_and.reduce([tr.reached for tr in tracks])
    valid = np.logical_and.reduce([tr.valid for tr in tracks])
    return obs, tip_state, jaw, reached, valid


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
            pending = pending + ((image.capture_time_s, image.frame_index, image.rgb),)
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
            valid=bool(valid and (reached or not p.wait_for_samples)), rgb=pending[k][2])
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
