"""Reading logger channels back into instrument quantities (what every downstream reader does).

- Attitude: the raw quaternion is R_WB of the board; the board is the tip frame turned by the mount roll
  about the shaft (the ex-vivo board is upside down), so R_WE = R_WB · Rz(−mount_roll). Roll and
  depression are gravity-referenced; heading drifts with the magnetometer and is returned only for
  completeness.
- Depth: d = ℓ − r, with r the ToF range (less its calibrated offset) and ℓ the board-to-tip length.
"""

import numpy as np
from scipy.spatial.transform import Rotation


def rotations_from_quaternions(q_wxyz) -> Rotation:
    q = np.asarray(q_wxyz, float).reshape(-1, 4)
    return Rotation.from_quat(np.column_stack([q[:, 1:], q[:, 0]]))


def trocar_angles_from_quaternions(q_wxyz, mount_roll_rad: float = 0.0):
    """(roll, depression, heading) arrays from board quaternions (w, x, y, z), the mount roll undone.

    Roll is unwrapped along the samples.
    """
    R_WE = rotations_from_quaternions(q_wxyz) * Rotation.from_rotvec([0.0, 0.0, -mount_roll_rad])
    R = R_WE.as_matrix()
    x, z = R[:, :, 0], R[:, :, 2]
    depression = np.arcsin(np.clip(-z[:, 2], -1.0, 1.0))
    heading = np.arctan2(z[:, 1], z[:, 0])
    h = np.stack([-np.sin(heading), np.cos(heading), np.zeros_like(heading)], axis=-1)
    y_ref = np.cross(z, h)
    roll = np.arctan2(np.sum(x * y_ref, axis=1), np.sum(x * h, axis=1))
    return np.unwrap(roll), depression, heading


def depth_from_range(range_m, shaft_length_m: float, range_offset_m: float = 0.0, range_scale: float = 1.0):
    """Insertion depth d = ℓ − r from ToF ranges (with the board's calibrated gain and offset removed)."""
    r = (np.asarray(range_m, float) - range_offset_m) / range_scale
    return shaft_length_m - r


def angular_speed(gyro_rad_s) -> np.ndarray:
    """|ω| of gyro rows (any frame)."""
    return np.linalg.norm(np.asarray(gyro_rad_s, float).reshape(-1, 3), axis=1)
