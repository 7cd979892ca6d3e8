"""Latency identification as an experiment (paper Sec. III-B, Fig. 3(a)): the library behind `lapdrake identify`.

The logger models and the fit live in lapdrake.logger (a sensor-model package); the experiment that
drives a robot to produce ground truth is built here, above the systems it wires together.

FR3-in-the-loop ground truth:

The default scenario's diagram, built by lapdrake.builder.build_diagram (the same rig, SimStation and
control stack as every run) with the appendix and the camera off and the plant at 1 kHz: the left FR3
holding the grasper through its trocar tracks the swept-sine protocol in trocar coordinates (an
external driver) through `RcmDifferentialIK` and the governor (200 Hz) and the station's driver-style
`CommandInterpolator` into the plant's implicit PD; the right arm holds. The ground truth is what the
arm actually did: the station's `left_instrument_state` (the tip pose from the 1 kHz joint state in
trocar coordinates) logged at 200 Hz. The logger is then simulated on that same motion (it rides on
the instrument), so the arm's own tracking lag never enters the identified latencies. (The truth equals
the former one-arm diagram's to 1e-14; the fit to 1e-8 ms.)
"""

import dataclasses
from pathlib import Path

import numpy as np

from lapdrake.contract import instrument_state_port
from lapdrake.episode_runner import DURATION, run_chunks
from lapdrake.logger.protocol import TRUTH_RATE_HZ, SweepProtocol, commanded_motion, protocol_duration_s

ARM = "left"
_TIME_STEP_S = 1e-3  # the plant step: tip pose from the 1 kHz joint state


FR3_LEAD_IN_S = 0.2


def fr3_protocol_timing(protocol: SweepProtocol = SweepProtocol()) -> SweepProtocol:
    """The protocol with the timing the FR3 run uses (its segments are where identification looks)."""
    return dataclasses.replace(protocol, lead_in_s=min(protocol.lead_in_s, FR3_LEAD_IN_S))


def fr3_swept_sine_ground_truth(generation: str, seed: int, protocol: SweepProtocol = SweepProtocol(),
                                progress: bool = False, duration_s: float | None = None):
    """(t, trocar coords (N, 4), jaw (N,)) of a simulated FR3 following the protocol, at 200 Hz.

    Built by lapdrake.builder.build_diagram from the default scenario: the same rig, the same SimStation
    (no appendix, no camera, the plant at 1 kHz, commands ramped over 5 ms) and the same control stack
    (IK and governor at 200 Hz); the sweep is an external driver of the left arm, the right arm holds.
    """
    del generation
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.primitives import ConstantVectorSource, TrajectorySource, VectorLogSink
    from pydrake.trajectories import PiecewisePolynomial
    from tqdm import tqdm

    from lapdrake.builder import build_diagram
    from lapdrake.scenario import load_scenario
    from lapdrake.systems.control.rcm_differential_ik import RcmIkParams

    scenario = load_scenario()
    station = scenario.station
    station.time_step_s, station.command_period_s = _TIME_STEP_S, 0.005
    station.logger_update_period_s = 0.05  # the station's loggers run unread here: batch their work
    station.appendix.enabled = station.camera.enabled = station.randomization.enabled = False
    control = scenario.control
    control.driver = "external"
    control.rcm_ik = RcmIkParams(period_s=0.005)
    control.governor.period_s = 0.005
    p_WT = np.array(getattr(scenario.rig, ARM).trocar_xyz, float)
    start = getattr(station, ARM)
    # Heading toward the appendix (the world origin), as the station sets it.
    heading0 = float(np.arctan2(-p_WT[1], -p_WT[0]))
    nominal = (start.initial_roll_rad, start.initial_depression_rad, heading0, start.initial_depth_m, 0.5)
    # The sweep starts after 0.2 s: an arm left at rest for ~0.6 s from the start made SAP fail to
    # converge (pydrake 1.51.1, no contact involved); moving early avoids that.
    protocol = dataclasses.replace(fr3_protocol_timing(protocol), nominal=nominal)
    duration = protocol_duration_s(protocol) if duration_s is None else duration_s
    t_cmd = np.arange(0.0, duration + 0.01, 0.005)
    x_cmd = commanded_motion(protocol, seed, t_cmd)
    logs = {}

    def sweep(builder, ports, stack):
        target = builder.AddNamedSystem("sweep_target", TrajectorySource(
            PiecewisePolynomial.FirstOrderHold(t_cmd, x_cmd[:, :4].T)))
        jaw = builder.AddNamedSystem("sweep_jaw", TrajectorySource(
            PiecewisePolynomial.FirstOrderHold(t_cmd, x_cmd[:, 4:].T)))
        builder.Connect(target.get_output_port(), stack["trocar_targets"][ARM])
        builder.Connect(jaw.get_output_port(), stack["jaw_inputs"][ARM])
        other = "right" if ARM == "left" else "left"
        hold = builder.AddNamedSystem("other_jaw_open", ConstantVectorSource([1.0]))
        builder.Connect(hold.get_output_port(), stack["jaw_inputs"][other])
        no_energy = builder.AddNamedSystem("no_energy_request", ConstantVectorSource([0.0]))
        builder.Connect(no_energy.get_output_port(), stack["energy_request_input"])
        # Ground truth: what the arm did (the simulator's instrument state, a sim-only port).
        logs["truth"] = builder.AddNamedSystem("truth_log", VectorLogSink(5, publish_period=1.0 / TRUTH_RATE_HZ))
        builder.Connect(ports[instrument_state_port(ARM)], logs["truth"].get_input_port())
        return no_energy.get_output_port()

    built = build_diagram(scenario, seed=seed, driver=sweep)
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    with tqdm(total=round(duration, 1), desc="FR3 swept sine", unit="sim s", disable=not progress) as bar:
        def report(t, _wall_s):
            bar.n = round(t, 1)
            bar.refresh()

        outcome = run_chunks(simulator, duration, chunk_s=1.0, on_chunk=report, catch_interrupt=False)
    if outcome.ended_by != DURATION:  # a sweep cut short cannot be fitted
        raise RuntimeError(f"the FR3 sweep ended at t = {outcome.time_s:.2f} s: {outcome.ended_by}")
    data = logs["truth"].FindLog(context)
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
