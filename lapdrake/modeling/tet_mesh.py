"""Tetrahedral-mesh helpers shared by the appendix model, the station and the Meshcat drawing."""

from __future__ import annotations

import numpy as np

# The tet (v0, v1, v2, v3) is positively oriented when (v1 − v0) × (v2 − v0) · (v3 − v0) > 0 (Drake's
# VolumeMesh convention). Its four faces, each listed so that its right-handed normal points out of
# the tet (away from the vertex it leaves out).
_TET_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])


def boundary_faces(tets: np.ndarray, vertices: np.ndarray | None = None) -> np.ndarray:
    """The surface of a tetrahedral mesh: the faces that belong to exactly one tet, outward.

    Args:
        tets: (T, 4) vertex indices.
        vertices: optional (N, 3) (or 3×N) positions. When given, each tet's orientation is measured and
            faces of negatively oriented tets are flipped, so the result is outward whatever the file's
            convention; without it the tets are taken to be positively oriented (Drake's convention).

    Returns:
        (M, 3) int32 vertex indices, each face counter-clockwise seen from outside.
    """
    tets = np.asarray(tets, dtype=np.int64).reshape(-1, 4)
    if vertices is not None:
        p = np.asarray(vertices, dtype=float)
        if p.shape[0] == 3 and p.shape[1] != 3:
            p = p.T
        a, b, c, d = (p[tets[:, i]] for i in range(4))
        negative = np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) < 0
        tets = tets.copy()
        tets[negative] = tets[negative][:, [0, 2, 1, 3]]  # Swap two vertices: flips orientation.
    faces = tets[:, _TET_FACES].reshape(-1, 3)  # (4T, 3), outward per tet.
    keys = np.sort(faces, axis=1)
    _, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    return faces[counts[inverse.ravel()] == 1].astype(np.int32)


def barycentric_point(vertices: np.ndarray, tets: np.ndarray, p) -> tuple[np.ndarray, np.ndarray]:
    """A material point: the tet of the mesh that contains `p` and p's barycentric weights in it.

    The point then moves with the tissue as `weights @ deformed_vertices[indices]`, at any mesh
    resolution (the nearest vertex would sit up to half an element away). A point on a shared face or
    edge goes to the tet that contains it most deeply; one outside the mesh raises ValueError.

    Args:
        vertices: (N, 3) reference positions.
        tets: (T, 4) vertex indices.
        p: (3,) the point, in the vertices' frame.

    Returns:
        (indices (4,) int, weights (4,) summing to 1, each ≥ 0 within 1e-9).
    """
    v = np.asarray(vertices, float)
    tets = np.asarray(tets, np.int64).reshape(-1, 4)
    a = v[tets[:, 0]]
    edges = np.stack([v[tets[:, i]] - a for i in (1, 2, 3)], axis=2)  # (T, 3, 3): columns v_i − v_0
    tail = np.linalg.solve(edges, (np.asarray(p, float) - a)[:, :, None])[:, :, 0]
    weights = np.column_stack([1.0 - tail.sum(axis=1), tail])
    best = int(np.argmax(weights.min(axis=1)))
    if weights[best].min() < -1e-9:
        raise ValueError(f"point {np.asarray(p).tolist()} lies outside the tetrahedral mesh")
    w = np.clip(weights[best], 0.0, None)
    return tets[best].copy(), w / w.sum()
