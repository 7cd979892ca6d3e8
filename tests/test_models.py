import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from lapdrake.modeling import appendix, fr3
from lapdrake.modeling.rig import add_arm_with_instrument


def test_fr3_flange_at_zero_matches_franka_published_pose():
    X = fr3.forward_kinematics_flange(np.zeros(7))
    np.testing.assert_allclose(X[:3, 3], [0.088, 0.0, 0.926], atol=1e-9)
    np.testing.assert_allclose(X[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-9)


@pytest.mark.parametrize("seed", range(3))
def test_fr3_sdf_kinematics_equal_the_dh_table(seed):
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(fr3.fr3_sdf(), "sdf")
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("fr3_link0"))
    plant.Finalize()
    q = np.random.default_rng(seed).uniform(fr3.Q_MIN, fr3.Q_MAX)
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    X = plant.GetFrameByName("fr3_flange").CalcPoseInWorld(context).GetAsMatrix4()
    np.testing.assert_allclose(X, fr3.forward_kinematics_flange(q), atol=1e-9)
    np.testing.assert_allclose(plant.GetPositionUpperLimits(), fr3.Q_MAX)
    np.testing.assert_allclose(plant.GetVelocityUpperLimits(), fr3.V_MAX)
    total_mass = sum(plant.get_body(b).default_mass() for b in plant.GetBodyIndices(plant.GetModelInstanceByName("fr3")))
    assert total_mass == pytest.approx(sum(m for m, _, _ in fr3.INERTIALS.values()), rel=1e-6)


def test_instrument_tip_sits_on_the_flange_axis_at_the_shaft_end():
    plant = MultibodyPlant(0.0)
    h = add_arm_with_instrument(plant, "left", RigidTransform(), "grasper")
    plant.Finalize()
    context = plant.CreateDefaultContext()
    X_FE = h.tip_frame.CalcPose(context, h.flange_frame)
    np.testing.assert_allclose(X_FE.translation()[:2], 0.0, atol=1e-12)
    assert 0.3 <= h.geometry.shaft_length_m <= 0.36  # 5 mm instruments, 300–360 mm shafts
    assert X_FE.translation()[2] == pytest.approx(h.geometry.tip_offset_m)


@pytest.mark.parametrize("rings,sectors,layers,expected", [(1, 6, 6, 108), (2, 8, 7, 504)])
def test_appendix_mesh_is_conforming_and_positive(rings, sectors, layers, expected):
    v, t = appendix.tube_tet_mesh(0.004, 0.05, rings, sectors, layers)
    assert len(t) == expected
    p = v[t]
    vol = np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6
    assert np.all(vol > 0)
    # Conforming: the boundary is exactly the tube's side and two caps.
    from lapdrake.modeling.tet_mesh import boundary_faces
    faces = boundary_faces(t)
    assert len(faces) == 2 * sectors * layers + 2 * (sectors + 2 * sectors * (rings - 1))
    polygon_area = 0.5 * sectors * (0.004 ** 2) * np.sin(2 * np.pi / sectors)
    assert vol.sum() == pytest.approx(polygon_area * 0.05, rel=1e-9)


def test_appendix_vtk_loads_as_a_drake_deformable(tmp_path):
    from pydrake.geometry import GeometryInstance, Mesh
    from pydrake.multibody.fem import DeformableBodyConfig
    from pydrake.multibody.plant import MultibodyPlantConfig, AddMultibodyPlant
    from pydrake.systems.framework import DiagramBuilder
    v, t = appendix.tube_tet_mesh(0.004, 0.05, 1, 6, 6)
    path = appendix.write_vtk(tmp_path / "a.vtk", v, t)
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=2e-3, discrete_contact_approximation="sap"), builder)
    body = plant.mutable_deformable_model().RegisterDeformableBody(
        GeometryInstance(RigidTransform(), Mesh(str(path)), "appendix"), DeformableBodyConfig(), 0.004)
    plant.Finalize()
    ref = plant.deformable_model().GetReferencePositions(body).reshape(-1, 3)
    np.testing.assert_allclose(ref, v, atol=1e-12)  # vertex order is preserved: the monitor relies on it


@pytest.mark.parametrize("layers", [5, 6, 8])
def test_cut_site_material_point_is_on_the_axis_at_any_resolution_and_moves_with_the_tissue(layers):
    from lapdrake.modeling.tet_mesh import barycentric_point
    v, t = appendix.tube_tet_mesh(0.004, 0.05, 1, 8, layers)
    p = np.array([0.3 * 0.05, 0.0, 0.0])  # 15 mm along the axis: between two layers for 5, 6 and 8
    indices, w = barycentric_point(v, t, p)
    assert w.sum() == pytest.approx(1.0) and np.all(w >= 0)
    np.testing.assert_allclose(w @ v[indices], p, atol=1e-12)
    # An affine deformation of the tissue carries the material point exactly.
    A = np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.1], [0.05, 0.0, 1.2]])
    b = np.array([0.01, -0.02, 0.003])
    np.testing.assert_allclose(w @ (v[indices] @ A.T + b), A @ p + b, atol=1e-12)
    # The old nearest-ring site sits up to half a layer away from the point the surgeon aims at.
    fraction = v[:, 0] / 0.05
    ring = np.flatnonzero(np.abs(fraction - 0.3) <= np.abs(fraction - 0.3).min() + 1e-9)
    assert np.linalg.norm(v[ring].mean(axis=0) - p) <= 0.5 * 0.05 / layers + 1e-12
    with pytest.raises(ValueError, match="outside"):
        barycentric_point(v, t, [0.02, 0.01, 0.0])


def test_tube_mesh_file_is_the_mesh_and_its_vtk_named_by_content(tmp_path):
    mesh = appendix.tube_mesh_file(tmp_path, 0.004, 0.05, 1, 6, 6)
    v, t = appendix.tube_tet_mesh(0.004, 0.05, 1, 6, 6)
    np.testing.assert_array_equal(mesh.vertices, v)
    np.testing.assert_array_equal(mesh.tets, t)
    assert mesh.path.parent == tmp_path and mesh.path.read_text() == appendix.vtk_text(v, t)
    assert appendix.tube_mesh_file(tmp_path, 0.004, 0.05, 1, 6, 6).path == mesh.path  # one file per mesh
    assert appendix.tube_mesh_file(tmp_path, 0.004, 0.05, 1, 6, 7).path != mesh.path
