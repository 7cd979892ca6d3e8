"""One builder turns a scenario into a diagram: the station underneath, the control stack on top.

`build_diagram(scenario)` is the only place a station diagram is built. It runs four named steps:

1. `make_station` — the station the scenario's typed `station:` names (SimStation, ReplayStation,
   HardwareStation), and the rig it reports. On hardware, optionally the simulated FR3 drivers on the
   other side of the bus (`simulated_drivers`: tests and `lapdrake hardware --simulated-driver`).
2. `add_control_stack` — LatencyCompensator, RCM differential IK and safety governor per arm, the
   energy interlock (its cutting-jaw gate reads the measured jaw from the right logger's Hall channel)
   and the driver (the learned policy through its chunk executor, or none). It is wired through the
   contract ports of lapdrake.contract only, so it is the same on every station.
3. `add_simulation_only` — what only a simulator can supply: the StageMonitor (body poses, deformable
   state), the scripted surgeon (it plans from the true appendix pose), the oracle phase. A replay's
   recorded phase labels play the oracle's part on the ReplayStation.
4. visualization and recording, when asked for (the deformable drawing is simulation-only too), and
   the DemonstrationCollector that `lapdrake demos` reads its streams from.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Rgba, Role
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, ConstantVectorSource

from lapdrake import contract
from lapdrake.contract import ARMS, instrument_state_port
from lapdrake.scenario import Scenario, ScenarioError
from lapdrake.stations.config import HardwareStation, ReplayStation, SimStation
from lapdrake.stations.rig import Rig, resolve_rig
from lapdrake.systems.control.energy_interlock import EnergyInterlock
from lapdrake.systems.control.logger_jaw import LoggerJawAperture
from lapdrake.systems.control.rcm_differential_ik import RcmDifferentialIK
from lapdrake.systems.control.safety_governor import SafetyGovernor
from lapdrake.systems.sim.stage_monitor import STAGES

_log = logging.getLogger(__name__)

# The one control-stack input that truth may feed (the oracle phase: the StageMonitor in simulation, a
# recording's labels in replay); phase_source "manual" or "tcn" is what runs where there is no truth.
ORACLE_PHASE_INPUT = ("phase_source", "oracle_phase")
# The one control-stack input a simulation's episode randomness may feed (not truth: the draw that names
# the episode): with random_episodes the policy's DDIM noise seed comes from the SimStation's
# `episode_seed`, so one diagram's episode k equals the build with that seed. Elsewhere unconnected.
EPISODE_SEED_INPUT = ("policy", "episode_seed")


@dataclasses.dataclass
class Station:
    """The station a scenario names, as added to a builder."""

    system: object                # the station system (a Diagram for the SimStation)
    rig: Rig                      # the rig it reports (what the control stack reads)
    sim: object = None            # SimStationHandles: the simulator's plant, appendix, ... (sim only)
    q0: dict | None = None        # arm -> initial joint positions, where the station knows them
    hardware: object = None       # HardwareHandles (hardware only): the I/O, gate, monitors

    def ports(self) -> dict:
        """Port name -> InputPort/OutputPort of the station system."""
        s = self.system
        ports = {s.get_output_port(i).get_name(): s.get_output_port(i) for i in range(s.num_output_ports())}
        ports.update({s.get_input_port(i).get_name(): s.get_input_port(i) for i in range(s.num_input_ports())})
        return ports


@dataclasses.dataclass
class BuiltDiagram:
    diagram: object
    station: object               # SimStationHandles on the SimStation, else None
    systems: dict                 # name -> system inside the diagram ("station" is the station system)
    control_systems: tuple        # names of the control stack's systems (identical on every station)
    rig: Rig
    kinematics: dict              # arm -> RcmKinematics
    q0: dict | None               # arm -> initial joint positions (SimStation)
    surgeon_plan: object = None
    hardware: object = None       # HardwareHandles on the HardwareStation, else None
    simulated_drivers: dict | None = None  # arm -> SimulatedFrankaDriver, when asked for

    def output(self, context, name: str):
        """The value of the diagram's exported output `name` (EXPORTED_OUTPUTS) in the root `context`:
        what callers read of a run, without reaching into its systems."""
        return self.diagram.GetOutputPort(name).Eval(context)

    def has_output(self, name: str) -> bool:
        return self.diagram.HasOutputPort(name)

    # The systems a caller acts on during a run (not just reads), or None where this diagram has none:
    # the McapRecorder (closed with how the run ended), the scripted surgeon (its plan starts at the
    # hand-over), the PhaseSource (the console's `n` advances a manual phase), the policy, the compensator.
    recorder = property(lambda self: self.systems.get("mcap_recorder"))
    scripted_surgeon = property(lambda self: self.systems.get("scripted_surgeon"))
    phase_source = property(lambda self: self.systems.get("phase_source"))
    policy = property(lambda self: self.systems.get("policy"))
    compensator = property(lambda self: self.systems.get("latency_compensator"))
    station_system = property(lambda self: self.systems["station"])


# What a built diagram exports for its callers to read: diagram output name -> (system, its output
# port). Present where the diagram has the system (a StageMonitor only in simulation, the hardware
# reports only on a HardwareStation).
EXPORTED_OUTPUTS = {
    "stages": ("stage_monitor", "stages"),
    "stage_times": ("stage_monitor", "stage_times"),
    "max_rcm_error": ("stage_monitor", "max_rcm_error"),
    "grasp_depth": ("stage_monitor", "grasp_depth"),
    "cut_site_approach": ("stage_monitor", "cut_site_approach"),
    "energy_log": ("energy_interlock", "log"),
    "observation": ("latency_compensator", "observation"),
    "phase": ("phase_source", "phase"),
    **{f"{arm}_governor_status": (f"{arm}_safety_governor", "status") for arm in contract.ARMS},
    **{f"{arm}_rcm_error": (f"{arm}_rcm_ik", "rcm_error") for arm in contract.ARMS},
    # The station's contract outputs, as the control stack sees them (the hardware run's hand-over check
    # and status line read them too).
    **{name: ("station", name) for name in contract.station_outputs()},
    "hardware_report": ("station", "hardware_report"),
    "logger_report": ("station", "logger_report"),
    # The streams of a demonstration (build_diagram's collect_demonstration_s): read once at the end.
    "demonstration": ("demonstration_collector", "demonstration"),
    **{f"{arm}_status_report": ("station", f"{arm}_status_report") for arm in contract.ARMS},
}


def _export_outputs(builder: DiagramBuilder, systems: dict):
    for name, (system_name, port_name) in EXPORTED_OUTPUTS.items():
        system = systems.get(system_name)
        if system is not None and system.HasOutputPort(port_name):
            builder.ExportOutput(system.GetOutputPort(port_name), name)


def endoscope_pixels_needed(scenario: Scenario, record_path: str | None = None, external_driver: bool = False) -> bool:
    """Whether anything in the diagram of `scenario` looks at the endoscope's pixels: a policy (its image
    encoder), the TCN phase predictor, a recording, an external driver (unknown), or the scenario's
    `camera.render: always`. Otherwise the SimStation delivers the same stamped frame stream black and
    skips the render (~8 ms a frame at 320×192, a tenth of a scripted episode's wall time)."""
    config = scenario.station
    if not isinstance(config, SimStation) or not config.camera.enabled:
        return False
    looks = scenario.control.driver == "policy" and scenario.control.baseline != "open_loop_replay"
    return (config.camera.render == "always" or bool(record_path) or external_driver
            or looks or scenario.control.phase_source == "tcn")


def make_station(builder: DiagramBuilder, scenario: Scenario, seed: int, episode=None,
                 random_episodes: bool = False, hardware_io=None, render_endoscope: bool = True) -> Station:
    """Adds the station `scenario.station` names to `builder` (dispatch on its type). `hardware_io`
    (a HardwareIo) is what a HardwareStation talks through; made from its config when None.
    render_endoscope (SimStation): render the camera's pixels (endoscope_pixels_needed), else black frames
    on the same stamps."""
    config = scenario.station
    if isinstance(config, SimStation):
        from lapdrake.stations.sim_station import make_sim_station
        rig = resolve_rig(scenario.rig)
        system, handles = make_sim_station(config, rig, seed, random_episodes=random_episodes,
                                           render_endoscope=render_endoscope)
        builder.AddSystem(system)
        return Station(system=system, rig=handles.rig, sim=handles, q0=handles.q0)  # the scene's trocars
    if isinstance(config, ReplayStation):
        from lapdrake.stations.replay_station import make_replay_station
        system, rig = make_replay_station(config, scenario.rig, episode)
        system.set_name("replay_station")
        builder.AddSystem(system)
        return Station(system=system, rig=rig)
    if isinstance(config, HardwareStation):
        from lapdrake.stations.hardware_station import make_hardware_io, make_hardware_station
        rig = resolve_rig(scenario.rig)
        io = hardware_io or make_hardware_io(config, rig, duration_s=scenario.duration_s)
        system, handles = make_hardware_station(config, rig, io)
        builder.AddSystem(system)
        return Station(system=system, rig=rig, hardware=handles)
    raise ScenarioError(f"scenario key `station` has an unknown type {type(config).__name__}")


def build_diagram(scenario: Scenario, meshcat: Meshcat | None = None, seed: int | None = None,
                  record_path: str | None = None, episode=None, latency_table=None,
                  random_episodes: bool = False, driver=None, hardware_io=None,
                  simulated_drivers: dict | None = None, placement=None,
                  collect_demonstration_s: float | None = None) -> BuiltDiagram:
    """The diagram of `scenario`: station, control stack, simulation-only systems, optional drawing and
    recording. `episode` replays an already loaded Episode on a ReplayStation (else its episode_path);
    `latency_table` (a LatencyTable) overrides the scenario's `control.latency_table`.

    random_episodes (SimStation): the logger noise and the scripted surgeon's variability are drawn from
    the Context (`diagram.SetRandomContext(context, RandomGenerator(k))`), so one built diagram runs many
    seeded episodes; `seed` still fixes the appendix (pose, stiffness), which Drake fixes at build time.

    driver (with control.driver "external"): `driver(builder, ports, control)` feeds the inputs the stack
    leaves open (control["trocar_targets"][arm], ["jaw_inputs"][arm], ["energy_request_input"]) and may
    add what it observes (an experiment's log of a sim-only port); it returns its energy request port.

    On a HardwareStation, `hardware_io` is its I/O (else made from the config) and `simulated_drivers`
    (arm → fault list, see SimulatedFrankaDriver) adds simulated FR3 drivers on the same bus; with
    control.driver "scripted" (against `lapdrake sim-driver`), `placement` (lapdrake.stations.placement)
    is what the scripted surgeon plans from.

    collect_demonstration_s: adds a DemonstrationCollector gathering the station's loggers, pedal,
    endoscope frames (and the true instrument state, where the station has it) every that many seconds;
    the diagram exports what it gathered as `demonstration` (what `lapdrake demos` writes).
    """
    seed = scenario.seed if seed is None else seed
    if (driver is not None) != (scenario.control.driver == "external"):
        raise ScenarioError("scenario key `control.driver` is 'external' exactly when build_diagram is given a driver")
    if random_episodes and record_path:
        raise ValueError("a recording is one episode's: build per episode to record")
    builder = DiagramBuilder()
    station = make_station(builder, scenario, seed, episode, random_episodes, hardware_io,
                           render_endoscope=endoscope_pixels_needed(scenario, record_path, driver is not None)
                           or collect_demonstration_s is not None)  # the collector keeps every frame's pixels
    ports = station.ports()
    missing = [p for p in contract.station_outputs() + contract.station_inputs() if p not in ports]
    if missing:
        raise RuntimeError(f"{type(scenario.station).__name__} does not provide the contract ports {missing}")
    systems = {"station": station.system}
    control = add_control_stack(builder, scenario, station.rig, ports, systems, latency_table, seed=seed)
    plan = None
    if isinstance(scenario.station, SimStation):
        plan = add_simulation_only(builder, scenario, station, ports, systems, control, seed)
    elif station.hardware is not None and scenario.control.driver == "scripted":
        plan = add_scripted_surgeon_on_hardware(builder, scenario, station.rig, systems, control, placement)
    elif "phase_source" in systems and "oracle_phase" in ports:
        # A labelled recording's phases stand in for the simulator's oracle (not a contract port); the
        # hardware has no oracle: its phase is the surgeon's keypress (manual) or the TCN's.
        builder.Connect(ports["oracle_phase"], systems["phase_source"].GetInputPort(ORACLE_PHASE_INPUT[1]))
    if driver is not None:
        control["energy_request"] = driver(builder, ports, control)

    if meshcat is not None and station.hardware is not None:
        _add_measured_state_visualization(builder, meshcat, station.rig, ports)
    elif meshcat is not None:
        if station.sim is None:
            raise ScenarioError("Meshcat drawing of the station is simulation-only; replay draws through "
                                "lapdrake.replay")
        _add_visualization(builder, meshcat, station.sim, ports, systems, control["phase"],
                           systems["energy_interlock"])
    if record_path:
        _add_recorder(builder, record_path, ports, systems, control,
                      _recording_metadata(scenario, station.rig, plan, seed),
                      scenario.station.camera.rate_hz if isinstance(scenario.station, SimStation) else 30.0)

    if collect_demonstration_s is not None:
        _add_demonstration_collector(builder, collect_demonstration_s, ports, systems)

    drivers = None
    if simulated_drivers is not None:
        if station.hardware is None:
            raise ScenarioError("simulated FR3 drivers stand on the other side of a !HardwareStation's bus")
        from lapdrake.stations.hardware_station import add_simulated_drivers, simulated_driver_start
        drivers = add_simulated_drivers(builder, scenario.station, station.hardware.io,
                                        simulated_driver_start(scenario), simulated_drivers)

    _export_outputs(builder, systems)
    diagram = builder.Build()
    diagram.set_name(f"lapdrake_{type(scenario.station).__name__}")
    return BuiltDiagram(diagram=diagram, station=station.sim, systems=systems,
                        control_systems=tuple(control["names"]), rig=station.rig,
                        kinematics=station.rig.kinematics, q0=station.q0, surgeon_plan=plan,
                        hardware=station.hardware, simulated_drivers=drivers)


def _add(builder, systems, names, name, system):
    systems[name] = builder.AddNamedSystem(name, system)
    names.append(name)
    return systems[name]


def add_control_stack(builder: DiagramBuilder, scenario: Scenario, rig: Rig, ports: dict, systems: dict,
                      latency_table=None, seed: int | None = None) -> dict:
    """The control half of docs/design.md §1, wired to the station through contract ports only. `seed` (default
    scenario.seed) is the episode's: the policy's DDIM noise is drawn from it (or, one diagram running
    many episodes, from the station's `episode_seed`: add_simulation_only, EPISODE_SEED_INPUT).

    Returns the driver-facing ports: `names` (the control systems), `phase`, `energy_request`,
    `jaw_commands` (arm -> output port), and, for a driver the stack does not contain (the scripted
    surgeon), the inputs it must feed: `trocar_targets` (arm -> IK input), `jaw_inputs` (arm -> station
    input), `energy_request_input`.
    """
    from lapdrake.corpus.align import AlignParams
    from lapdrake.latency import default_latency_table, load_latency_table
    from lapdrake.systems.control.latency_compensator import LatencyCompensator, LatencyCompensatorParams

    control = scenario.control
    names: list[str] = []
    table = latency_table or (load_latency_table(control.latency_table) if control.latency_table
                              else default_latency_table(rig.logger_generation))
    compensator = _add(builder, systems, names, "latency_compensator", LatencyCompensator(
        table, LatencyCompensatorParams(shaft_length_m=rig.shaft_lengths_m,
                                        imu_mount_roll_rad=rig.imu_mount_roll_rad,
                                        align=AlignParams(invert_lag=control.invert_lag))))
    builder.Connect(ports[contract.ENDOSCOPE_IMAGE], compensator.GetInputPort(contract.ENDOSCOPE_IMAGE))
    for arm in ARMS:
        builder.Connect(ports[contract.logger_port(arm)], compensator.GetInputPort(contract.logger_port(arm)))

    engage = _add(builder, systems, names, "engage", ConstantVectorSource([1.0]))
    inhibit_sum = _add(builder, systems, names, "energy_inhibit_any", Adder(2, 1))
    for i, arm in enumerate(ARMS):
        kin = rig.kinematics[arm]
        ik = _add(builder, systems, names, f"{arm}_rcm_ik", RcmDifferentialIK(kin, control.rcm_ik))
        gov = _add(builder, systems, names, f"{arm}_safety_governor", SafetyGovernor(
            control.governor, kin.q_min, kin.q_max, conditioning=kin.inverse_condition))
        builder.Connect(ports[contract.robot_state_port(arm)], ik.GetInputPort("robot_state"))
        builder.Connect(ports[contract.robot_state_port(arm)], gov.GetInputPort("robot_state"))
        builder.Connect(ik.GetOutputPort("position_command"), gov.GetInputPort("position_command_in"))
        builder.Connect(ik.GetOutputPort("rcm_error"), gov.GetInputPort("rcm_error"))
        builder.Connect(engage.get_output_port(), gov.GetInputPort("engage"))
        builder.Connect(gov.GetOutputPort("position_command"), ports[contract.position_command_port(arm)])
        builder.Connect(gov.GetOutputPort("energy_inhibit"), inhibit_sum.get_input_port(i))
    for arm, other in zip(ARMS, reversed(ARMS)):  # each instrument keeps clear of the other (measured)
        builder.Connect(systems[f"{other}_rcm_ik"].GetOutputPort("tip_pose"),
                        systems[f"{arm}_rcm_ik"].GetInputPort("other_tip_pose"))

    interlock = _add(builder, systems, names, "energy_interlock", EnergyInterlock(control.interlock))
    # The cutting instrument is the right arm's (contract.ARMS); its jaw as the logger measures it.
    jaw = _add(builder, systems, names, "cutting_jaw_measured", LoggerJawAperture())
    builder.Connect(ports[contract.logger_port("right")], jaw.get_input_port())
    builder.Connect(jaw.get_output_port(), interlock.GetInputPort("cutting_jaw_aperture"))
    builder.Connect(ports[contract.ARMED], interlock.GetInputPort("armed"))
    builder.Connect(ports[contract.OPERATOR_ENABLE], interlock.GetInputPort("operator_enable"))
    builder.Connect(inhibit_sum.get_output_port(), interlock.GetInputPort("stale"))
    builder.Connect(interlock.GetOutputPort("energy_command"), ports[contract.ENERGY_COMMAND])

    out = {"names": names}
    if control.driver == "policy":
        out.update(_add_policy_driver(builder, scenario, rig, ports, systems, names,
                                      scenario.seed if seed is None else seed))
        for arm in ARMS:
            builder.Connect(compensator.GetOutputPort("newest_sample_age_s"),
                            systems[f"{arm}_safety_governor"].GetInputPort("input_age_s"))
    else:
        # The scripted surgeon reads no sensor, and "none" commands nothing: their input is never stale.
        fresh = _add(builder, systems, names, "input_age", ConstantVectorSource([0.0]))
        for arm in ARMS:
            builder.Connect(fresh.get_output_port(), systems[f"{arm}_safety_governor"].GetInputPort("input_age_s"))
        if control.driver == "none":
            out.update(_add_no_driver(builder, ports, systems, names))
        else:
            out.update(trocar_targets={arm: systems[f"{arm}_rcm_ik"].GetInputPort("trocar_target") for arm in ARMS},
                       jaw_inputs={arm: ports[contract.jaw_command_port(arm)] for arm in ARMS},
                       energy_request_input=interlock.GetInputPort("energy_request"))
    if "energy_request" in out:
        builder.Connect(out["energy_request"], interlock.GetInputPort("energy_request"))
    return out


def _add_no_driver(builder, ports, systems, names) -> dict:
    """control.driver "none": the arms hold (the IK has no target), jaws open, no energy request."""
    request = _add(builder, systems, names, "no_energy_request", ConstantVectorSource([0.0]))
    jaw = _add(builder, systems, names, "jaws_open", ConstantVectorSource([1.0]))
    phase = _add(builder, systems, names, "no_phase", ConstantVectorSource(np.zeros(3)))
    for arm in ARMS:
        builder.Connect(jaw.get_output_port(), ports[contract.jaw_command_port(arm)])
    return {"energy_request": request.get_output_port(), "phase": phase.get_output_port(),
            "jaw_commands": {arm: jaw.get_output_port() for arm in ARMS}}


def _policy_with_step_latency(control, faithful):
    """(the loaded policy, (p50, p95) ms of its step): `latency_faithful.inference_ms`, else the measured
    latency of the checkpoint's encoder on `inference_device` (diagrams/policy_latency.yaml)."""
    from lapdrake.latency import LatencyTableError, policy_step_latency_ms, validate_step_latency_ms
    from lapdrake.learning.policy import load_policy

    if not control.policy_synchronous:
        raise ScenarioError("station.latency_faithful: simulates the inference time, which needs "
                            "control.policy_synchronous: true (asynchronous inference has its real one)")
    policy = load_policy(control.policy_checkpoint, device="cpu")
    try:
        if faithful.inference_ms:
            if len(faithful.inference_ms) != 2:
                raise LatencyTableError(f"needs [p50, p95], not {faithful.inference_ms}")
            return policy, validate_step_latency_ms(*faithful.inference_ms, "inference_ms")
        return policy, policy_step_latency_ms(policy.config.encoder.kind, faithful.inference_device)
    except LatencyTableError as e:
        raise ScenarioError(f"station.latency_faithful: {e}") from e


def _background_inference(control) -> bool:
    """control.policy_background_inference: whether a synchronous policy infers beside the simulation
    ("auto": where Drake's Parallelism.Max() gives the process a second core; lapdrake's Ray tasks cap
    it at one with DRAKE_NUM_THREADS). Logged, like the FEM's threads."""
    from pydrake.common import Parallelism

    if not control.policy_synchronous:
        return False
    choice = control.policy_background_inference
    on = choice == "on" or (choice == "auto" and Parallelism.Max().num_threads() > 1)
    _log.info("PolicySystem: inference %s the simulation (control.policy_background_inference: %s)",
              "beside" if on else "inside", choice)
    return on


def _add_policy_driver(builder, scenario, rig: Rig, ports, systems, names, seed: int) -> dict:
    """PhaseSource → PolicySystem (on the compensated observation) → ChunkExecutor → IK targets."""
    from lapdrake.systems.control.phase_source import PhaseSource
    from lapdrake.systems.control.policy_system import PolicySystem

    control = scenario.control
    if control.policy_num_threads > 0:
        import torch
        torch.set_num_threads(control.policy_num_threads)
    compensator = systems["latency_compensator"]
    phase = _add(builder, systems, names, "phase_source", PhaseSource(control.phase_source))
    if control.baseline == "open_loop_replay":  # the mean demonstration in the policy's place
        return _add_replay_driver(builder, control, rig, ports, systems, names, phase)
    checkpoint, delay_ms = control.policy_checkpoint, None
    faithful = getattr(scenario.station, "latency_faithful", None)
    if faithful is not None and faithful.enabled and faithful.inference_delay:  # inference takes its measured time
        checkpoint, delay_ms = _policy_with_step_latency(control, faithful)
    # Only a simulation whose sole reader of the chunks is the executor may skip the unadopted ones.
    on_demand = (control.policy_on_demand and isinstance(scenario.station, SimStation)
                 and control.policy_synchronous and delay_ms is None)
    policy = _add(builder, systems, names, "policy", PolicySystem(
        checkpoint, period_s=control.policy_period_s, synchronous=control.policy_synchronous,
        seed=seed, inference_delay_ms=delay_ms, on_demand=on_demand, inpaint=control.policy_inpaint,
        background_inference=_background_inference(control)))
    builder.Connect(compensator.GetOutputPort("observation"), policy.GetInputPort("observation"))
    builder.Connect(_policy_image(builder, control, ports, systems, names), policy.GetInputPort(contract.ENDOSCOPE_IMAGE))
    builder.Connect(phase.GetOutputPort("phase"), policy.GetInputPort("phase"))
    # The TCN predicts the phase ("tcn"), or under manual phase only the timing channels (shared autonomy:
    # the surgeon's keypress replaces the ordinal, the timing stays predicted) when a predictor is given.
    if control.phase_source == "tcn" or (control.phase_source == "manual" and control.phase_checkpoint):
        from lapdrake.systems.control.phase_predictor import PhasePredictorSystem
        if not control.phase_checkpoint:
            raise ScenarioError("control.phase_checkpoint: phase_source 'tcn' needs a phase predictor "
                                "checkpoint (lapdrake train-phase)")
        predictor = _add(builder, systems, names, "phase_predictor", PhasePredictorSystem(control.phase_checkpoint))
        builder.Connect(ports[contract.ENDOSCOPE_IMAGE], predictor.GetInputPort(contract.ENDOSCOPE_IMAGE))
        builder.Connect(predictor.GetOutputPort("predicted_phase"), phase.GetInputPort("predicted_phase"))
    executor = _add_chunk_executor(builder, control, rig, ports, systems, names, policy)
    builder.Connect(executor.GetOutputPort("next_adoption_s"), policy.GetInputPort("next_adoption_s"))
    builder.Connect(executor.GetOutputPort("planned_actions"), policy.GetInputPort("planned_actions"))
    return _executor_driver_ports(executor, phase)


def _add_chunk_executor(builder, control, rig: Rig, ports, systems, names, driver):
    """The ChunkExecutor between a chunk driver (the policy, or a baseline in its place) and both arms'
    RCM IK targets and jaw commands; `driver` becomes systems["driver"]."""
    from lapdrake.systems.control.chunk_executor import ChunkExecutor, tip_pose_port

    executor = _add(builder, systems, names, "chunk_executor", ChunkExecutor(control.executor, rig.trocars))
    builder.Connect(driver.GetOutputPort("action_chunk"), executor.GetInputPort("action_chunk"))
    for arm in ARMS:
        ik = systems[f"{arm}_rcm_ik"]
        builder.Connect(ik.GetOutputPort("tip_pose"), executor.GetInputPort(tip_pose_port(arm)))
        builder.Connect(executor.GetOutputPort(f"{arm}_trocar_target"), ik.GetInputPort("trocar_target"))
        builder.Connect(executor.GetOutputPort(f"{arm}_jaw_command"), ports[contract.jaw_command_port(arm)])
    systems["driver"] = driver
    return executor


def _executor_driver_ports(executor, phase) -> dict:
    return {"energy_request": executor.GetOutputPort("energy_request"),
            "jaw_commands": {arm: executor.GetOutputPort(f"{arm}_jaw_command") for arm in ARMS},
            "phase": phase.GetOutputPort("phase")}


def _policy_image(builder, control, ports, systems, names):
    """The endoscope stream the policy sees: the station's, or (the blind_image baseline) the same stream
    with its pixels held at the episode's first frame."""
    if control.baseline != "blind_image":
        return ports[contract.ENDOSCOPE_IMAGE]
    from lapdrake.systems.control.held_endoscope_frame import HeldEndoscopeFrame
    held = _add(builder, systems, names, "blind_endoscope", HeldEndoscopeFrame())
    builder.Connect(ports[contract.ENDOSCOPE_IMAGE], held.get_input_port())
    return held.get_output_port()


def _add_replay_driver(builder, control, rig: Rig, ports, systems, names, phase) -> dict:
    """The open_loop_replay baseline: MeanDemonstrationReplay (on the phase alone) → the same ChunkExecutor
    and IK targets as the policy's."""
    from lapdrake.systems.control.mean_demonstration_replay import MeanDemonstrationReplay

    replay = _add(builder, systems, names, "policy", MeanDemonstrationReplay(
        control.replay_trajectory, period_s=control.policy_period_s))
    builder.Connect(phase.GetOutputPort("phase"), replay.GetInputPort("phase"))
    return _executor_driver_ports(_add_chunk_executor(builder, control, rig, ports, systems, names, replay), phase)


def oracle_phase_durations(control) -> tuple:
    """The oracle phase's clock: `control.oracle_phase_durations_s` when set, else the policy checkpoint's
    (its training corpus's median phase durations) when the policy drives and the checkpoint has them,
    else phases.NOMINAL_PHASE_DURATIONS_S. A policy shown a 5.8 s cut phase and told it lasts 2 s reads
    the pedal as over 0.6 s after its jaw closes and never asks for energy."""
    from lapdrake.phases import NOMINAL_PHASE_DURATIONS_S

    if control.oracle_phase_durations_s:
        return tuple(float(d) for d in control.oracle_phase_durations_s)
    if control.driver == "policy" and control.policy_checkpoint:
        from lapdrake.learning.policy import checkpoint_phase_durations
        durations = checkpoint_phase_durations(control.policy_checkpoint)
        if durations is not None:
            return durations
    return NOMINAL_PHASE_DURATIONS_S


def add_stage_monitor(builder: DiagramBuilder, scenario: Scenario, sim, ports: dict):
    """The StageMonitor on a SimStation's sim-only ports (`sim`: its SimStationHandles): the protocol's
    stages, the oracle phase. The simulation and the sim-driver (lapdrake.sim_driver) score with it."""
    from lapdrake.modeling.tet_mesh import barycentric_point
    from lapdrake.systems.sim.stage_monitor import ArmGeometry, StageMonitor, StageMonitorParams

    cfg = scenario.control
    arm_geometry = {}
    for arm in ARMS:
        h = sim.arms[arm]
        g = h.geometry
        arm_geometry[arm] = ArmGeometry(
            tip_body_index=int(h.tip_frame.body().index()), X_BE=h.tip_frame.GetFixedPoseInBodyFrame(),
            p_WT=sim.trocars[arm], max_half_opening_m=g.max_half_opening_m,
            jaw_thickness_m=g.jaw_thickness_m, jaw_width_m=g.jaw_width_m, jaw_length_m=g.jaw_length_m)
    ref = sim.plant.deformable_model().GetReferencePositions(sim.appendix.body_id).reshape(-1, 3)
    # The cut site is the material point on the axis at the surgeon's cut fraction, whatever the mesh.
    cut_site, cut_weights = barycentric_point(ref, sim.appendix.tets,
                                              sim.appendix.point_on_axis(cfg.surgeon.cut_fraction))
    monitor = builder.AddNamedSystem("stage_monitor", StageMonitor(
        StageMonitorParams(trocar_violation_m=cfg.trocar_violation_m), arm_geometry,
        sim.appendix.geometry_id, ref, cut_site, cut_weights, tets=sim.appendix.tets,
        nominal_phase_durations_s=oracle_phase_durations(cfg)))
    builder.Connect(ports["body_poses"], monitor.GetInputPort("body_poses"))
    builder.Connect(ports["deformable_configuration"], monitor.GetInputPort("deformable_configuration"))
    for arm in ARMS:
        builder.Connect(ports[instrument_state_port(arm)], monitor.GetInputPort(instrument_state_port(arm)))
    builder.Connect(ports["energy_state"], monitor.GetInputPort("energy_state"))
    return monitor


def add_simulation_only(builder: DiagramBuilder, scenario: Scenario, station: Station, ports: dict,
                        systems: dict, control: dict, seed: int):
    """What only a simulator can supply, reading the SimStation's sim-only ports (contract.SIM_ONLY_OUTPUTS):
    the StageMonitor (the protocol's stages, the oracle phase), and the scripted surgeon when it drives
    (it plans from the true appendix pose and start tips). Returns the surgeon's plan or None."""
    from lapdrake.surgeon_plan import plan_appendectomy
    from lapdrake.stations.sim_station import SUPPORT_TOP_Z

    sim, rig, cfg = station.sim, station.rig, scenario.control
    if sim.appendix.body_id is None:  # station.appendix.enabled: false — nothing to score or plan on
        if cfg.driver == "scripted" or "phase_source" in systems:
            raise ScenarioError("scenario key `station.appendix.enabled` is false: the scripted surgeon and "
                                "the oracle phase need the appendix")
        return None
    monitor = add_stage_monitor(builder, scenario, sim, ports)
    systems["stage_monitor"] = monitor
    if "phase_source" in systems:
        builder.Connect(monitor.GetOutputPort("oracle_phase"), systems["phase_source"].GetInputPort(ORACLE_PHASE_INPUT[1]))
    if "episode_seed" in ports and EPISODE_SEED_INPUT[0] in systems:  # one diagram, many episodes
        builder.Connect(ports["episode_seed"], systems[EPISODE_SEED_INPUT[0]].GetInputPort(EPISODE_SEED_INPUT[1]))

    if cfg.driver != "scripted":
        return None
    start = {}
    for arm in ARMS:
        X = rig.kinematics[arm].tip_pose(station.q0[arm])
        start[arm] = (X.translation(), sim.scene.start[arm].roll_rad)
    jaw_half_lengths = {arm: sim.arms[arm].geometry.jaw_length_m / 2 for arm in ARMS}

    def plan_for_seed(episode_seed: int):
        return plan_appendectomy(sim.appendix, sim.trocars, start, cfg.surgeon, scenario.duration_s,
                                 np.random.default_rng(episode_seed + 7919), jaw_half_lengths, bed_z=SUPPORT_TOP_Z)

    plan = plan_for_seed(seed)
    random_episodes = "episode_seed" in ports
    _add_scripted_surgeon(builder, plan, systems, control, plan_for_seed if random_episodes else None,
                          ports["episode_seed"] if random_episodes else None, looks=cfg.surgeon.cut_aim == "look")
    if cfg.surgeon.cut_aim == "look":  # the simulated surgeon looks at the deformed cut site
        builder.Connect(monitor.GetOutputPort("cut_site"), systems["scripted_surgeon"].GetInputPort("cut_site"))
    return plan


def add_scripted_surgeon_on_hardware(builder: DiagramBuilder, scenario: Scenario, rig: Rig, systems: dict,
                                     control: dict, placement) -> object:
    """control.driver "scripted" on a HardwareStation (against `lapdrake sim-driver` only): the scripted
    surgeon plans from the scenario's rig and `placement` (a lapdrake.stations.placement.Placement: the
    appendix pose and start configuration the sim-driver was seeded with — a stand-in for the surgeon
    who placed the instruments), exactly as it would in simulation with that seed. Returns the plan."""
    from lapdrake.stations.placement import plan_from_placement

    if placement is None:
        raise ScenarioError("scenario key `control.driver` = 'scripted' on a !HardwareStation plans from the "
                            "sim-driver's placement: pass its seed (lapdrake hardware --driver scripted --seed N)")
    plan = plan_from_placement(placement, rig, scenario.control.surgeon, scenario.duration_s)
    _add_scripted_surgeon(builder, plan, systems, control)
    return plan


def _add_scripted_surgeon(builder, plan, systems, control, plan_for_seed=None, seed_port=None, looks=False):
    from lapdrake.systems.sim.scripted_surgeon import ScriptedSurgeon
    driver = builder.AddNamedSystem("scripted_surgeon", ScriptedSurgeon(plan, plan_for_seed=plan_for_seed,
                                                                        looks=looks))
    if seed_port is not None:
        builder.Connect(seed_port, driver.GetInputPort("episode_seed"))
    for arm in ARMS:
        builder.Connect(driver.GetOutputPort(f"{arm}_trocar_target"), control["trocar_targets"][arm])
        builder.Connect(driver.GetOutputPort(f"{arm}_jaw_command"), control["jaw_inputs"][arm])
    builder.Connect(driver.GetOutputPort("energy_request"), control["energy_request_input"])
    systems["driver"] = systems["scripted_surgeon"] = driver
    control.update(energy_request=driver.GetOutputPort("energy_request"), phase=driver.GetOutputPort("phase"),
                   jaw_commands={arm: driver.GetOutputPort(f"{arm}_jaw_command") for arm in ARMS})


def _add_visualization(builder, meshcat, sim, ports, systems, phase_port, interlock):
    from lapdrake.systems.sim.deformable_visualizer import DeformableVisualizer
    from lapdrake.systems.status_display import StatusDisplay
    # Look at the operative field from behind the arms, as the surgeon at the console would.
    meshcat.SetCameraPose([0.17, -0.16, 0.13], [0.0, 0.0, 0.01])
    MeshcatVisualizer.AddToBuilder(builder, ports["query_object"], meshcat,
                                   MeshcatVisualizerParams(role=Role.kIllustration, prefix="scene"))
    deformable = builder.AddNamedSystem("deformable_visualizer", DeformableVisualizer(
        meshcat, sim.plant, sim.appendix.body_id, faces=sim.appendix.surface_faces,
        prefix="scene/appendix", rgba=Rgba(1.0, 0.72, 0.58, 1.0)))
    builder.Connect(ports["deformable_configuration"], deformable.get_input_port())
    status = builder.AddNamedSystem("status_display", StatusDisplay(meshcat, stage_names=STAGES))
    builder.Connect(phase_port, status.GetInputPort("phase"))
    builder.Connect(interlock.GetOutputPort("energy_command"), status.GetInputPort(contract.ENERGY_COMMAND))
    builder.Connect(systems["stage_monitor"].GetOutputPort("stages"), status.GetInputPort("stages"))
    builder.Connect(systems["right_rcm_ik"].GetOutputPort("tip_pose"), status.GetInputPort("cutting_tip_pose"))
    systems["deformable_visualizer"] = deformable
    systems["status_display"] = status


def _add_measured_state_visualization(builder, meshcat, rig: Rig, ports):
    """Meshcat of the measured state on hardware: both arms and instruments at the measured q, drawn
    from a plant used for geometry only (never simulated: MultibodyPositionToGeometryPose), with the
    trocar points. What the robots report, not what they were told."""
    from pydrake.geometry import SceneGraph, Sphere
    from pydrake.math import RigidTransform
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.systems.rendering import MultibodyPositionToGeometryPose
    from lapdrake.modeling.rig import add_arm_with_instrument
    from lapdrake.systems.measured_state_pose import MeasuredArmPositions

    scene_graph = builder.AddNamedSystem("measured_scene_graph", SceneGraph())
    plant = MultibodyPlant(0.0)
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    handles = {arm: add_arm_with_instrument(plant, arm, a.X_WB, a.instrument) for arm, a in rig.arms.items()}
    plant.Finalize()
    indices = {arm: h.arm_position_indices(plant) for arm, h in handles.items()}
    positions = builder.AddNamedSystem("measured_arm_positions", MeasuredArmPositions(
        indices, plant.GetPositions(plant.CreateDefaultContext())))
    for arm in ARMS:
        builder.Connect(ports[contract.robot_state_port(arm)], positions.GetInputPort(contract.robot_state_port(arm)))
    to_pose = builder.AddNamedSystem("measured_geometry_pose", MultibodyPositionToGeometryPose(plant))
    builder.Connect(positions.get_output_port(), to_pose.get_input_port())
    builder.Connect(to_pose.get_output_port(), scene_graph.get_source_pose_port(plant.get_source_id()))
    meshcat.SetCameraPose([0.17, -0.16, 0.13], [0.0, 0.0, 0.01])
    MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat,
                                   MeshcatVisualizerParams(role=Role.kIllustration, prefix="measured"))
    for arm, p_WT in rig.trocars.items():
        meshcat.SetObject(f"trocars/{arm}", Sphere(0.004), Rgba(0.2, 0.8, 0.2, 0.6))
        meshcat.SetTransform(f"trocars/{arm}", RigidTransform(np.asarray(p_WT, float)))


def _recording_metadata(scenario, rig: Rig, plan, seed) -> dict:
    """The `lapdrake.episode` record that makes a recording replayable (lapdrake.corpus.mcap_episode)."""
    from lapdrake.corpus.mcap_episode import episode_metadata
    return episode_metadata({
        "name": f"sim_seed{seed}", "generation": rig.logger_generation,
        "shaft_length_m": {arm: float(rig.arms[arm].shaft_length_m) for arm in ARMS},
        "imu_mount_roll_rad": float(rig.imu_mount_roll_rad),
        "board_ids": {arm: rig.arms[arm].board_id for arm in ARMS},
        "phase_boundaries_s": None if plan is None else [float(b) for b in plan.phase_boundaries_s]})


def _add_recorder(builder, record_path, ports, systems, control, metadata, camera_rate_hz):
    from lapdrake.systems.mcap_recorder import McapRecorder, tip_pose_port
    interlock = systems["energy_interlock"]
    # Twice the camera rate, so that every frame is recorded once even where delivery jitters.
    recorder = builder.AddNamedSystem("mcap_recorder", McapRecorder(
        record_path, stage_names=STAGES, image_period_s=0.5 / camera_rate_hz, episode_metadata=metadata))
    for arm in ARMS:
        builder.Connect(ports[contract.robot_state_port(arm)],
                        recorder.GetInputPort(contract.robot_state_port(arm)))
        builder.Connect(systems[f"{arm}_rcm_ik"].GetOutputPort("tip_pose"), recorder.GetInputPort(tip_pose_port(arm)))
        builder.Connect(systems[f"{arm}_safety_governor"].GetOutputPort("position_command"),
                        recorder.GetInputPort(contract.position_command_port(arm)))
        builder.Connect(ports[contract.logger_port(arm)], recorder.GetInputPort(contract.logger_port(arm)))
        builder.Connect(control["jaw_commands"][arm], recorder.GetInputPort(contract.jaw_command_port(arm)))
    builder.Connect(interlock.GetOutputPort("energy_command"), recorder.GetInputPort(contract.ENERGY_COMMAND))
    builder.Connect(interlock.GetOutputPort("decision"), recorder.GetInputPort("energy_decision"))
    builder.Connect(control["energy_request"], recorder.GetInputPort("energy_request"))
    if "stage_monitor" in systems:
        builder.Connect(systems["stage_monitor"].GetOutputPort("stages"), recorder.GetInputPort("stages"))
    builder.Connect(ports[contract.ENDOSCOPE_IMAGE], recorder.GetInputPort(contract.ENDOSCOPE_IMAGE))
    builder.Connect(ports[contract.PEDAL], recorder.GetInputPort(contract.PEDAL))
    systems["mcap_recorder"] = recorder


def _add_demonstration_collector(builder, period_s, ports, systems):
    from lapdrake.systems.sim.demonstration_collector import DemonstrationCollector
    collector = builder.AddNamedSystem("demonstration_collector", DemonstrationCollector(period_s))
    for arm in ARMS:
        builder.Connect(ports[contract.logger_port(arm)], collector.GetInputPort(contract.logger_port(arm)))
        if instrument_state_port(arm) in ports:  # the simulator's truth: absent on replay and hardware
            builder.Connect(ports[instrument_state_port(arm)], collector.GetInputPort(instrument_state_port(arm)))
    builder.Connect(ports[contract.PEDAL], collector.GetInputPort(contract.PEDAL))
    builder.Connect(ports[contract.ENDOSCOPE_IMAGE], collector.GetInputPort(contract.ENDOSCOPE_IMAGE))
    systems["demonstration_collector"] = collector
