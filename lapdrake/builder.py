"""One builder turns a scenario into a diagram: station underneath, the control stack on top.

The control half (RCM differential IK per arm, safety governor per arm, energy interlock, and either
the scripted surgeon or the learned policy through its chunk executor) is wired the same way whatever
the station; the station supplies the contract ports of lapdrake.contract.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Rgba, Role
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource, MatrixGain

from lapdrake import contract
from lapdrake.contract import ARMS
from lapdrake.control.rcm_kinematics import RcmKinematics, solve_initial_configuration
from lapdrake.geometry import trocar_from_tip_position, TrocarCoordinates
from lapdrake.scenario import Scenario, ScenarioError
from lapdrake.stations.sim_station import SUPPORT_TOP_Z, board_id, make_sim_station, set_initial_arm_positions, _base_pose
from lapdrake.surgeon_plan import plan_appendectomy
from lapdrake.systems.energy_interlock import EnergyInterlock
from lapdrake.systems.rcm_differential_ik import RcmDifferentialIK
from lapdrake.systems.safety_governor import SafetyGovernor
from lapdrake.systems.scripted_surgeon import ScriptedSurgeon
from lapdrake.systems.stage_monitor import STAGES, ArmGeometry, StageMonitor, StageMonitorParams


@dataclasses.dataclass
class BuiltDiagram:
    diagram: object
    station: object               # SimStationHandles
    systems: dict                 # name -> system inside the diagram
    kinematics: dict              # arm -> RcmKinematics
    q0: dict                      # arm -> initial joint positions
    surgeon_plan: object = None

    def initialize_context(self, context):
        """Initial command states that match the initial configuration (no start-up transient)."""
        for arm in ARMS:
            ik = self.systems[f"{arm}_rcm_ik"]
            ik.set_initial_command(ik.GetMyMutableContextFromRoot(context), self.q0[arm])
            interp = self.systems[f"{arm}_command_interpolator"]
            interp.set_initial_position(interp.GetMyMutableContextFromRoot(context), self.q0[arm])


def initial_trocar_coordinates(scenario: Scenario, arm: str, target) -> TrocarCoordinates:
    cfg = getattr(scenario.station, arm)
    p_WT = np.array(cfg.trocar_xyz, float)
    heading = float(np.arctan2(target[1] - p_WT[1], target[0] - p_WT[0]))
    return TrocarCoordinates(cfg.initial_roll_rad, cfg.initial_depression_rad, heading, cfg.initial_depth_m)


def build_diagram(scenario: Scenario, meshcat: Meshcat | None = None, seed: int | None = None,
                  record_path: str | None = None) -> BuiltDiagram:
    seed = scenario.seed if seed is None else seed
    rng = np.random.default_rng(seed + 7919)
    builder = DiagramBuilder()
    station_system, station = make_sim_station(scenario.station, seed)
    builder.AddSystem(station_system)
    ports = {station_system.get_output_port(i).get_name(): station_system.get_output_port(i)
             for i in range(station_system.num_output_ports())}
    ports.update({station_system.get_input_port(i).get_name(): station_system.get_input_port(i)
                  for i in range(station_system.num_input_ports())})
    plant = station.plant
    systems = {"station": station_system}
    control = scenario.control

    # Build-time IK: initial configuration through each trocar (fails naming the arm if unreachable).
    kinematics, q0, start = {}, {}, {}
    site = station.appendix.point_on_axis(0.5)
    for arm in ARMS:
        cfg = getattr(scenario.station, arm)
        kin = RcmKinematics.build(arm, _base_pose(cfg), cfg.instrument, station.trocars[arm])
        coords = initial_trocar_coordinates(scenario, arm, site)
        q0[arm] = solve_initial_configuration(kin, coords, np.array(cfg.q_nominal), arm)
        kinematics[arm] = kin
        X = kin.tip_pose(q0[arm])
        start[arm] = (X.translation(), coords.roll)
    set_initial_arm_positions(plant, station.arms, q0)

    ik_params, gov_params = control.rcm_ik, control.governor
    one = builder.AddNamedSystem("engage", ConstantVectorSource([1.0]))
    fresh = builder.AddNamedSystem("input_age", ConstantVectorSource([0.0]))
    inhibit_sum = builder.AddNamedSystem("energy_inhibit_any", Adder(2, 1))
    for i, arm in enumerate(ARMS):
        ik = builder.AddNamedSystem(f"{arm}_rcm_ik", RcmDifferentialIK(kinematics[arm], ik_params))
        kin = kinematics[arm]
        gov = builder.AddNamedSystem(f"{arm}_safety_governor", SafetyGovernor(
            gov_params, kin.q_min, kin.q_max, conditioning=kin.inverse_condition))
        builder.Connect(ports[contract.robot_state_port(arm)], ik.GetInputPort("robot_state"))
        builder.Connect(ports[contract.robot_state_port(arm)], gov.GetInputPort("robot_state"))
        builder.Connect(ik.GetOutputPort("position_command"), gov.GetInputPort("position_command_in"))
        builder.Connect(ik.GetOutputPort("rcm_error"), gov.GetInputPort("rcm_error"))
        builder.Connect(one.get_output_port(), gov.GetInputPort("engage"))
        if control.driver == "scripted":
            builder.Connect(fresh.get_output_port(), gov.GetInputPort("input_age_s"))
        builder.Connect(gov.GetOutputPort("position_command"), ports[contract.position_command_port(arm)])
        builder.Connect(gov.GetOutputPort("energy_inhibit"), inhibit_sum.get_input_port(i))
        systems[f"{arm}_rcm_ik"] = ik
        systems[f"{arm}_safety_governor"] = gov
        systems[f"{arm}_command_interpolator"] = station.interpolators[arm]

    ic = control.operator
    interlock = builder.AddNamedSystem("energy_interlock", EnergyInterlock(control.interlock))
    jaw_select = builder.AddNamedSystem("cutting_jaw_aperture", MatrixGain(np.array([[0, 0, 0, 0, 1.0]])))
    builder.Connect(ports["right_instrument_state"], jaw_select.get_input_port())
    builder.Connect(jaw_select.get_output_port(), interlock.GetInputPort("cutting_jaw_aperture"))
    armed = builder.AddNamedSystem("armed", ConstantVectorSource([1.0 if ic.armed else 0.0]))
    operator = builder.AddNamedSystem("operator_enable", ConstantVectorSource([1.0 if ic.operator_enable else 0.0]))
    builder.Connect(armed.get_output_port(), interlock.GetInputPort("armed"))
    builder.Connect(operator.get_output_port(), interlock.GetInputPort("operator_enable"))
    builder.Connect(inhibit_sum.get_output_port(), interlock.GetInputPort("stale"))
    builder.Connect(interlock.GetOutputPort("energy_command"), ports[contract.ENERGY_COMMAND])
    systems["energy_interlock"] = interlock

    plan = None
    if control.driver == "scripted":
        plan = plan_appendectomy(station.appendix, station.trocars, start, control.surgeon,
                                 scenario.duration_s, rng,
                                 {arm: station.arms[arm].geometry.jaw_length_m / 2 for arm in ARMS},
                                 bed_z=SUPPORT_TOP_Z)
        driver = builder.AddNamedSystem("scripted_surgeon", ScriptedSurgeon(plan))
        for arm in ARMS:
            builder.Connect(driver.GetOutputPort(f"{arm}_trocar_target"),
                            systems[f"{arm}_rcm_ik"].GetInputPort("trocar_target"))
            builder.Connect(driver.GetOutputPort(f"{arm}_jaw_command"), ports[contract.jaw_command_port(arm)])
        builder.Connect(driver.GetOutputPort("energy_request"), interlock.GetInputPort("energy_request"))
        systems["driver"] = driver
        energy_request_port = driver.GetOutputPort("energy_request")
        jaw_command_ports = {arm: driver.GetOutputPort(f"{arm}_jaw_command") for arm in ARMS}
        phase_port = driver.GetOutputPort("phase")
    else:
        policy = _add_policy_driver(builder, scenario, station, ports, systems, interlock)
        energy_request_port = policy["energy_request"]
        jaw_command_ports = policy["jaw_commands"]
        phase_port = policy["phase"]
        builder.Connect(policy["input_age"], systems["left_safety_governor"].GetInputPort("input_age_s"))
        builder.Connect(policy["input_age"], systems["right_safety_governor"].GetInputPort("input_age_s"))

    # Evaluation: the simulator protocol's stages.
    arm_geometry = {}
    for arm in ARMS:
        h = station.arms[arm]
        g = h.geometry
        arm_geometry[arm] = ArmGeometry(
            tip_body_index=int(h.tip_frame.body().index()), X_BE=h.tip_frame.GetFixedPoseInBodyFrame(),
            p_WT=station.trocars[arm], max_half_opening_m=g.max_half_opening_m,
            jaw_thickness_m=g.jaw_thickness_m, jaw_width_m=g.jaw_width_m, jaw_length_m=g.jaw_length_m)
    ref = plant.deformable_model().GetReferencePositions(station.appendix.body_id).reshape(-1, 3)
    fraction = (ref - station.appendix.X_WA.translation()) @ station.appendix.axis_W / station.appendix.length_m
    cut_fraction = control.surgeon.cut_fraction
    cut_site = np.flatnonzero(np.abs(fraction - cut_fraction) <= np.abs(fraction - cut_fraction).min() + 1e-9)
    monitor = builder.AddNamedSystem("stage_monitor", StageMonitor(
        StageMonitorParams(trocar_violation_m=control.trocar_violation_m), arm_geometry,
        station.appendix.geometry_id, ref, cut_site, tets=station.appendix.tets))
    builder.Connect(ports["body_poses"], monitor.GetInputPort("body_poses"))
    builder.Connect(ports["deformable_configuration"], monitor.GetInputPort("deformable_configuration"))
    for arm in ARMS:
        builder.Connect(ports[f"{arm}_instrument_state"], monitor.GetInputPort(f"{arm}_instrument_state"))
    builder.Connect(ports["energy_state"], monitor.GetInputPort("energy_state"))
    systems["stage_monitor"] = monitor
    if "phase_source" in systems:
        builder.Connect(monitor.GetOutputPort("oracle_phase"), systems["phase_source"].GetInputPort("oracle_phase"))

    if meshcat is not None:
        _add_visualization(builder, meshcat, station, ports, systems, phase_port, interlock)

    if record_path:
        _add_recorder(builder, record_path, ports, systems, interlock, energy_request_port, jaw_command_ports,
                      _recording_metadata(scenario, station, plan, seed), scenario.station.camera.rate_hz)

    diagram = builder.Build()
    diagram.set_name("lapdrake_sim")
    return BuiltDiagram(diagram=diagram, station=station, systems=systems, kinematics=kinematics, q0=q0,
                        surgeon_plan=plan)


def _add_visualization(builder, meshcat, station, ports, systems, phase_port, interlock):
    from lapdrake.systems.deformable_visualizer import DeformableVisualizer
    from lapdrake.systems.status_display import StatusDisplay
    # Look at the operative field from behind the arms, as the surgeon at the console would.
    meshcat.SetCameraPose([0.17, -0.16, 0.13], [0.0, 0.0, 0.01])
    MeshcatVisualizer.AddToBuilder(builder, ports["query_object"], meshcat,
                                   MeshcatVisualizerParams(role=Role.kIllustration, prefix="scene"))
    deformable = builder.AddNamedSystem("deformable_visualizer", DeformableVisualizer(
        meshcat, station.plant, station.appendix.body_id, faces=station.appendix.surface_faces,
        prefix="scene/appendix", rgba=Rgba(1.0, 0.72, 0.58, 1.0)))
    builder.Connect(ports["deformable_configuration"], deformable.get_input_port())
    status = builder.AddNamedSystem("status_display", StatusDisplay(meshcat, stage_names=STAGES))
    builder.Connect(phase_port, status.GetInputPort("phase"))
    builder.Connect(interlock.GetOutputPort("energy_command"), status.GetInputPort(contract.ENERGY_COMMAND))
    builder.Connect(systems["stage_monitor"].GetOutputPort("stages"), status.GetInputPort("stages"))
    builder.Connect(systems["right_rcm_ik"].GetOutputPort("tip_pose"), status.GetInputPort("cutting_tip_pose"))
    systems["deformable_visualizer"] = deformable
    systems["status_display"] = status


def _recording_metadata(scenario, station, plan, seed) -> dict:
    """The `lapdrake.episode` record that makes a recording replayable (lapdrake.corpus.mcap_episode)."""
    from lapdrake.corpus.mcap_episode import episode_metadata
    from lapdrake.logger.params import load_logger_params
    generation = scenario.station.logger_generation
    return episode_metadata({
        "name": f"sim_seed{seed}", "generation": generation,
        "shaft_length_m": {arm: float(station.arms[arm].geometry.board_to_tip_m) for arm in ARMS},
        "imu_mount_roll_rad": float(load_logger_params(generation=generation).imu.mount_roll_rad),
        "board_ids": {arm: board_id(arm) for arm in ARMS},
        "phase_boundaries_s": None if plan is None else [float(b) for b in plan.phase_boundaries_s]})


def _add_recorder(builder, record_path, ports, systems, interlock, energy_request_port, jaw_command_ports,
                  metadata, camera_rate_hz):
    from lapdrake.systems.mcap_recorder import McapRecorder, tip_pose_port
    # Twice the camera rate, so that every frame is recorded once even where delivery jitters.
    recorder = builder.AddNamedSystem("mcap_recorder", McapRecorder(
        record_path, stage_names=STAGES, image_period_s=0.5 / camera_rate_hz, episode_metadata=metadata))
    for arm in ARMS:
        builder.Connect(ports[contract.robot_state_port(arm)],
                        recorder.GetInputPort(contract.robot_state_port(arm)))
        builder.Connect(systems[f"{arm}_rcm_ik"].GetOutputPort("tip_pose"), recorder.GetInputPort(tip_pose_port(arm)))
        builder.Connect(systems[f"{arm}_safety_governor"].GetOutputPort("position_command"),
                        recorder.GetInputPort(contract.position_command_port(arm)))
        if f"{arm}_logger" in ports:
            builder.Connect(ports[contract.logger_port(arm)], recorder.GetInputPort(contract.logger_port(arm)))
    builder.Connect(interlock.GetOutputPort("energy_command"), recorder.GetInputPort(contract.ENERGY_COMMAND))
    builder.Connect(interlock.GetOutputPort("decision"), recorder.GetInputPort("energy_decision"))
    builder.Connect(energy_request_port, recorder.GetInputPort("energy_request"))
    for arm in ARMS:
        builder.Connect(jaw_command_ports[arm], recorder.GetInputPort(contract.jaw_command_port(arm)))
    builder.Connect(systems["stage_monitor"].GetOutputPort("stages"), recorder.GetInputPort("stages"))
    if contract.ENDOSCOPE_IMAGE in ports:
        builder.Connect(ports[contract.ENDOSCOPE_IMAGE], recorder.GetInputPort(contract.ENDOSCOPE_IMAGE))
    if contract.PEDAL in ports:
        builder.Connect(ports[contract.PEDAL], recorder.GetInputPort(contract.PEDAL))
    systems["mcap_recorder"] = recorder


def _add_policy_driver(builder, scenario, station, ports, systems, interlock) -> dict:
    """LatencyCompensator → PolicySystem → ChunkExecutor, the same path on every station (DESIGN §1)."""
    from lapdrake.latency import default_latency_table, load_latency_table
    from lapdrake.systems.chunk_executor import ChunkExecutor, tip_pose_port
    from lapdrake.systems.latency_compensator import LatencyCompensator, LatencyCompensatorParams
    from lapdrake.systems.phase_source import PhaseSource
    from lapdrake.systems.policy_system import PolicySystem

    control = scenario.control
    if control.policy_num_threads > 0:
        import torch
        torch.set_num_threads(control.policy_num_threads)
    generation = scenario.station.logger_generation
    table = load_latency_table(control.latency_table) if control.latency_table else default_latency_table(generation)
    shaft = tuple(station.arms[arm].geometry.board_to_tip_m for arm in ARMS)
    compensator = builder.AddNamedSystem("latency_compensator", LatencyCompensator(
        table, LatencyCompensatorParams(shaft_length_m=shaft,
                                        imu_mount_roll_rad=np.pi if generation == "exvivo" else 0.0)))
    builder.Connect(ports[contract.ENDOSCOPE_IMAGE], compensator.GetInputPort(contract.ENDOSCOPE_IMAGE))
    for arm in ARMS:
        builder.Connect(ports[contract.logger_port(arm)], compensator.GetInputPort(contract.logger_port(arm)))
    phase = builder.AddNamedSystem("phase_source", PhaseSource(control.phase_source))
    systems["phase_source"] = phase
    policy = builder.AddNamedSystem("policy", PolicySystem(
        control.policy_checkpoint, period_s=control.policy_period_s, synchronous=control.policy_synchronous,
        seed=scenario.seed))
    builder.Connect(compensator.GetOutputPort("observation"), policy.GetInputPort("observation"))
    builder.Connect(ports[contract.ENDOSCOPE_IMAGE], policy.GetInputPort(contract.ENDOSCOPE_IMAGE))
    builder.Connect(phase.GetOutputPort("phase"), policy.GetInputPort("phase"))
    if control.phase_source == "tcn":
        from lapdrake.systems.phase_predictor import PhasePredictorSystem
        if not control.phase_checkpoint:
            raise ScenarioError("control.phase_checkpoint: phase_source 'tcn' needs a phase predictor "
                                "checkpoint (lapdrake train-phase)")
        predictor = builder.AddNamedSystem("phase_predictor", PhasePredictorSystem(control.phase_checkpoint))
        builder.Connect(ports[contract.ENDOSCOPE_IMAGE], predictor.GetInputPort(contract.ENDOSCOPE_IMAGE))
        builder.Connect(predictor.GetOutputPort("predicted_phase"), phase.GetInputPort("predicted_phase"))
        systems["phase_predictor"] = predictor
    executor = builder.AddNamedSystem("chunk_executor", ChunkExecutor(control.executor, station.trocars))
    builder.Connect(policy.GetOutputPort("action_chunk"), executor.GetInputPort("action_chunk"))
    jaw_commands = {}
    for arm in ARMS:
        ik = systems[f"{arm}_rcm_ik"]
        builder.Connect(ik.GetOutputPort("tip_pose"), executor.GetInputPort(tip_pose_port(arm)))
        builder.Connect(executor.GetOutputPort(f"{arm}_trocar_target"), ik.GetInputPort("trocar_target"))
        builder.Connect(executor.GetOutputPort(f"{arm}_jaw_command"), ports[contract.jaw_command_port(arm)])
        jaw_commands[arm] = executor.GetOutputPort(f"{arm}_jaw_command")
    builder.Connect(executor.GetOutputPort("energy_request"), interlock.GetInputPort("energy_request"))
    systems.update(latency_compensator=compensator, policy=policy, chunk_executor=executor, driver=policy)
    return {"energy_request": executor.GetOutputPort("energy_request"), "jaw_commands": jaw_commands,
            "phase": phase.GetOutputPort("phase"),
            "input_age": compensator.GetOutputPort("newest_sample_age_s")}
