"""Trocar geometry: the batched conversions agree with the scalar (Drake-typed) ones and round-trip."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from pydrake.math import RigidTransform, RotationMatrix

from lapdrake.geometry import (TrocarCoordinates, rotation_from_trocar, rotations_from_trocar,
                               tip_deltas_in_anchor_frame, tip_deltas_in_anchor_frames, tip_pose_from_trocar,
                               look_at, trocar_from_rotation, trocar_from_rotations, wrap_angle)

# Depression stays 0.05 rad away from ±π/2, where the shaft is vertical and heading is undefined;
# there the round trip loses heading to float rounding.
MAX_DEPRESSION = np.pi / 2 - 0.05
ANGLES = st.floats(-np.pi, np.pi)


def _poses(n):
    """(roll, depression, heading) arrays of n poses (n an int or a strategy of ints)."""
    if not isinstance(n, int):
        return n.flatmap(_poses)
    return st.tuples(arrays(float, n, elements=st.floats(-4.0, 4.0)),
                     arrays(float, n, elements=st.floats(-MAX_DEPRESSION, MAX_DEPRESSION)),
                     arrays(float, n, elements=st.floats(-4.0, 4.0)))


@settings(max_examples=50, deadline=None)
@given(_poses(st.integers(1, 12)))
def test_batched_rotations_equal_scalar_rotations_and_round_trip(poses):
    roll, depression, heading = poses
    R = rotations_from_trocar(roll, depression, heading)
    assert R.shape == (len(roll), 3, 3)
    for k in range(len(roll)):
        ref = rotation_from_trocar(roll[k], depression[k], heading[k]).matrix()
        np.testing.assert_allclose(R[k], ref, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nji,njk->nik", R, R), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    back = trocar_from_rotations(R)
    for k in range(len(roll)):
        scalar = trocar_from_rotation(RotationMatrix(R[k]))
        np.testing.assert_allclose([b[k] for b in back], scalar, atol=1e-12)
    # Round trip: angles come back (roll and heading modulo 2π) — float rounding only, hence 1e-9.
    np.testing.assert_allclose(wrap_angle(back[0] - roll), 0.0, atol=1e-9)
    np.testing.assert_allclose(back[1], depression, atol=1e-9)
    np.testing.assert_allclose(wrap_angle(back[2] - heading), 0.0, atol=1e-9)


@settings(max_examples=25, deadline=None)
@given(_poses(6), arrays(float, 6, elements=st.floats(0.0, 0.25)),
       arrays(float, 3, elements=st.floats(-1.0, 1.0)))
def test_batched_anchor_deltas_equal_the_scalar_labels(poses, depth, p_WT):
    roll, depression, heading = poses
    coords = [TrocarCoordinates(roll[k], depression[k], heading[k], depth[k]) for k in range(6)]
    X = [tip_pose_from_trocar(p_WT, c) for c in coords]
    p_WE = np.array([x.translation() for x in X])
    # Every pose in turn as the anchor of the same six tips.
    R_anchor = rotations_from_trocar(roll, depression, heading)
    got = tip_deltas_in_anchor_frames(R_anchor, p_WE, np.broadcast_to(p_WE, (6, 6, 3)),
                                      np.broadcast_to(roll, (6, 6)), roll)
    for a in range(6):
        ref = tip_deltas_in_anchor_frame(X[a], p_WE, roll, roll[a])
        np.testing.assert_allclose(got[a], ref, atol=1e-12)
        # The anchor itself is at zero; positions in its frame keep their distance from it.
        np.testing.assert_allclose(got[a, a], 0.0, atol=1e-12)
        np.testing.assert_allclose(np.linalg.norm(got[a, :, :3], axis=1),
                                   np.linalg.norm(p_WE - p_WE[a], axis=1), atol=1e-12)


@given(ANGLES, st.floats(-MAX_DEPRESSION, MAX_DEPRESSION), ANGLES)
def test_scalar_round_trip_through_a_drake_pose(roll, depression, heading):
    X = RigidTransform(rotation_from_trocar(roll, depression, heading), [0.1, -0.2, 0.3])
    got = trocar_from_rotation(X.rotation())
    np.testing.assert_allclose(wrap_angle(np.subtract(got, [roll, depression, heading])), 0.0, atol=1e-9)


def test_a_camera_looks_at_its_target_with_image_y_down():
    p_WC = np.array([0.3, -0.2, 0.5])
    target = [0.5, 0.1, 0.1]
    R_WC = look_at(p_WC, target)
    np.testing.assert_allclose(R_WC.T @ R_WC, np.eye(3), atol=1e-12)
    assert np.linalg.det(R_WC) > 0
    view = (np.asarray(target) - p_WC) / np.linalg.norm(np.asarray(target) - p_WC)
    np.testing.assert_allclose(R_WC[:, 2], view, atol=1e-12)  # z along the view
    assert abs(R_WC[2, 0]) < 1e-12 and R_WC[2, 1] < 0  # x horizontal, y pointing down in the world
