"""A headless-Chromium screenshot of Meshcat shows a box and a deformed deformable surface."""

import os

import cv2
import numpy as np
import pytest
from pydrake.geometry import Box, GeometryInstance, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform
from pydrake.multibody.fem import DeformableBodyConfig
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.systems.framework import DiagramBuilder

from lapdrake.meshcat_screenshot import is_blank, screenshot
from lapdrake.systems.sim.deformable_visualizer import DeformableVisualizer

CHROMIUM = "/usr/bin/chromium"


def test_is_blank_on_flat_and_textured_images():
    assert is_blank(np.full((60, 80, 3), 255, np.uint8))
    textured = np.zeros((60, 80, 3), np.uint8)
    textured[::4] = 200
    assert not is_blank(textured)


def _fraction(image_bgr, lo_bgr, hi_bgr):
    return float(cv2.inRange(image_bgr, np.array(lo_bgr), np.array(hi_bgr)).mean() / 255.0)


@pytest.mark.skipif(not os.path.exists(CHROMIUM),
                    reason=f"{CHROMIUM} is absent (apt-get install -y chromium; CI installs it)")
def test_screenshot_shows_box_and_deformed_surface(tmp_path):
    meshcat = Meshcat()
    meshcat.SetObject("box", Box(0.15, 0.15, 0.15), Rgba(0.9, 0.05, 0.05, 1.0))
    meshcat.SetTransform("box", RigidTransform([0.0, -0.18, 0.1]))

    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=1e-3, discrete_contact_approximation="sap"), builder)
    p_WS = np.array([0.0, 0.12, 0.1])
    body_id = plant.mutable_deformable_model().RegisterDeformableBody(
        GeometryInstance(RigidTransform(p_WS), Sphere(0.08), "tissue"), DeformableBodyConfig(), 0.04)
    plant.Finalize()
    viz = builder.AddSystem(DeformableVisualizer(meshcat, plant, body_id, scene_graph=scene_graph,
                                                 rgba=Rgba(0.05, 0.8, 0.1, 1.0)))
    builder.Connect(plant.get_deformable_body_configuration_output_port(), viz.get_input_port())
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyContextFromRoot(context)
    # Squash the sphere to half its height and push its top sideways: a visibly deformed surface.
    p = plant.deformable_model().GetReferencePositions(body_id).reshape(-1, 3) - p_WS
    deformed = p * [1.0, 1.0, 0.5] + np.outer(np.clip(p[:, 2], 0, None), [0.0, 0.6, 0.0]) + p_WS
    plant.deformable_model().SetPositions(plant_context, body_id, deformed.T)
    diagram.ForcedPublish(context)
    meshcat.SetCameraPose(np.array([0.6, 0.0, 0.35]), np.array([0.0, 0.0, 0.08]))

    png = screenshot(meshcat.web_url(), tmp_path / "meshcat.png", wait_ms=8000)
    assert not is_blank(png)
    image = cv2.imread(png)
    # Red box and green surface are both in view (lit, so well short of pure colours).
    assert _fraction(image, (0, 0, 90), (80, 80, 255)) > 0.01
    assert _fraction(image, (0, 90, 0), (100, 255, 100)) > 0.01
    out = os.environ.get("LAPDRAKE_SCREENSHOT_OUT")
    if out:  # For a person to look at.
        cv2.imwrite(out, image)
