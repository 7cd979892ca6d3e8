"""Demonstrations that match the arm: actions relabelled through the inverse of the FR3's response.

A demonstration records where the surgeon's instrument *was*: the action chunk of frame k is the tip's
motion from t_k on. A policy trained on it commands that motion, and the FR3, whose response to a
position command is a pure delay L and a first-order lag T (paper, swept sines: 85 ms + 205 ms;
lapdrake.stations.fr3_response), reaches it late and smoothed: `y = H u`, H(s) = e^(−sL) / (1 + sT).
Relabelled, the chunk says what the arm must be *sent* to follow the demonstration — the inverse,

    u(t) = y(t + L) + T · dy/dt (t + L),

in each trocar coordinate of the tip (roll, depression, heading, depth), per arm. The FR3's response
acts on its joint positions; through the (locally linear) map from joints to trocar coordinates a
linear filter commutes to first order, so inverting it in trocar coordinates is the small-motion
equivalent (what the RCM IK turns into joint commands). The derivative is a central difference over
`derivative_span_s` (the demonstrations' tip state is sampled at the camera's rate; the span keeps the
inverse's noise gain bounded); times past the episode's end hold its last state. The jaw and the
energy channel are not the FR3's and keep their labels.

Relabelled deltas keep the chunk's anchor: the tip pose measured at the frame (y(t_k)), from which the
ChunkExecutor unwinds a chunk in closed loop, and each step j is the command for t_k + j / 10 Hz.
"""

from __future__ import annotations

import numpy as np

from lapdrake import contract
from lapdrake.geometry import rotations_from_trocar, shaft_direction, tip_deltas_in_anchor_frames

ACTION_INDEX = {name: i for i, name in enumerate(contract.ACTION_NAMES)}


def _interpolate(t: np.ndarray, y: np.ndarray, at: np.ndarray) -> np.ndarray:
    """y (N, ...) sampled at t (N,), linearly interpolated at `at` (any shape), clamped at the ends."""
    flat = y.reshape(len(t), -1)
    out = np.stack([np.interp(at.reshape(-1), t, flat[:, c]) for c in range(flat.shape[1])], axis=-1)
    return out.reshape(*at.shape, *y.shape[1:])


def commanded_tip_state(t: np.ndarray, tip_state: np.ndarray, at: np.ndarray, delay_s: float = 0.085,
                        lag_s: float = 0.205, derivative_span_s: float = 0.05) -> np.ndarray:
    """u at times `at` (any shape): the trocar-coordinate command (..., arms, 4) whose FR3 response is
    the demonstrated `tip_state` (N, arms, 4) sampled at `t` (N,): y(at + L) + T · ẏ(at + L)."""
    t = np.asarray(t, float)
    y = np.asarray(tip_state, float).copy()
    y[:, :, 0] = np.unwrap(y[:, :, 0], axis=0)  # roll and heading are angles: no 2π jumps in between
    y[:, :, 2] = np.unwrap(y[:, :, 2], axis=0)
    at = np.asarray(at, float) + delay_s
    h = 0.5 * derivative_span_s
    ahead, behind = np.minimum(at + h, t[-1]), np.maximum(at - h, t[0])
    span = np.maximum(ahead - behind, 1e-12)[..., None, None]
    rate = (_interpolate(t, y, ahead) - _interpolate(t, y, behind)) / span
    rate = np.where((ahead > behind)[..., None, None], rate, 0.0)
    return _interpolate(t, y, np.clip(at, t[0], t[-1])) + lag_s * rate


def relabel_actions(t: np.ndarray, tip_state: np.ndarray, actions: np.ndarray, delay_s: float = 0.085,
                    lag_s: float = 0.205, derivative_span_s: float = 0.05) -> np.ndarray:
    """The chunks (N, 16, 11) with each arm's (Δx, Δy, Δz, Δρ) replaced by the command's: u at
    t_k + j / 10 Hz in the anchor tip frame of the demonstrated y(t_k); jaw and energy unchanged."""
    t = np.asarray(t, float)
    tip_state = np.asarray(tip_state, float)
    steps = t[:, None] + np.arange(contract.CHUNK_LENGTH)[None, :] / contract.ACTION_RATE_HZ
    u = commanded_tip_state(t, tip_state, steps, delay_s, lag_s, derivative_span_s)  # (N, 16, arms, 4)
    out = np.array(actions, dtype=float, copy=True)
    for a, arm in enumerate(contract.ARMS):
        roll, depression, heading, depth = np.moveaxis(tip_state[:, a], -1, 0)
        R_anchor = rotations_from_trocar(roll, depression, heading)
        p_anchor = depth[:, None] * shaft_direction(depression, heading)
        ur, ud, uh, udepth = np.moveaxis(u[:, :, a], -1, 0)
        p_u = udepth[..., None] * shaft_direction(ud, uh)
        deltas = tip_deltas_in_anchor_frames(R_anchor, p_anchor, p_u, ur, roll)
        cols = [ACTION_INDEX[f"{arm}.{c}"] for c in ("dx", "dy", "dz", "droll")]
        out[:, :, cols] = deltas
    return out
