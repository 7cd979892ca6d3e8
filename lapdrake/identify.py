"""Latency identification as an experiment (paper Sec. III-B, Fig. 3(a)): the library behind `lapdrake identify`.

The logger models and the fit live in lapdrake.logger (a sensor-model package); the experiment that
drives a robot to produce ground truth is built here, above the systems it wires together.

FR3-in-the-loop ground truth:

One FR3 holding the grasper through its trocar (the left arm of `diagrams/sim.yaml`; rigid plant only, no
tissue) tracks the swept-sine protocol in trocar coordinates through `RcmDifferentialIK` (200 Hz) and the
driver-style `CommandInterpolator` into the plant's implicit PD at 1 kHz. The ground truth is what the
arm actually did: the tip pose from the 1 kHz joint state, turned into trocar coordinates by
`InstrumentStateSensor` and published at 200 Hz. The logger is then simulated on that same motion (it
rides on the instrument), so the arm's own tracking lag never enters the identified latencies.
"""

import dataclasses
from pathlib import Path

import numpy as np

from lapdrake.logger.protocol import TRUTH_RATE_HZ, SweepProtocol, commanded_motion, protocol_duration_s

ARM = "left"
_TIME_STEP_S = 1e-3  # the plant step: tip pose from the 1 kHz joint state


FR3_LEAD_IN_S = 0.2


def fr3_protocol_timing(protocol: SweepProtocol = SweepProtocol()) -> SweepProtocol:
    """The protocol with the timing the FR3 run uses (its segments are where identification looks)."""
    return dataclasses.replace(protocol, lead_in_s=min(protocol.lead_in_s, FR3_LEAD_IN_S))


def _left_arm_config():
    """The left arm of the default scenario: its rig entry and its SimStation start."""
    from lapdrake.scenario import load_scenario
    scenario = load_scenario()
    return scenario.rig.left, scenario.station.left


def fr3_swept_sine_ground_truth(generation: str, seed: int, protocol: SweepProtocol = SweepProtocol(),
                                progress: bool = False, duration_s: float | None = None):
    """(t, trocar coords (N, 4), jaw (N,)) of a simulated FR3 following the protocol, at 200 Hz."""
    del generation
    from pydrake.math import RigidTransform, RollPitchYaw
    from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
    from pydrake.multibody.tree import PdControllerGains
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import MatrixGain, TrajectorySource, VectorLogSink
    from pydrake.trajectories import PiecewisePolynomial
    from tqdm import tqdm

    from lapdrake.control.rcm_kinematics import RcmKinematics, solve_initial_configuration
    from lapdrake.geometry import TrocarCoordinates
    from lapdrake.modeling.rig import add_arm_with_instrument
    from lapdrake.stations.config import SimStation
    from lapdrake.systems.command_interpolator import CommandInterpolator
    from lapdrake.systems.instrument_state_sensor import InstrumentStateSensor
    from lapdrake.systems.rcm_differential_ik import RcmDifferentialIK, RcmIkParams

    cfg, start = _left_arm_config()
    station = SimStation()
    p_WT = np.array(cfg.trocar_xyz, float)
    X_WB = RigidTransform(RollPitchYaw(0, 0, cfg.base_yaw_rad), np.array(cfg.base_xyz, float))
    # Heading toward the appendix (the world origin), as the station sets it.
    heading0 = float(np.arctan2(-p_WT[1], -p_WT[0]))
    nominal = (0.0, start.initial_depression_rad, heading0, start.initial_depth_m, 0.5)
    # The sweep starts after 0.2 s: an arm left at rest for ~0.6 s from the start made SAP fail to
    # converge (pydrake 1.51.1, no contact involved); moving early avoids that.
    protocol = dataclasses.replace(fr3_protocol_timing(protocol), nominal=nominal)

    duration = protocol_duration_s(protocol) if duration_s is None else duration_s
    t_cmd = np.arange(0.0, duration + 0.01, 0.005)
    x_cmd = commanded_motion(protocol, seed, t_cmd)

    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=_TIME_STEP_S, discrete_contact_approximation="sap"),
                                 builder)
    h = add_arm_with_instrument(plant, ARM, X_WB, cfg.instrument)
    plant.set_gravity_enabled(h.arm, False)
    plant.set_gravity_enabled(h.instrument, False)
    plant.Finalize()
    for index in plant.GetJointActuatorIndices(h.arm):
        actuator = plant.get_joint_actuator(index)
        k = int(actuator.joint().name()[-1]) - 1
        actuator.set_controller_gains(PdControllerGains(p=station.arm_kp[k], d=station.arm_kd[k]))
    for index in plant.GetJointActuatorIndices(h.instrument):
        plant.get_joint_actuator(index).set_controller_gains(PdControllerGains(p=station.jaw_kp,
                                                                               d=station.jaw_kd))
    kin = RcmKinematics.build(ARM, X_WB, cfg.instrument, p_WT)
    q0 = solve_initial_configuration(kin, TrocarCoordinates(*x_cmd[0, :4]), start.q_nominal, ARM)
    plant.SetDefaultPositions(h.arm, q0)
    half = h.geometry.max_half_opening_m
    plant.SetDefaultPositions(h.instrument, [half * x_cmd[0, 4]] * 2)

    ik = builder.AddSystem(RcmDifferentialIK(kin, RcmIkParams(period_s=0.005, q_nominal=list(q0))))
    target = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(t_cmd, x_cmd[:, :4].T)))
    jaw_cmd = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(t_cmd, x_cmd[:, 4:].T)))
    interpolator = builder.AddSystem(CommandInterpolator(7, 0.005))
    jaw = builder.AddSystem(MatrixGain(np.array([[half], [half], [0.0], [0.0]])))
    sensor = builder.AddSystem(InstrumentStateSensor(h.tip_frame.body().index(),
                                                     h.tip_frame.GetFixedPoseInBodyFrame(), p_WT, half))
    log = builder.AddSystem(VectorLogSink(5, publish_period=1.0 / TRUTH_RATE_HZ))
    builder.Connect(target.get_output_port(), ik.GetInputPort("trocar_target"))
    builder.Connect(plant.get_state_output_port(h.arm), ik.GetInputPort("robot_state"))
    builder.Connect(ik.GetOutputPort("position_command"), interpolator.get_input_port())
    builder.Connect(interpolator.get_output_port(), plant.get_desired_state_input_port(h.arm))
    builder.Connect(jaw_cmd.get_output_port(), jaw.get_input_port())
    builder.Connect(jaw.get_output_port(), plant.get_desired_state_input_port(h.instrument))
    builder.Connect(plant.get_body_poses_output_port(), sensor.get_input_port(0))
    builder.Connect(plant.get_state_output_port(h.instrument), sensor.get_input_port(1))
    builder.Connect(sensor.get_output_port(), log.get_input_port())
    diagram = builder.Build()

    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    ik.set_initial_command(ik.GetMyMutableContextFromRoot(context), q0)
    interpolator.set_initial_position(interpolator.GetMyMutableContextFromRoot(context), q0)
    simulator.Initialize()
    with tqdm(total=round(duration, 1), desc="FR3 swept sine", unit="sim s", disable=not progress) as bar:
        t = 0.0
        while t < duration - 1e-9:
            t = min(duration, t + 1.0)
            simulator.AdvanceTo(t)
            bar.n = round(t, 1)
            bar.refresh()
    data = log.FindLog(context)
    t_truth = data.sample_times()
    x = np.array(data.data().T)
    x[:, 0] = np.unwrap(x[:, 0])
    return t_truth, x[:, :4], x[:, 4]


def identify(generation: str, truth: str = "fr3", seed: int = 0, progress: bool = True,
             record_path: Path | None = None):
    """Runs the protocol with the chosen ground truth; returns a LoggerIdentification."""
    from lapdrake.logger.identification import identify_logger
    from lapdrake.logger.protocol import SweepProtocol, protocol_segments, swept_sine_ground_truth

    protocol = SweepProtocol()
    kinematic = swept_sine_ground_truth(generation, seed, protocol)
    _, free = protocol_segments(protocol)
    hand_held = (*kinematic, free)
    if truth == "kinematic":
        ground_truth, truth_protocol = kinematic, protocol
    else:
        ground_truth = fr3_swept_sine_ground_truth(generation, seed, protocol, progress=progress)
        truth_protocol = fr3_protocol_timing(protocol)
    raw = {}
    result = identify_logger(generation, seed, ground_truth=ground_truth, protocol=truth_protocol,
                             truth_source=truth, endoscope_motion=hand_held, progress=progress, raw_out=raw)
    if record_path is not None:
        _record_session(record_path, generation, truth, seed, ground_truth, truth_protocol, raw)
    return result


def _record_session(path, generation, truth, seed, ground_truth, protocol, raw):
    """The simulated session as a lab records it; its endoscope frames film the free motion."""
    from lapdrake.logger.endoscope import simulate_endoscope_motion
    from lapdrake.logger.params import load_logger_params
    from lapdrake.logger.protocol import protocol_segments
    from lapdrake.logger.sweep_recording import write_sweep_recording

    params = load_logger_params(generation=generation)
    t, coords, jaw = (np.asarray(a, float) for a in ground_truth)
    segments, (free0, free1) = protocol_segments(protocol)
    window = (t > free0 - 0.5) & (t < free1 + 0.5)
    images = []
    stamps, _, _ = simulate_endoscope_motion(t[window], coords[window], jaw[window], params.endoscope, seed + 1,
                                             frames_out=images)
    write_sweep_recording(path, generation=generation, arm=ARM, shaft_length_m=params.shaft_length_m,
                          imu_mount_roll_rad=params.imu.mount_roll_rad, t=t, coords=coords, jaw=jaw, raw=raw,
                          segments=segments, calibration_max_hz=protocol.velocity_knee_hz,
                          free_motion_s=(free0, free1), truth_source=truth, frames=(stamps, images))
