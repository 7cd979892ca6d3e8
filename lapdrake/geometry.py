"""Trocar coordinates of a rigid instrument through a remote centre of motion (docs/design.md §2).

A shaft through the trocar point p_WT has four degrees of freedom:

- roll ρ about the shaft,
- depression θ, the shaft angle below horizontal,
- heading ψ, the azimuth of the shaft's horizontal projection,
- depth d, the distance from the trocar point to the tip along the shaft.

The tip frame E has its z axis along the shaft pointing into the body, s = [cosθ cosψ, cosθ sinψ, −sinθ].
At zero roll its x axis is the horizontal h = [−sinψ, cosψ, 0]; roll turns x about z. Roll and
depression are gravity-referenced (what the IMU measures without the magnetometer); heading is not.

Each conversion has one implementation, batched over samples (`rotations_from_trocar`,
`trocar_from_rotations`, `tip_deltas_in_anchor_frames`: what the logger model, alignment and export run
on whole recordings); the scalar Drake-typed forms used by the systems are thin wrappers around them.
"""

from __future__ import annotations

import dataclasses

import math

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix


@dataclasses.dataclass(frozen=True)
class TrocarCoordinates:
    roll: float
    depression: float
    heading: float
    depth: float

    def as_array(self) -> np.ndarray:
        return np.array([self.roll, self.depression, self.heading, self.depth])

    @staticmethod
    def from_array(x) -> "TrocarCoordinates":
        return TrocarCoordinates(*map(float, x))


def shaft_direction(depression, heading) -> np.ndarray:
    """Unit shaft direction s_W (into the body) for a depression and heading; arrays give (..., 3)."""
    c = np.cos(depression)
    return np.stack([c * np.cos(heading), c * np.sin(heading), -np.sin(depression)], axis=-1)


def rotations_from_trocar(roll, depression, heading) -> np.ndarray:
    """R_WE matrices (..., 3, 3) of the tip frame for arrays of trocar angles (broadcast together)."""
    roll, depression, heading = np.broadcast_arrays(*(np.asarray(a, float) for a in (roll, depression, heading)))
    z = shaft_direction(depression, heading)
    h = np.stack([-np.sin(heading), np.cos(heading), np.zeros_like(heading)], axis=-1)
    y_ref = np.cross(z, h)
    x = np.cos(roll)[..., None] * h + np.sin(roll)[..., None] * y_ref
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=-1)


def rotation_from_trocar(roll: float, depression: float, heading: float) -> RotationMatrix:
    """R_WE of the tip frame (rotations_from_trocar of one pose, in scalar `math`: the IK and the
    scripted surgeon call it every control tick, where numpy's per-call overhead dominated)."""
    cd, sd = math.cos(depression), math.sin(depression)
    ch, sh = math.cos(heading), math.sin(heading)
    cr, sr = math.cos(roll), math.sin(roll)
    z = (cd * ch, cd * sh, -sd)
    h = (-sh, ch, 0.0)
    y_ref = (z[1] * h[2] - z[2] * h[1], z[2] * h[0] - z[0] * h[2], z[0] * h[1] - z[1] * h[0])
    x = tuple(cr * a + sr * b for a, b in zip(h, y_ref))
    y = (z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0])
    return RotationMatrix(np.array([[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]]))


def tip_pose_from_trocar(p_WT: np.ndarray, coords: TrocarCoordinates) -> RigidTransform:
    """X_WE of the tip for trocar coordinates about the trocar point p_WT."""
    R_WE = rotation_from_trocar(coords.roll, coords.depression, coords.heading)
    p_WE = np.asarray(p_WT, float) + coords.depth * R_WE.col(2)
    return RigidTransform(R_WE, p_WE)


def tip_position_from_trocar(p_WT: np.ndarray, depression: float, heading: float, depth: float) -> np.ndarray:
    """p_WE of tip_pose_from_trocar (roll does not move the tip), bit for bit: the shaft direction in
    the scalar `math` of rotation_from_trocar, without the rotation the IK's target does not need."""
    cd = math.cos(depression)
    s_W = np.array([cd * math.cos(heading), cd * math.sin(heading), -math.sin(depression)])
    return np.asarray(p_WT, float) + depth * s_W


def trocar_from_rotations(R_WE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(roll, depression, heading) arrays (...) of tip-frame rotation matrices R_WE (..., 3, 3).

    Heading is undefined at depression ±π/2 (shaft vertical); NaN matrices give NaN angles.
    """
    R = np.asarray(R_WE, float)
    x, z = R[..., :, 0], R[..., :, 2]
    depression = np.arcsin(np.clip(-z[..., 2], -1.0, 1.0))
    heading = np.arctan2(z[..., 1], z[..., 0])
    h = np.stack([-np.sin(heading), np.cos(heading), np.zeros_like(heading)], axis=-1)
    y_ref = np.cross(z, h)
    roll = np.arctan2(np.sum(x * y_ref, axis=-1), np.sum(x * h, axis=-1))
    return roll, depression, heading


def trocar_from_rotation(R_WE: RotationMatrix) -> tuple[float, float, float]:
    """(roll, depression, heading) of a tip-frame orientation (trocar_from_rotations of one matrix).

    The same formulas in scalar `math`: it runs in the sensors and the IK several times per control
    tick, where numpy's per-call overhead on 3-vectors cost ~250 µs a call.
    """
    (x0, _, z0), (x1, _, z1), (x2, _, z2) = R_WE.matrix().tolist()
    depression = math.asin(min(1.0, max(-1.0, -z2)))
    heading = math.atan2(z1, z0)
    h0, h1 = -math.sin(heading), math.cos(heading)      # h = (h0, h1, 0)
    y0, y1, y2 = -z2 * h1, z2 * h0, z0 * h1 - z1 * h0   # y_ref = z × h
    roll = math.atan2(x0 * y0 + x1 * y1 + x2 * y2, x0 * h0 + x1 * h1)
    return roll, depression, heading


def trocar_from_tip_pose(p_WT: np.ndarray, X_WE: RigidTransform) -> TrocarCoordinates:
    """Trocar coordinates of a tip pose. Depth is measured along the shaft (signed)."""
    roll, depression, heading = trocar_from_rotation(X_WE.rotation())
    depth = float((X_WE.translation() - np.asarray(p_WT, float)) @ X_WE.rotation().col(2))
    return TrocarCoordinates(roll, depression, heading, depth)


def trocar_from_tip_position(p_WT: np.ndarray, p_WE: np.ndarray, roll: float) -> TrocarCoordinates:
    """Trocar coordinates that put the tip at p_WE with the given roll (the RCM fixes the rest)."""
    r = np.asarray(p_WE, float) - np.asarray(p_WT, float)
    depth = float(np.linalg.norm(r))
    depression = float(np.arcsin(np.clip(-r[2] / depth, -1.0, 1.0)))
    heading = float(np.arctan2(r[1], r[0]))
    return TrocarCoordinates(roll, depression, heading, depth)


def look_at(p_WC, target_W) -> np.ndarray:
    """R_WC of a camera at p_WC looking at target_W: z along the view direction, x horizontal (z × world
    +z), y = z × x, down in the image (Drake's RgbdSensor convention). The view must not be vertical."""
    z = np.asarray(target_W, float) - p_WC
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def rcm_error(p_WT: np.ndarray, p_WS: np.ndarray, s_W: np.ndarray) -> float:
    """Distance from the trocar point to the shaft line through p_WS along unit s_W (metres)."""
    r = np.asarray(p_WT, float) - np.asarray(p_WS, float)
    return float(np.linalg.norm(r - (r @ s_W) * s_W))


def skew(a: np.ndarray) -> np.ndarray:
    """The cross-product matrix [a]×: skew(a) @ b = a × b."""
    x, y, z = np.asarray(a, float).tolist()  # floats: indexing numpy nine times cost more than the matrix
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def wrap_angle(a):
    """Wraps angles to (−π, π]."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def tip_deltas_in_anchor_frames(R_WE_anchor, p_WE_anchor, p_WE, roll, roll_anchor) -> np.ndarray:
    """Batched tip_deltas_in_anchor_frame: (N, K, 4) labels of K tip positions per anchor.

    R_WE_anchor (N, 3, 3) and p_WE_anchor (N, 3): the anchor tip frames; p_WE (N, K, 3) and roll (N, K):
    the tip positions and rolls to label; roll_anchor (N,).
    """
    R_WE_anchor = np.asarray(R_WE_anchor, float)
    dp = np.asarray(p_WE, float) - np.asarray(p_WE_anchor, float)[:, None, :]
    dp_E = np.matmul(dp, R_WE_anchor)  # row vectors: (R_EW · dp)^T = dp^T · R_WE
    droll = wrap_angle(np.asarray(roll, float) - np.asarray(roll_anchor, float)[:, None])
    return np.concatenate([dp_E, droll[..., None]], axis=-1)


def tip_deltas_in_anchor_frame(X_WE_anchor: RigidTransform, p_WE: np.ndarray, roll: np.ndarray,
                               roll_anchor: float) -> np.ndarray:
    """Chunk labels (Δx, Δy, Δz, Δρ) of tip positions p_WE (N, 3) relative to the anchor tip frame.

    Positions are expressed in the anchor's tool frame, so labels are invariant to the heading zero and
    to the trocar location (docs/design.md §2).
    """
    return tip_deltas_in_anchor_frames(
        X_WE_anchor.rotation().matrix()[None], X_WE_anchor.translation()[None],
        np.asarray(p_WE, float).reshape(1, -1, 3), np.asarray(roll, float).reshape(1, -1),
        np.array([roll_anchor], float))[0]


def closest_points_of_segments(a0, a1, b0, b1) -> tuple[np.ndarray, np.ndarray]:
    """The closest points (on [a0, a1], on [b0, b1]) of two line segments in 3-D (Ericson, Real-Time
    Collision Detection §5.1.9; parallel or degenerate segments take a0's end)."""
    a0, a1, b0, b1 = (np.asarray(x, float) for x in (a0, a1, b0, b1))
    d1, d2, r = a1 - a0, b1 - b0, a0 - b0
    a, e, f = float(d1 @ d1), float(d2 @ d2), float(d2 @ r)
    eps = 1e-18
    if a <= eps and e <= eps:
        return a0, b0
    if a <= eps:
        return a0, b0 + min(max(f / e, 0.0), 1.0) * d2
    c = float(d1 @ r)
    if e <= eps:
        return a0 + min(max(-c / a, 0.0), 1.0) * d1, b0
    b = float(d1 @ d2)
    denom = a * e - b * b
    s = min(max((b * f - c * e) / denom, 0.0), 1.0) if denom > eps else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        t, s = 0.0, min(max(-c / a, 0.0), 1.0)
    elif t > 1.0:
        t, s = 1.0, min(max((b - c) / a, 0.0), 1.0)
    return a0 + s * d1, b0 + t * d2
