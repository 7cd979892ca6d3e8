"""The appendix as a tetrahedral tube mesh that lapdrake generates itself (docs/design.md §7).

Drake's deformable model auto-meshes only spheres, so the tube is meshed here: a polar grid of
`rings` × `sectors` in the cross-section (a centre fan then quads split in two), extruded in `layers`
along +x, each triangular prism split into three tetrahedra by the global vertex order, which keeps
neighbouring prisms conforming. Rings 1 × sectors 6 × layers 6 gives 108 tets; 2 × 8 × 7 gives 504.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np

from lapdrake.atomic_files import write_text_atomically


@dataclasses.dataclass(frozen=True)
class TubeMesh:
    """A tube's tetrahedral mesh and the VTK file Drake reads it from."""

    vertices: np.ndarray   # (N, 3), the tube's frame: +x along it from its base centre
    tets: np.ndarray       # (M, 4) vertex indices, positively oriented
    path: Path             # the legacy ASCII VTK file of it


def tube_mesh_file(folder, radius: float, length: float, rings: int, sectors: int, layers: int) -> TubeMesh:
    """The tube's mesh (tube_tet_mesh) and its VTK file in `folder`, named by its content: one file per
    distinct mesh, shared by every build and process, written only when absent and atomically (a
    concurrent build reads the old or the whole new file)."""
    vertices, tets = tube_tet_mesh(radius, length, rings, sectors, layers)
    text = vtk_text(vertices, tets)
    path = Path(folder) / f"appendix_{hashlib.sha1(text.encode()).hexdigest()[:16]}.vtk"
    if not path.exists():
        write_text_atomically(path, text)
    return TubeMesh(vertices, tets, path)


def tube_tet_mesh(radius: float, length: float, rings: int, sectors: int, layers: int):
    """Returns (vertices (N, 3), tets (M, 4)) of a solid cylinder along +x from x = 0 to x = length."""
    section = [(0.0, 0.0)]
    for r in range(1, rings + 1):
        rho = radius * r / rings
        for s in range(sectors):
            phi = 2 * np.pi * s / sectors
            section.append((rho * np.cos(phi), rho * np.sin(phi)))
    section = np.array(section)

    def ring_index(r, s):
        return 0 if r == 0 else 1 + (r - 1) * sectors + (s % sectors)

    triangles = []
    for s in range(sectors):
        triangles.append((0, ring_index(1, s), ring_index(1, s + 1)))
    for r in range(1, rings):
        for s in range(sectors):
            a, b = ring_index(r, s), ring_index(r, s + 1)
            c, d = ring_index(r + 1, s), ring_index(r + 1, s + 1)
            triangles += [(a, c, d), (a, d, b)]

    n_sec = len(section)
    xs = np.linspace(0.0, length, layers + 1)
    vertices = np.array([(x, y, z) for x in xs for (y, z) in section])
    tets = []
    for layer in range(layers):
        lo, hi = layer * n_sec, (layer + 1) * n_sec
        for tri in triangles:
            bottom = [lo + i for i in tri]
            top = [hi + i for i in tri]
            tets += _split_prism(bottom, top)
    tets = np.array(tets, dtype=int)
    return vertices, _positively_oriented(vertices, tets)


def _split_prism(bottom, top):
    """Three tets of the prism bottom(a,b,c)-top(a',b',c'), split by the smallest-index diagonal rule."""
    # Rotate so the prism's smallest vertex index is at bottom[0] or top[0]-consistent position.
    verts = bottom + top
    m = int(np.argmin(verts))
    rot = m % 3
    b = bottom[rot:] + bottom[:rot]
    t = top[rot:] + top[:rot]
    if m >= 3:  # smallest is on top: mirror the prism.
        b, t = t, b
    a0, a1, a2 = b
    c0, c1, c2 = t
    # Diagonal on quad (a1, a2, c2, c1): from the smaller of min(a1, c2), min(a2, c1).
    if min(a1, c2) < min(a2, c1):
        return [(a0, a1, a2, c2), (a0, a1, c2, c1), (a0, c1, c2, c0)]
    return [(a0, a1, a2, c1), (a0, c1, a2, c2), (a0, c1, c2, c0)]


def _positively_oriented(vertices: np.ndarray, tets: np.ndarray) -> np.ndarray:
    p = vertices[tets]
    volume = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])
    if np.any(np.abs(volume) < 1e-15):
        raise ValueError("degenerate tetrahedron in the generated appendix mesh")
    flipped = tets.copy()
    flipped[volume < 0, 2], flipped[volume < 0, 3] = tets[volume < 0, 3], tets[volume < 0, 2]
    return flipped


def write_vtk(path: Path, vertices: np.ndarray, tets: np.ndarray) -> Path:
    """Writes a legacy ASCII VTK unstructured grid of tetrahedra (VTK cell type 10)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(vtk_text(vertices, tets))
    return path


def vtk_text(vertices: np.ndarray, tets: np.ndarray) -> str:
    """The legacy ASCII VTK text of a tetrahedral mesh."""
    lines = ["# vtk DataFile Version 3.0", "lapdrake appendix tet mesh", "ASCII", "DATASET UNSTRUCTURED_GRID",
             f"POINTS {len(vertices)} double"]
    lines += [f"{x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
    lines.append(f"CELLS {len(tets)} {5 * len(tets)}")
    lines += [f"4 {a} {b} {c} {d}" for a, b, c, d in tets]
    lines.append(f"CELL_TYPES {len(tets)}")
    lines += ["10"] * len(tets)
    return "\n".join(lines) + "\n"
