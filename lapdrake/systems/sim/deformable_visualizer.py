"""DeformableVisualizer: draws deformable bodies' surfaces in Meshcat (this wheel's MeshcatVisualizer
does not draw deformable geometry)."""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import GeometryConfigurationVector, Meshcat, Rgba
from pydrake.multibody.tree import DeformableBodyId
from pydrake.systems.framework import LeafSystem

from lapdrake.modeling.tet_mesh import boundary_faces  # noqa: F401  (re-exported for callers)

def reference_tetrahedra(scene_graph, geometry_id) -> np.ndarray:
    """(T, 4) connectivity of a deformable geometry's reference VolumeMesh (e.g. Drake's own meshing
    of a Sphere), from the SceneGraph's inspector."""
    mesh = scene_graph.model_inspector().GetReferenceMesh(geometry_id)
    return np.array([[mesh.element(e).vertex(j) for j in range(4)] for e in range(mesh.num_elements())],
                    dtype=np.int64).reshape(-1, 4)


def _per_body(value, body_ids):
    if value is None:
        return {}
    if isinstance(value, Mapping):
        return dict(value)
    if len(body_ids) != 1:
        raise ValueError("with several deformable bodies, give faces/tets as a {body_id: array} mapping")
    return {body_ids[0]: value}


class DeformableVisualizer(LeafSystem):
    """
    .. pydrake_system::

        name: DeformableVisualizer
        input_ports:
        - deformable_body_configuration

    Every `period_s` (default 1/30 s) draws each deformable body's surface triangles in Meshcat with
    `SetTriangleMesh`, at the vertex positions p_WV that the plant's `deformable_body_configuration`
    output carries (a GeometryConfigurationVector: per geometry, the 3N world-frame vertex positions).
    Also draws on a forced publish and at initialization.

    The surface of each body is, in order of preference: `faces[body_id]` ((M, 3) vertex indices), the
    boundary of `tets[body_id]` ((T, 4), e.g. the tet connectivity of lapdrake's own .vtk appendix), or
    the boundary of the reference mesh that `scene_graph` holds (Drake's meshing of a Sphere).
    Each body is drawn at `{prefix}/{body name}`. Drawing has no state; nothing is recorded (Meshcat
    recordings do not capture SetTriangleMesh).
    """

    def __init__(self, meshcat: Meshcat, plant, body_ids: DeformableBodyId | Sequence[DeformableBodyId], *,
                 faces=None, tets=None, scene_graph=None, rgba: Rgba = Rgba(0.85, 0.45, 0.4, 1.0),
                 prefix: str = "deformable", period_s: float = 1.0 / 30.0):
        LeafSystem.__init__(self)
        if isinstance(body_ids, DeformableBodyId):
            body_ids = [body_ids]
        body_ids = list(body_ids)
        self._meshcat = meshcat
        self._rgba = rgba
        model = plant.deformable_model()
        faces_by_body = _per_body(faces, body_ids)
        tets_by_body = _per_body(tets, body_ids)
        # (geometry id, meshcat path, 3×M int32 faces) per body.
        self._bodies = []
        for body_id in body_ids:
            body = model.GetBody(body_id)
            geometry_id = model.GetGeometryId(body_id)
            reference = model.GetReferencePositions(body_id).reshape(-1, 3)
            if body_id in faces_by_body:
                f = np.asarray(faces_by_body[body_id], dtype=np.int32).reshape(-1, 3)
            elif body_id in tets_by_body:
                f = boundary_faces(tets_by_body[body_id], reference)
            elif scene_graph is not None:
                f = boundary_faces(reference_tetrahedra(scene_graph, geometry_id), reference)
            else:
                raise ValueError(f"deformable body {body.name()!r}: give faces, tets or the scene_graph")
            if f.size and f.max() >= len(reference):
                raise ValueError(f"deformable body {body.name()!r}: a face indexes vertex {f.max()} of "
                                 f"{len(reference)}")
            self._bodies.append((geometry_id, f"{prefix}/{body.name()}", np.asfortranarray(f.T)))

        self.DeclareAbstractInputPort("deformable_body_configuration",
                                      AbstractValue.Make(GeometryConfigurationVector()))
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._draw)
        self.DeclareForcedPublishEvent(self._draw)
        self.DeclareInitializationPublishEvent(self._draw)

    def surface_faces(self) -> list[np.ndarray]:
        """(M, 3) faces drawn for each body, in constructor order."""
        return [f.T.copy() for _, _, f in self._bodies]

    def _draw(self, context):
        configurations = self.get_input_port().Eval(context)
        for geometry_id, path, faces in self._bodies:
            p_WV = np.asfortranarray(np.asarray(configurations.value(geometry_id)).reshape(-1, 3).T)
            self._meshcat.SetTriangleMesh(path, p_WV, faces, self._rgba)
