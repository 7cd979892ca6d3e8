"""SimStation: two FR3s with instruments through trocars, a deformable appendix, an endoscope.

It exposes the station port contract of lapdrake.contract (identical for Sim/Replay/Hardware stations)
plus simulation-only ports that only the simulation-only systems read (`body_poses`,
`deformable_configuration`, `query_object`, `{arm}_instrument_state`, `energy_state`); no system of
the control stack is wired to them. The FR3s are position controlled by SAP's implicit PD on the
actuators (stable at any gain), with gravity compensated the way the real robot does it internally
(gravity disabled on the arms and instruments, enabled for tissue).
"""

from __future__ import annotations

import dataclasses
import logging
import os
import tempfile
from pathlib import Path

import numpy as np
from pydrake.geometry import (Box, PerceptionProperties, RenderLabel, Rgba, Cylinder, GeometryInstance,
                              Mesh, ProximityProperties, RenderEngineVtkParams, MakeRenderEngineVtk,
                              SceneGraph, AddContactMaterial)
from pydrake.geometry import ColorRenderCamera, RenderCameraCore, ClippingRange, DepthRange
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.fem import DeformableBodyConfig
from pydrake.multibody.plant import (AddMultibodyPlant, CoulombFriction, MultibodyPlant,
                                     MultibodyPlantConfig)
from pydrake.multibody.tree import PdControllerGains
from pydrake.systems.framework import DiagramBuilder
from pydrake.common.value import AbstractValue
from pydrake.common import Parallelism, RandomDistribution
from pydrake.systems.primitives import (ConstantValueSource, ConstantVectorSource, LinearSystem, PassThrough,
                                        RandomSource)
from pydrake.systems.sensors import CameraInfo, ImageRgba8U, RgbdSensor

from lapdrake import contract
from lapdrake.modeling.appendix import tube_mesh_file
from lapdrake.modeling.tet_mesh import boundary_faces
from lapdrake.modeling.rig import ArmHandles, add_arm_with_instrument
from lapdrake.systems.control.rcm_kinematics import solve_initial_configuration
from lapdrake.geometry import TrocarCoordinates, look_at
from lapdrake.stations.config import SimStation
from lapdrake.stations.rig import Rig
from lapdrake.stations.fr3_response import add_fr3_command_response
from lapdrake.systems.sim.command_interpolator import CommandInterpolator
from lapdrake.systems.sim.endoscope_capture import EndoscopeCapture, EndoscopeRenderer
from lapdrake.systems.sim.instrument_logger_model import InstrumentLoggerModel
from lapdrake.systems.sim.pedal_mirror import PedalMirror
from lapdrake.systems.sim.instrument_state_sensor import InstrumentStateSensor

_log = logging.getLogger(__name__)

SUPPORT_TOP_Z = 0.0
# Drake reads the appendix mesh from a file. One file per distinct mesh, named by its content, shared by
# every episode and process (a folder per build used to be left behind each time).
MESH_CACHE_DIR = Path(tempfile.gettempdir()) / "lapdrake_meshes"


@dataclasses.dataclass
class AppendixInstance:
    """The appendix as built for one episode (randomised pose and stiffness)."""

    X_WA: RigidTransform          # appendix frame: origin at the base centre, +x along the appendix
    radius_m: float
    length_m: float
    youngs_modulus_pa: float
    body_id: object = None
    geometry_id: object = None
    reference_vertices_W: np.ndarray = None   # (N, 3)
    surface_faces: np.ndarray = None          # (M, 3)
    tets: np.ndarray = None                   # (K, 4) vertex indices

    def point_on_axis(self, fraction: float) -> np.ndarray:
        return self.X_WA @ np.array([fraction * self.length_m, 0.0, 0.0])

    @property
    def axis_W(self) -> np.ndarray:
        return self.X_WA.rotation().col(0)


@dataclasses.dataclass
class SimStationHandles:
    plant: MultibodyPlant
    scene_graph: SceneGraph
    arms: dict                    # arm name -> ArmHandles
    trocars: dict                 # arm name -> p_WT
    appendix: AppendixInstance
    camera_pose: RigidTransform | None
    q0: dict = dataclasses.field(default_factory=dict)               # arm -> initial joint positions
    interpolators: dict = dataclasses.field(default_factory=dict)   # arm -> CommandInterpolator
    rig: Rig | None = None        # the rig as built: the scenario's, with this scene's trocars
    scene: object = None          # the scene_draw.SceneDraw it was built from


def fem_threads(requested: int = 0) -> int:
    """The FEM thread count a station uses: `requested`, or (0) Drake's Parallelism.Max(), which is the
    process's cores capped by DRAKE_NUM_THREADS (1 inside lapdrake's Ray tasks)."""
    return int(requested) if requested > 0 else Parallelism.Max().num_threads()


def set_fem_threads(plant: MultibodyPlant, requested: int = 0) -> int:
    """Runs the deformable model's FEM on `fem_threads(requested)` threads (off by default in Drake; only
    reachable through DeformableModel's internal `_set_parallelism` in pydrake 1.51) and logs the choice."""
    n = fem_threads(requested)
    plant.mutable_deformable_model()._set_parallelism(Parallelism(n))
    _log.info("SimStation: deformable FEM on %d thread(s)%s", n,
              "" if requested > 0 else f" (auto; DRAKE_NUM_THREADS={os.environ.get('DRAKE_NUM_THREADS', 'unset')})")
    return n


def appendix_of(config: SimStation, scene) -> AppendixInstance:
    """The appendix a scene draw (lapdrake.stations.scene_draw.SceneDraw) places."""
    a = config.appendix
    return AppendixInstance(X_WA=RigidTransform(RollPitchYaw(0, 0, scene.appendix_yaw_rad), np.asarray(scene.appendix_xyz, float)),
                            radius_m=a.radius_m, length_m=a.length_m, youngs_modulus_pa=float(scene.youngs_modulus_pa))


def _add_scene(plant: MultibodyPlant, trocars: dict):
    """Supporting tissue (rigid bed + cecum), abdominal wall with trocar ports (visual)."""
    world = plant.world_body()
    props = ProximityProperties()
    AddContactMaterial(dissipation=5.0, point_stiffness=2e4, friction=CoulombFriction(0.5, 0.5),
                       properties=props)
    bed = Box(0.16, 0.12, 0.02)
    X_bed = RigidTransform([0.0, 0.0, SUPPORT_TOP_Z - 0.01])
    plant.RegisterCollisionGeometry(world, X_bed, bed, "tissue_bed", props)
    plant.RegisterVisualGeometry(world, X_bed, bed, "tissue_bed", [0.55, 0.22, 0.22, 1.0])
    plant.RegisterVisualGeometry(world, RigidTransform([-0.045, 0.0, 0.008]), Box(0.04, 0.05, 0.016),
                                 "cecum", [0.85, 0.55, 0.5, 1.0])
    for arm, p_WT in trocars.items():
        plant.RegisterVisualGeometry(world, RigidTransform(p_WT), Cylinder(0.0045, 0.012),
                                     f"{arm}_trocar", [0.15, 0.35, 0.8, 1.0])
    z_wall = float(np.mean([p[2] for p in trocars.values()]))
    plant.RegisterVisualGeometry(world, RigidTransform([0.09, 0.02, z_wall]), Box(0.16, 0.22, 0.004),
                                 "abdominal_wall", [0.95, 0.8, 0.7, 0.15])


def _add_appendix(plant: MultibodyPlant, config: SimStation, appendix: AppendixInstance,
                  mesh_dir: Path) -> None:
    """The appendix as the plant's deformable body, its FEM on `config.fem_threads` (before Finalize:
    Drake allows it only then), its mesh from the VTK file in `mesh_dir`."""
    set_fem_threads(plant, config.fem_threads)
    a = config.appendix
    mesh = tube_mesh_file(mesh_dir, a.radius_m, a.length_m, a.rings, a.sectors, a.layers)
    vertices, tets = mesh.vertices, mesh.tets
    body = DeformableBodyConfig()
    body.set_youngs_modulus(appendix.youngs_modulus_pa)
    body.set_poissons_ratio(a.poissons_ratio)
    body.set_mass_density(a.mass_density_kg_m3)
    body.set_stiffness_damping_coefficient(a.stiffness_damping_s)
    instance = GeometryInstance(appendix.X_WA, Mesh(str(mesh.path)), "appendix")
    props = ProximityProperties()
    props.AddProperty("material", "coulomb_friction", CoulombFriction(1.0, 1.0))
    instance.set_proximity_properties(props)
    # Perception properties so the endoscope renders the deforming appendix (Meshcat draws it through
    # DeformableVisualizer: this wheel's MeshcatVisualizer does not draw deformables).
    perception = PerceptionProperties()
    perception.AddProperty("phong", "diffuse", Rgba(1.0, 0.78, 0.62, 1.0))
    perception.AddProperty("label", "id", RenderLabel(1))
    instance.set_perception_properties(perception)
    model = plant.mutable_deformable_model()
    appendix.body_id = model.RegisterDeformableBody(instance, body, a.resolution_hint_m)
    # The base is attached to the cecum: fix every vertex within 3 mm of the base plane.
    p_WQ = appendix.X_WA @ np.array([0.003, 0.0, 0.0])
    # Drake fixes the vertices V with n̂·(V − Q) < 0: the normal points away from the fixed side.
    model.SetWallBoundaryCondition(appendix.body_id, p_WQ, appendix.axis_W)
    appendix.geometry_id = model.GetGeometryId(appendix.body_id)
    appendix.reference_vertices_W = (appendix.X_WA @ vertices.T).T
    appendix.surface_faces = boundary_faces(tets)
    appendix.tets = np.asarray(tets, int)


def _camera_pose(cfg) -> RigidTransform:
    """Camera frame C: z along the view direction, y down in the image (Drake's RgbdSensor convention)."""
    p = np.array(cfg.xyz, float)
    return RigidTransform(RotationMatrix(look_at(p, cfg.target_xyz)), p)


def initial_trocar_coordinates(config: SimStation, rig: Rig, arm: str, target_W, start=None) -> TrocarCoordinates:
    """An arm's start about its trocar: roll, depression, depth (`start`, a scene_draw.ArmStart: the
    scene's draw; None: the configured ones), the heading at `target_W`."""
    cfg = getattr(config, arm)
    p_WT = rig.arms[arm].p_WT
    heading = float(np.arctan2(target_W[1] - p_WT[1], target_W[0] - p_WT[0]))
    if start is None:
        return TrocarCoordinates(cfg.initial_roll_rad, cfg.initial_depression_rad, heading, cfg.initial_depth_m)
    return TrocarCoordinates(start.roll_rad, start.depression_rad, heading, start.depth_m)


def start_configuration(config: SimStation, rig: Rig, target_W, starts: dict | None = None) -> dict:
    """arm -> the start joint positions (build-time IK): each instrument through its trocar at
    `starts[arm]` (a scene_draw.ArmStart; `starts` None: the configured start of `config`), pointing at
    `target_W`. Fails naming the arm if its trocar is unreachable."""
    kinematics = rig.kinematics
    q0 = {}
    for arm in rig.arms:
        start = initial_trocar_coordinates(config, rig, arm, target_W, None if starts is None else starts[arm])
        q0[arm] = solve_initial_configuration(kinematics[arm], start, np.array(getattr(config, arm).q_nominal), arm)
    return q0


def initial_configuration(config: SimStation, rig: Rig, scene, appendix: AppendixInstance) -> dict:
    """arm -> the start joint positions of a scene (`rig` carrying its trocars): each instrument through
    its trocar at the scene's start, pointing at the middle of the appendix (build-time IK)."""
    return start_configuration(config, rig, appendix.point_on_axis(0.5), scene.start)


def add_sim_station(builder: DiagramBuilder, config: SimStation, rig: Rig, seed: int,
                    mesh_dir: Path | None = None, random_episodes: bool = False, render_endoscope: bool = True,
                    plant_only: bool = False):
    """Adds the plant, scene graph, command interfaces, sensors; returns (ports dict, handles).

    The returned dict maps each station port name (contract names plus sim-only ones) to the
    InputPort/OutputPort inside `builder`, so a caller can export them or wire the control stack.
    `seed` draws the scene (scene_draw.draw_scene); the handles carry the draw (`scene`) and `rig` with
    its trocars, the rig the control stack must read. The arms start at build-time IK solutions through
    their trocars, pointing at the appendix (fails naming the arm if a trocar is unreachable).

    random_episodes: the loggers' noise comes from the Context: an `episode_seed` RandomSource (exported
    as a sim-only output, for the scripted surgeon) that `Diagram.SetRandomContext` reseeds, so one
    built diagram runs many seeded episodes. An episode whose seed output reads s makes the logger noise
    of a station built with seed s. The scene (lapdrake.stations.scene_draw: the appendix's pose,
    stiffness and mesh, the trocars, the start) stays the build's: Drake fixes a deformable body's
    reference mesh and material when it is registered, and the trocars are the plant's geometry.

    render_endoscope: False delivers the endoscope's frame stream (same rate, stamps and frame indices)
    with black pixels and no renderer, for diagrams in which nothing looks at them
    (builder.endoscope_pixels_needed).

    plant_only: only the plant, the scene graph and the C++ command path into it (the command ramp, the
    FR3 response when latency-faithful, the jaw sampling): no sensor, logger, pedal or camera, so no
    Python system. The returned ports are the position and jaw command inputs and the sim-only outputs;
    `benchmarks/bench_plant_floor.py` measures the plant's own speed with it.
    """
    from lapdrake.stations.scene_draw import draw_scene

    # Where everything is: the scene's draw, the appendix it places, the arms' start through the trocars.
    scene = draw_scene(config, rig, seed)
    rig = scene.rig(rig)  # the scene's trocars: the ports drawn, the IK's centres, the control stack's rig
    appendix = appendix_of(config, scene)
    q0 = initial_configuration(config, rig, scene, appendix)
    # The plant that puts it there.
    mesh_dir = Path(mesh_dir) if mesh_dir else MESH_CACHE_DIR
    plant, scene_graph = AddMultibodyPlant(
        MultibodyPlantConfig(time_step=config.time_step_s,
                             discrete_contact_approximation=config.contact_approximation), builder)
    trocars = rig.trocars
    arms: dict[str, ArmHandles] = {}
    for arm, a in rig.arms.items():
        arms[arm] = add_arm_with_instrument(plant, arm, a.X_WB, a.instrument)
        plant.set_gravity_enabled(arms[arm].arm, False)
        plant.set_gravity_enabled(arms[arm].instrument, False)
    _add_scene(plant, trocars)
    if config.appendix.enabled:
        _add_appendix(plant, config, appendix, mesh_dir)
    plant.Finalize()
    set_initial_arm_positions(plant, arms, q0)

    ports = {}
    episode_seed = None
    if random_episodes:
        episode_seed = builder.AddNamedSystem("episode_seed", RandomSource(RandomDistribution.kUniform, 1, 1e9))
        ports["episode_seed"] = episode_seed.get_output_port()
    for arm, h in arms.items():
        for index in plant.GetJointActuatorIndices(h.arm):
            actuator = plant.get_joint_actuator(index)
            k = int(actuator.joint().name()[-1]) - 1
            actuator.set_controller_gains(PdControllerGains(p=config.arm_kp[k], d=config.arm_kd[k]))
        jaw_kp = getattr(config, arm).jaw_kp or config.jaw_kp
        for index in plant.GetJointActuatorIndices(h.instrument):
            plant.get_joint_actuator(index).set_controller_gains(PdControllerGains(p=jaw_kp, d=config.jaw_kd))
        # Position command -> desired state by a first-order hold at the command period (driver-style).
        interpolator = builder.AddNamedSystem(
            f"{arm}_command_interpolator",
            CommandInterpolator(contract.NUM_JOINTS, config.command_period_s, initial_position=q0[arm],
                                plant_step_s=config.time_step_s))
        builder.Connect(interpolator.get_output_port(), plant.get_desired_state_input_port(h.arm))
        ports[contract.position_command_port(arm)] = interpolator.get_input_port()
        if config.latency_faithful.enabled and config.latency_faithful.arm_response:
            # The FR3's measured command response in front (85 + 205 ms).
            lf = config.latency_faithful
            command, response = add_fr3_command_response(builder, f"{arm}_fr3_response", q0[arm],
                                                          lf.arm_delay_ms / 1e3, lf.arm_lag_ms / 1e3)
            builder.Connect(response, interpolator.get_input_port())
            ports[contract.position_command_port(arm)] = command
        # Jaw aperture -> both jaw joints at the half opening, zero velocity, sampled at the command
        # period as the jaw actuator's driver samples it (and so the jaw command's producer is not
        # evaluated at every plant step): x[n+1] = u[n], desired state = C x, starting open.
        h_max = h.geometry.max_half_opening_m
        jaw = builder.AddNamedSystem(f"{arm}_jaw_actuation", LinearSystem(
            np.zeros((1, 1)), np.ones((1, 1)), np.array([[h_max], [h_max], [0.0], [0.0]]), np.zeros((4, 1)),
            config.command_period_s))
        jaw.configure_default_state([1.0])
        builder.Connect(jaw.get_output_port(), plant.get_desired_state_input_port(h.instrument))
        ports[contract.jaw_command_port(arm)] = jaw.get_input_port()
        ports[contract.robot_state_port(arm)] = plant.get_state_output_port(h.arm)
        if plant_only:
            continue
        X_BE = h.tip_frame.GetFixedPoseInBodyFrame()
        sensor = builder.AddNamedSystem(
            f"{arm}_instrument_state_sensor",
            InstrumentStateSensor(h.tip_frame.body().index(), X_BE, trocars[arm], h_max))
        builder.Connect(plant.get_body_poses_output_port(), sensor.get_input_port(0))
        builder.Connect(plant.get_state_output_port(h.instrument), sensor.get_input_port(1))
        ports[contract.instrument_state_port(arm)] = sensor.get_output_port()
        # The instrument-state logger on the shaft: its firmware, link and host stamps (docs/design.md §3).
        stream = int(arm == "right")
        logger = builder.AddNamedSystem(f"{arm}_instrument_logger", InstrumentLoggerModel(
            rig.logger_generation, seed=seed * 2 + stream, update_period_s=config.logger_update_period_s,
            seed_stream=stream if random_episodes else None))
        if episode_seed is not None:
            builder.Connect(episode_seed.get_output_port(), logger.GetInputPort("episode_seed"))
        builder.Connect(sensor.get_output_port(), logger.GetInputPort("instrument_state"))
        ports[contract.logger_port(arm)] = logger.GetOutputPort("logger")
        ports[f"{arm}_interpolator"] = interpolator
        ports[f"{arm}_instrument_sensor"] = sensor

    if plant_only:
        ports["body_poses"] = plant.get_body_poses_output_port()
        ports["deformable_configuration"] = plant.get_deformable_body_configuration_output_port()
        return ports, SimStationHandles(plant=plant, scene_graph=scene_graph, arms=arms, trocars=trocars,
                                        appendix=appendix, camera_pose=None, q0=q0)
    energy = builder.AddNamedSystem("energy_passthrough", PassThrough(1))
    ports[contract.ENERGY_COMMAND] = energy.get_input_port()
    ports["energy_state"] = energy.get_output_port()
    pedal = builder.AddNamedSystem("pedal", PedalMirror())
    builder.Connect(energy.get_output_port(), pedal.get_input_port())
    ports[contract.PEDAL] = pedal.get_output_port()
    for name, value in ((contract.ARMED, config.operator.armed),
                        (contract.OPERATOR_ENABLE, config.operator.operator_enable)):
        switch = builder.AddNamedSystem(name, ConstantVectorSource([1.0 if value else 0.0]))
        ports[name] = switch.get_output_port()
    ports["body_poses"] = plant.get_body_poses_output_port()
    ports["deformable_configuration"] = plant.get_deformable_body_configuration_output_port()
    ports["query_object"] = scene_graph.get_query_output_port()

    camera_pose = None
    if config.camera.enabled and render_endoscope:
        cam = config.camera
        scene_graph.AddRenderer("vtk", MakeRenderEngineVtk(RenderEngineVtkParams()))
        core = RenderCameraCore("vtk", CameraInfo(cam.width, cam.height, cam.fov_y_rad),
                                ClippingRange(0.005, 2.0), RigidTransform())
        camera_pose = _camera_pose(cam)
        if cam.render_on_read:
            # Each frame keeps the plant's geometry at its capture and is rendered when first read
            # (EndoscopeCapture, FrameRenderedOnRead): the same camera, pose and engine as the sensor.
            renderer = EndoscopeRenderer(scene_graph, plant.get_source_id(), ColorRenderCamera(core, False),
                                         scene_graph.world_frame_id(), camera_pose)
            capture = builder.AddNamedSystem("endoscope_capture", EndoscopeCapture(
                cam.rate_hz, cam.capture_latency_ms / 1000.0, renderer=renderer))
            builder.Connect(plant.get_geometry_pose_output_port(), capture.GetInputPort("geometry_pose"))
            builder.Connect(plant.get_deformable_body_configuration_output_port(),
                            capture.GetInputPort("deformable_configuration"))
        else:
            sensor = builder.AddNamedSystem("endoscope", RgbdSensor(
                scene_graph.world_frame_id(), camera_pose, ColorRenderCamera(core, False),
                _depth_camera(core)))
            builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
            capture = builder.AddNamedSystem(
                "endoscope_capture", EndoscopeCapture(cam.rate_hz, cam.capture_latency_ms / 1000.0))
            builder.Connect(sensor.color_image_output_port(), capture.get_input_port())
    else:
        # The contract holds without a camera (or without a consumer of its pixels): black frames,
        # stamped at the camera's rate and latency.
        cam = config.camera
        black = builder.AddNamedSystem("endoscope_off", ConstantValueSource(
            AbstractValue.Make(ImageRgba8U(cam.width, cam.height))))
        capture = builder.AddNamedSystem(
            "endoscope_capture", EndoscopeCapture(cam.rate_hz, cam.capture_latency_ms / 1000.0))
        builder.Connect(black.get_output_port(), capture.get_input_port())
    ports[contract.ENDOSCOPE_IMAGE] = capture.get_output_port()

    handles = SimStationHandles(plant=plant, scene_graph=scene_graph, arms=arms, trocars=trocars,
                                appendix=appendix, camera_pose=camera_pose, q0=q0, rig=rig, scene=scene)
    return ports, handles


def _depth_camera(core):
    from pydrake.geometry import DepthRenderCamera
    return DepthRenderCamera(core, DepthRange(0.01, 1.9))


def set_initial_arm_positions(plant: MultibodyPlant, arms: dict, q0: dict, open_jaws: bool = True):
    """Sets the plant's default arm positions (and open jaws) before a context is created."""
    for arm, h in arms.items():
        plant.SetDefaultPositions(h.arm, np.asarray(q0[arm], float))
        if open_jaws:
            half = h.geometry.max_half_opening_m
            plant.SetDefaultPositions(h.instrument, [half, half])


def make_sim_station(config: SimStation, rig: Rig, seed: int, mesh_dir: Path | None = None,
                     random_episodes: bool = False, render_endoscope: bool = True):
    """The SimStation as one Diagram exporting the contract ports (and the sim-only ones) by name.

    Returns (station_diagram, handles). The contract ports are identical to ReplayStation's and
    HardwareStation's; sim-only outputs are `body_poses`, `deformable_configuration`, `query_object`,
    `{arm}_instrument_state` and `energy_state` (contract.SIM_ONLY_OUTPUTS).
    """
    builder = DiagramBuilder()
    ports, handles = add_sim_station(builder, config, rig, seed, mesh_dir, random_episodes, render_endoscope)
    for name, port in ports.items():
        if name.endswith(("_interpolator", "_instrument_sensor")):
            continue
        if _is_input(port):
            builder.ExportInput(port, name)
        else:
            builder.ExportOutput(port, name)
    station = builder.Build()
    station.set_name("sim_station")
    handles.interpolators = {arm: ports[f"{arm}_interpolator"] for arm in contract.ARMS}
    return station, handles


def _is_input(port) -> bool:
    from pydrake.systems.framework import InputPort
    return isinstance(port, InputPort)
