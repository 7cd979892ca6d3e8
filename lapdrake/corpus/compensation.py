"""Latency compensation as pure math (docs/design.md §4): logger channels rewound onto endoscope frame stamps.

`compensate_frames` is the one function that both the LatencyCompensator system (online, frame by
frame) and the offline exporter (lapdrake.corpus.export, whole episodes) call, so that a training pair
and the observation the policy sees at run time are computed the same way. The value types here
(CompensatedObservation, LatencyCompensatorParams) are what the system's ports and parameters carry.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from lapdrake.contract import ACTION_RATE_HZ, ARMS, ImmutableValue, N_OBS, OBS_NAMES
from lapdrake.corpus.align import AlignParams, align_arm, observation_from_tip_state
from lapdrake.corpus.episode import DEFAULT_SHAFT_LENGTH_M
from lapdrake.latency import LatencyTable


@dataclasses.dataclass(frozen=True)
class CompensatedObservation(ImmutableValue):
    """The `observation` output: the latency-matched state of both arms at one endoscope frame.

    time_s: the frame's capture stamp (host clock) — the observation describes that moment.
    frame_index: the frame's index (TimestampedImage.frame_index); image: that frame (a TimestampedImage,
        its pixels read only through it or `rgb`: a simulated endoscope renders a frame when first read).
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
    image: object = None

    @property
    def rgb(self) -> np.ndarray | None:
        """The frame's pixels (None without a frame)."""
        return None if self.image is None else self.image.rgb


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
