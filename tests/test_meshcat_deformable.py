"""DeformableVisualizer and boundary_faces: the surface drawn is the closed, outward boundary."""

import numpy as np
import pytest
from pydrake.geometry import GeometryInstance, Mesh, Meshcat, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.fem import DeformableBodyConfig
from pydrake.systems.framework import DiagramBuilder

from lapdrake.modeling.appendix import tube_tet_mesh, write_vtk
from lapdrake.systems.sim.deformable_visualizer import DeformableVisualizer, boundary_faces


def _enclosed_volume(vertices, faces):
    """Divergence theorem: Σ p0 · (p1 × p2) / 6 over outward triangles."""
    p = np.asarray(vertices)[faces]
    return np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum() / 6.0


def _edges_each_shared_by_two(faces):
    edges = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return bool(np.all(counts == 2))


# A unit cube split into 5 tets (one central, four corners), all positively oriented.
_CUBE = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float)
_CUBE_TETS = np.array([[0, 1, 2, 4], [1, 3, 2, 7], [4, 1, 7, 5], [7, 2, 4, 6], [1, 2, 4, 7]])


def test_single_tet_faces_point_outward():
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    faces = boundary_faces([[0, 1, 2, 3]])
    assert faces.shape == (4, 3)
    assert _enclosed_volume(p, faces) == pytest.approx(1 / 6)


def test_cube_boundary_drops_interior_faces():
    a, b, c, d = (_CUBE[_CUBE_TETS[:, i]] for i in range(4))
    assert np.all(np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) > 0)
    faces = boundary_faces(_CUBE_TETS)
    assert faces.shape == (12, 3)  # 6 sides × 2 triangles; the central tet's 4 faces are interior.
    assert _edges_each_shared_by_two(faces)
    assert _enclosed_volume(_CUBE, faces) == pytest.approx(1.0)


def test_negatively_oriented_tets_are_fixed_when_vertices_are_given():
    flipped = _CUBE_TETS[:, [1, 0, 2, 3]]
    assert _enclosed_volume(_CUBE, boundary_faces(flipped)) == pytest.approx(-1.0)
    assert _enclosed_volume(_CUBE, boundary_faces(flipped, _CUBE)) == pytest.approx(1.0)
    assert _enclosed_volume(_CUBE, boundary_faces(flipped, _CUBE.T)) == pytest.approx(1.0)


@pytest.fixture(scope="module")
def meshcat():
    return Meshcat()


def _plant_with(geometry, builder):
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=1e-3, discrete_contact_approximation="sap"), builder)
    body_id = plant.mutable_deformable_model().RegisterDeformableBody(
        GeometryInstance(RigidTransform([0, 0, 0.1]), geometry, "tissue"), DeformableBodyConfig(), 0.005)
    plant.Finalize()
    return plant, scene_graph, body_id


def test_sphere_surface_from_drakes_own_mesh_is_drawn(meshcat):
    builder = DiagramBuilder()
    plant, scene_graph, body_id = _plant_with(Sphere(0.01), builder)
    viz = builder.AddSystem(DeformableVisualizer(meshcat, plant, body_id, scene_graph=scene_graph,
                                                 prefix="test_sphere"))
    builder.Connect(plant.get_deformable_body_configuration_output_port(), viz.get_input_port())
    diagram = builder.Build()
    [faces] = viz.surface_faces()
    p_WV = plant.deformable_model().GetReferencePositions(body_id).reshape(-1, 3)
    assert _edges_each_shared_by_two(faces)
    # The meshed sphere's volume is a little under 4/3 π r³ (inscribed polyhedron).
    volume = _enclosed_volume(p_WV - [0, 0, 0.1], faces)
    assert 0.8 * 4 / 3 * np.pi * 0.01**3 < volume < 4 / 3 * np.pi * 0.01**3
    assert not meshcat.HasPath("test_sphere/tissue")
    diagram.ForcedPublish(diagram.CreateDefaultContext())
    assert meshcat.HasPath("test_sphere/tissue")


def test_vtk_tube_surface_from_tet_connectivity(meshcat, tmp_path):
    vertices, tets = tube_tet_mesh(radius=0.004, length=0.03, rings=1, sectors=6, layers=6)
    vtk = write_vtk(tmp_path / "tube.vtk", vertices, tets)
    builder = DiagramBuilder()
    plant, _, body_id = _plant_with(Mesh(str(vtk)), builder)
    viz = builder.AddSystem(DeformableVisualizer(meshcat, plant, [body_id], tets={body_id: tets},
                                                 prefix="test_tube"))
    builder.Connect(plant.get_deformable_body_configuration_output_port(), viz.get_input_port())
    diagram = builder.Build()
    [faces] = viz.surface_faces()
    assert _edges_each_shared_by_two(faces)
    # A hexagonal prism of circumradius r: (3√3/2) r² · length.
    assert _enclosed_volume(vertices, faces) == pytest.approx(1.5 * np.sqrt(3) * 0.004**2 * 0.03)
    diagram.ForcedPublish(diagram.CreateDefaultContext())
    assert meshcat.HasPath("test_tube/tissue")


def test_missing_surface_is_an_error(meshcat):
    builder = DiagramBuilder()
    plant, _, body_id = _plant_with(Sphere(0.01), builder)
    with pytest.raises(ValueError, match="give faces, tets or the scene_graph"):
        DeformableVisualizer(meshcat, plant, body_id)
