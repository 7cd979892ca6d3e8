"""A small endoscope capture model for latency identification: frames of the instrument and their stamps.

The camera is a pinhole looking at the instrument's mean tip position from the side (another port). Each frame integrates the
scene over its exposure (three sub-renders) and is stamped by the host when the capture card hands it
over: `buffered_frames` frame periods after the end of its exposure, plus the transfer and one-sided
jitter. The capture latency (stamp − middle of exposure) is therefore exposure/2 + buffering + transfer;
identification recovers it from the images alone, by cross-correlating frame-difference energy with the
IMU's angular speed (`identification.endoscope_lag_s`).
"""

import numpy as np

from lapdrake.geometry import look_at
from lapdrake.logger.firmware import counter_gamma, counter_normal, rotations_from_trocar
from lapdrake.logger.params import EndoscopeParams

IMAGE_SHAPE = (48, 80)  # rows, columns: an eighth of the policy's 320×192 frame is enough for motion.
_FOCAL_PX = 75.0
_LINE_SIGMA_PX = 1.0
_SHAFT_VISIBLE_M = 0.06
_JAW_LENGTH_M = 0.015
_JAW_HALF_OPENING_M = 0.008
_S_FRAME_JITTER, _S_FRAME_NOISE = 20, 21


def camera_pose_for(coords):
    """(p_WC, R_WC) of an endoscope beside the instrument's mean tip position (trocar at the origin).

    It sits 0.13 m to the side of the mean shaft's vertical plane and 0.07 m above the tip, looking at it.
    """
    coords = np.atleast_2d(coords)
    R = rotations_from_trocar(coords[:, 0], coords[:, 1], coords[:, 2]).as_matrix()
    tip = (coords[:, 3, None] * R[:, :, 2]).mean(axis=0)
    heading = np.arctan2(R[:, 1, 2].mean(), R[:, 0, 2].mean())
    side = np.array([np.sin(heading), -np.cos(heading), 0.0])
    p_WC = tip + 0.13 * side + np.array([0.0, 0.0, 0.07])
    return p_WC, look_at(p_WC, tip)


def _project(p_W, camera):
    p_WC, R_WC = camera
    p_C = (p_W - p_WC) @ R_WC
    z = np.maximum(p_C[..., 2], 1e-3)
    u = _FOCAL_PX * p_C[..., 0] / z + IMAGE_SHAPE[1] / 2
    v = _FOCAL_PX * p_C[..., 1] / z + IMAGE_SHAPE[0] / 2
    return np.stack([u, v], axis=-1)


def _segments(coords, jaw, camera):
    """(n, 3, 2, 2) image segments (shaft, two jaw blades) for trocar coords (n, 4) and jaw (n,)."""
    R = rotations_from_trocar(coords[:, 0], coords[:, 1], coords[:, 2]).as_matrix()
    x, s = R[:, :, 0], R[:, :, 2]
    tip = coords[:, 3, None] * s
    base = tip - _SHAFT_VISIBLE_M * s
    open_ = (_JAW_HALF_OPENING_M * jaw)[:, None]
    blade_a = tip + _JAW_LENGTH_M * s + open_ * x
    blade_b = tip + _JAW_LENGTH_M * s - open_ * x
    pts = np.stack([np.stack([base, tip], 1), np.stack([tip, blade_a], 1), np.stack([tip, blade_b], 1)], 1)
    return _project(pts, camera)


def render(coords, jaw, camera=None) -> np.ndarray:
    """(n, H, W) float32 images of the instrument for trocar coords (n, 4) and jaw apertures (n,).

    camera: (p_WC, R_WC) in the trocar-centred frame; default `camera_pose_for(coords)`.
    """
    coords = np.atleast_2d(coords)
    camera = camera_pose_for(coords) if camera is None else camera
    seg = _segments(coords, np.atleast_1d(jaw), camera)
    vv, uu = np.mgrid[0:IMAGE_SHAPE[0], 0:IMAGE_SHAPE[1]]
    pix = np.stack([uu.ravel(), vv.ravel()], -1).astype(float)  # (P, 2)
    a, b = seg[:, :, None, 0, :], seg[:, :, None, 1, :]           # (n, 3, 1, 2)
    ab = b - a
    t = np.clip(np.sum((pix - a) * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-9), 0, 1)
    d2 = np.sum((a + t[..., None] * ab - pix) ** 2, -1)          # (n, 3, P)
    img = np.exp(-d2.min(axis=1) / (2 * _LINE_SIGMA_PX ** 2))
    return img.reshape(-1, *IMAGE_SHAPE).astype(np.float32)


def frame_difference_energy(frames, frame_times_s):
    """Image motion energy between consecutive frames: (times (n−1,), mean |F_k − F_{k−1}|).

    Each value describes the motion between two frames, so it is placed midway between their stamps.
    """
    frames = np.asarray(frames, np.float32)
    t = np.asarray(frame_times_s, float)
    energy = np.abs(np.diff(frames, axis=0)).mean(axis=(1, 2))
    return 0.5 * (t[1:] + t[:-1]), energy


def simulate_endoscope_motion(t_truth, coords, jaw, params: EndoscopeParams, seed: int,
                              batch: int = 64, frames_out: list | None = None):
    """Captures the whole recording; returns (frame stamps, motion times, motion energy) on host time.

    Frames are rendered in batches so memory stays small; the motion signal is what
    `frame_difference_energy` returns for the full frame sequence. frames_out: when given, every
    frame (float32 (H, W), about 0..1) is appended to it, in stamp order.
    """
    t_truth = np.asarray(t_truth, float)
    coords = np.asarray(coords, float)
    period = 1.0 / params.frame_rate_hz
    k = np.arange(int(np.floor((t_truth[-1] - t_truth[0] - params.exposure_s) / period)))
    t_end = t_truth[0] + params.exposure_s + k * period
    jitter = counter_gamma(seed, _S_FRAME_JITTER, k, 1.0) * params.jitter_mean_s
    stamps = t_end + params.buffered_frames * period + params.transfer_s + jitter
    sub = (np.arange(2) + 0.5) / 2 - 1.0  # two instants across the exposure
    camera = camera_pose_for(coords[::20])
    energies, prev = [], None
    for i0 in range(0, len(k), batch):
        kk = k[i0:i0 + batch]
        ts = (t_end[i0:i0 + batch, None] + sub[None, :] * params.exposure_s).ravel()
        c = np.column_stack([np.interp(ts, t_truth, coords[:, j]) for j in range(4)])
        frames = render(c, np.interp(ts, t_truth, jaw), camera).reshape(len(kk), len(sub), *IMAGE_SHAPE).mean(axis=1)
        frames += params.image_noise_std * counter_normal(
            seed, _S_FRAME_NOISE, kk, IMAGE_SHAPE[0] * IMAGE_SHAPE[1]).reshape(frames.shape)
        if prev is not None:
            frames_all = np.concatenate([prev[None], frames])
        else:
            frames_all = frames
        if frames_out is not None:
            frames_out.extend(frames)
        energies.append(np.abs(np.diff(frames_all, axis=0)).mean(axis=(1, 2)))
        prev = frames[-1]
    energy = np.concatenate(energies)
    return stamps, 0.5 * (stamps[1:] + stamps[:-1]), energy
