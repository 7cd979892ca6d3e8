"""The simulated rig on the other side of the hardware diagram's wire (`lapdrake sim-driver`).

A separate process serves what the HardwareStation talks to on the rig, from the SimStation plant of a
simulation scenario (diagrams/sim.yaml), on the channels of a hardware scenario (diagrams/hardware.yaml):

- **each FR3** as drake-franka-driver presents it in position mode: `lcmt_panda_command` on the arm's
  command channel, taken by an ExpiringCommandLatch every command period *in order* (each command once,
  none skipped when two arrive between two samples, as the driver's 1 kHz loop sees every message), only
  from a command whose utime is within `station.expire_sec` of the sim-driver's clock (the driver's
  `--expire_sec`; otherwise the arm holds the last accepted one), into the SimStation's position command
  (the FR3's 1 kHz joint loop as implicit PD). PandaStatusSender → LcmPublisherSystem sends
  `lcmt_panda_status` every `status_period_s`
  (default: the plant's time step, 2 ms; the real driver sends at 1 kHz) stamped with the simulated
  time, with the accepted command as `joint_position_desired`;
- **the jaw actuators and the electrosurgical unit**: the HardwareCommandGate's `jaw_message`s
  (lcmt_robot_state, one joint) through the same expiry; energy falls back to off when no fresh
  command arrived for `expire_sec`;
- **the two instrument loggers** as BLE peripherals: each arm's InstrumentLoggerModel (the firmware
  model) sends every packet that reaches the host as a notification over the bus
  (SimulatedLoggerPeripheral, lapdrake.logger.ble_lcm), found by the station's address or name;
- **the endoscope** as an MJPEG stream on 127.0.0.1 only (lapdrake.hardware.mjpeg_server), which the
  station's OpenCV capture opens by URL (printed, and in the summary);
- **the StageMonitor**, so a hardware run is scored like a simulated one; when the sim-driver stops
  (its duration, a trocar violation, or SIGTERM/SIGINT) it writes the `lapdrake simulate` summary
  schema (`{"episodes": [...]}`, lapdrake.simulation.episode_summary) plus a `sim_driver` record.

Time base: the simulated rig runs slower than real time here (real-time factor 0.05–0.27), so it
publishes its simulated time (SimClockPublisher, `station.sim_clock_channel` of the hardware scenario)
and stamps everything with it; a hardware scenario with `station.clock: sim_driver` follows that clock
(lapdrake.hardware.clock.FollowedClock), so expiry here and staleness there are both in simulated
seconds. The simulator is held to at most real time (on a machine fast enough it is the wall clock), and
by default never more than 10 ms and a plant step ahead of the hardware diagram's reported progress (HardwarePacer: on these
machines the hardware diagram's Python can be the slower side).
What differs on the real rig: the diagram keeps the wall clock, drake-franka-driver compares utimes with
its own wall clock, the status comes at 1 kHz from libfranka, the loggers over BLE through bleak, the
endoscope from a capture card; nothing follows a published clock and nothing waits for the diagram.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import threading
import time

import numpy as np

from lapdrake import contract
from lapdrake.contract import ARMS, NUM_JOINTS, instrument_state_port
from lapdrake.episode_runner import run_chunks
from lapdrake.geometry import rcm_error
from lapdrake.hardware.lcm_url import make_lcm
from lapdrake.scenario import Scenario, ScenarioError
from lapdrake.stations.config import HardwareStation, SimStation


@dataclasses.dataclass
class SimDriverHandles:
    sim: object                      # SimStationHandles
    q0: dict
    placement: object                # lapdrake.stations.placement.Placement
    monitor: object                  # StageMonitor
    tally: object                    # EnergyTally
    latches: dict                    # "{arm}_position" / "{arm}_jaw" / "energy" -> ExpiringCommandLatch
    peripherals: dict                # arm -> SimulatedLoggerPeripheral
    stream: object = None            # MjpegServer or None


def logger_address(hardware: HardwareStation, arm: str) -> tuple[str, str]:
    """(address, name) a sim-driver logger advertises: the hardware scenario's, else SIM:<ARM> and
    lapdrake-<arm> (the names the station scans for when the scenario gives none)."""
    a = getattr(hardware, arm)
    return a.logger_address or f"SIM:{arm.upper()}", a.logger_name or f"lapdrake-{arm}"


def add_sim_driver(builder, scenario: Scenario, hardware: HardwareStation, lcm, seed: int,
                   status_period_s: float | None = None, stream=None, interface: bool = True,
                   in_order: bool = True) -> SimDriverHandles:
    """Adds the sim-driver (see the module docstring) to `builder`: the SimStation of `scenario`, seeded
    with `seed`, on `hardware`'s channels of `lcm`. `stream`: an MjpegServer for the endoscope (None: no
    stream). `interface`: add the LcmBusHandler (False when the builder has one for this bus). `in_order`:
    the latches take every command in order (default; False: the newest each period, which skips one
    of two commands that arrive between two samples — kept to measure what that costs)."""
    from drake import lcmt_panda_command, lcmt_panda_status, lcmt_robot_state
    from pydrake.manipulation import PandaCommandReceiver, PandaControlMode, PandaStatusSender
    from pydrake.systems.lcm import LcmPublisherSystem, LcmSubscriberSystem
    from pydrake.systems.primitives import ConstantVectorSource, Demultiplexer

    from lapdrake.builder import add_stage_monitor
    from lapdrake.hardware.lcm_tap import LcmTap
    from lapdrake.stations.placement import placement_of
    from lapdrake.stations.rig import resolve_rig
    from lapdrake.stations.sim_station import add_sim_station
    from lapdrake.systems.sim.endoscope_stream_publisher import EndoscopeStreamPublisher
    from lapdrake.systems.sim.energy_tally import EnergyTally
    from lapdrake.systems.sim.expiring_command_latch import ExpiringCommandLatch
    from lapdrake.systems.hardware.lcm_bus_handler import LcmBusHandler
    from lapdrake.systems.sim.sim_clock_publisher import SimClockPublisher
    from lapdrake.systems.sim.simulated_logger_peripheral import SimulatedLoggerPeripheral

    config = scenario.station
    if not isinstance(config, SimStation):
        raise ScenarioError(f"lapdrake sim-driver simulates a !SimStation scenario, not !{type(config).__name__}")
    if not config.appendix.enabled:
        raise ScenarioError("scenario key `station.appendix.enabled` is false: the sim-driver scores the "
                            "appendectomy and needs the appendix")
    status_period_s = float(status_period_s or config.time_step_s)
    rig = resolve_rig(scenario.rig)
    if interface:
        # Not Drake's LcmInterfaceSystem: its Python handlers would run without the GIL (LcmBusHandler).
        builder.AddNamedSystem("sim_driver_lcm_interface", LcmBusHandler(lcm))
    ports, sim = add_sim_station(builder, config, rig, seed)
    expire = hardware.expire_sec
    from lapdrake.logger.firmware_description import load_firmware
    try:  # the loggers send what the hardware scenario's firmware description says its firmware sends
        layout = load_firmware(hardware.logger_firmware)
    except (ValueError, FileNotFoundError) as e:
        raise ScenarioError(f"hardware scenario key `station.logger_firmware`: {e}") from None
    latches, peripherals = {}, {}
    zeros = builder.AddNamedSystem("sim_driver_zero_torque", ConstantVectorSource(np.zeros(NUM_JOINTS)))
    for arm in ARMS:
        a = getattr(hardware, arm)
        state = builder.AddNamedSystem(f"{arm}_measured_split", Demultiplexer([NUM_JOINTS, NUM_JOINTS]))
        builder.Connect(ports[contract.robot_state_port(arm)], state.get_input_port())
        if in_order:  # every command, in order (ExpiringCommandLatch.in_order): none skipped between samples
            latch = builder.AddNamedSystem(f"{arm}_command_expiry", ExpiringCommandLatch(
                LcmTap(lcm, a.command_channel, lcmt_panda_command, keep=8), NUM_JOINTS, sim.q0[arm],
                expire_sec=expire, period_s=config.command_period_s, in_order=True,
                extract=lambda m: m.joint_position if m.num_joint_position == NUM_JOINTS else []))
        else:  # the newest command each period, decoded by pydrake's PandaCommandReceiver
            subscriber = builder.AddNamedSystem(f"{arm}_command_subscriber", LcmSubscriberSystem.Make(
                a.command_channel, lcmt_panda_command, lcm, use_cpp_serializer=True))
            receiver = builder.AddNamedSystem(f"{arm}_panda_command_receiver",
                                              PandaCommandReceiver(NUM_JOINTS, PandaControlMode.kPosition))
            builder.Connect(subscriber.get_output_port(), receiver.get_message_input_port())
            builder.Connect(state.get_output_port(0), receiver.get_position_measured_input_port())
            latch = builder.AddNamedSystem(f"{arm}_command_expiry", ExpiringCommandLatch(
                LcmTap(lcm, a.command_channel, lcmt_panda_command), NUM_JOINTS, sim.q0[arm], expire_sec=expire,
                period_s=config.command_period_s))
            builder.Connect(receiver.get_commanded_position_output_port(), latch.GetInputPort("value"))
        builder.Connect(latch.GetOutputPort("command"), ports[contract.position_command_port(arm)])
        latches[f"{arm}_position"] = latch

        sender = builder.AddNamedSystem(f"{arm}_panda_status_sender", PandaStatusSender(NUM_JOINTS))
        builder.Connect(state.get_output_port(0), sender.GetInputPort("position_measured"))
        builder.Connect(state.get_output_port(1), sender.GetInputPort("velocity_measured"))
        builder.Connect(latch.GetOutputPort("command"), sender.GetInputPort("position_commanded"))
        builder.Connect(zeros.get_output_port(), sender.GetInputPort("torque_commanded"))
        publisher = builder.AddNamedSystem(f"{arm}_status_publisher", LcmPublisherSystem.Make(
            a.status_channel, lcmt_panda_status, lcm, publish_period=status_period_s, use_cpp_serializer=True))
        builder.Connect(sender.get_output_port(), publisher.get_input_port())

        jaw = builder.AddNamedSystem(f"{arm}_jaw_expiry", ExpiringCommandLatch(
            LcmTap(lcm, a.jaw_channel, lcmt_robot_state, keep=8), 1, [1.0], expire_sec=expire,
            period_s=config.command_period_s, extract=lambda m: m.joint_position[:1], in_order=in_order))
        builder.Connect(jaw.GetOutputPort("command"), ports[contract.jaw_command_port(arm)])
        latches[f"{arm}_jaw"] = jaw

        address, name = logger_address(hardware, arm)
        peripheral = builder.AddNamedSystem(f"{arm}_logger_peripheral", SimulatedLoggerPeripheral(
            lcm, address, name, period_s=config.logger_update_period_s, layout=layout))
        model = builder.GetSubsystemByName(f"{arm}_instrument_logger")
        builder.Connect(model.GetOutputPort("arrived_packets"), peripheral.GetInputPort("arrived_packets"))
        peripherals[arm] = peripheral

    energy = builder.AddNamedSystem("energy_expiry", ExpiringCommandLatch(
        LcmTap(lcm, hardware.energy_channel, lcmt_robot_state, keep=8), 1, [0.0], expire_sec=expire,
        period_s=config.command_period_s, extract=lambda m: m.joint_position[:1], fallback_after_s=expire,
        in_order=in_order))
    builder.Connect(energy.GetOutputPort("command"), ports[contract.ENERGY_COMMAND])
    latches["energy"] = energy
    builder.AddNamedSystem("sim_clock_publisher", SimClockPublisher(lcm, hardware.sim_clock_channel, status_period_s))
    monitor = add_stage_monitor(builder, scenario, sim, ports)
    tally = builder.AddNamedSystem("energy_tally", EnergyTally(scenario.control.interlock.jaw_closed_max))
    builder.Connect(ports["energy_state"], tally.GetInputPort("energy_state"))
    builder.Connect(ports[instrument_state_port("right")], tally.GetInputPort("cutting_instrument_state"))
    if stream is not None:
        builder.AddNamedSystem("endoscope_stream", EndoscopeStreamPublisher(stream, 0.5 / config.camera.rate_hz))
        builder.Connect(ports[contract.ENDOSCOPE_IMAGE], builder.GetSubsystemByName("endoscope_stream").get_input_port())
    return SimDriverHandles(sim=sim, q0=sim.q0, placement=placement_of(config, sim.scene, sim.appendix, sim.q0),
                            monitor=monitor, tally=tally, latches=latches, peripherals=peripherals, stream=stream)


def sim_driver_report(handles: SimDriverHandles, root_context) -> dict:
    """What went over the wire, from the sim-driver's side: per latch the accepted and expired commands
    and their ages on the sim clock (median, p99); per logger the notifications sent; the frames streamed."""
    out = {"commands": {}, "loggers": {arm: {"notifications": p.sent} for arm, p in handles.peripherals.items()}}
    for name, latch in handles.latches.items():
        r = latch.GetOutputPort("report").Eval(latch.GetMyContextFromRoot(root_context))
        ages = np.asarray(r.ages_s, float)
        out["commands"][name] = {"accepted": r.accepted, "expired": r.expired,
                                 "age_median_s": float(np.median(ages)) if ages.size else None,
                                 "age_p99_s": float(np.percentile(ages, 99)) if ages.size else None}
    out["endoscope_frames"] = handles.stream.frames if handles.stream is not None else 0
    out["endoscope_url"] = handles.stream.url if handles.stream is not None else ""
    return out


def episode_of(handles: SimDriverHandles, root_context, seed: int, wall_s: float, ended_by: str) -> dict:
    """The `episodes[i]` summary of the run so far (lapdrake.simulation's schema)."""
    from lapdrake.simulation import episode_summary
    tally = handles.tally.GetOutputPort("tally").Eval(handles.tally.GetMyContextFromRoot(root_context))
    energy = {"granted_s": float(tally[0]), "granted_with_jaw_open_s": float(tally[1]),
              "denials": {}}  # the interlock decides on the hardware diagram's side (its summary has them)
    monitor_context = handles.monitor.GetMyContextFromRoot(root_context)
    return episode_summary(lambda name: handles.monitor.GetOutputPort(name).Eval(monitor_context), seed,
                           root_context.get_time(), wall_s, ended_by, energy)


class HardwarePacer:
    """Keeps the simulated rig from outrunning the hardware diagram that drives it (see run_sim_driver).

    The hardware diagram reports its time on the followed clock as it advances
    (HARDWARE_PROGRESS_CHANNEL, lapdrake.stations.hardware_station.advance_to). `wait(t)` handles the bus
    until that is within `ahead_s` of the simulated time t, repeating the clock's time every `heartbeat_s`
    meanwhile (the followed clock then knows the sim-driver is alive and paused, not gone) — unless no
    report has come for `timeout_s`
    of host time (no hardware diagram yet, or it is gone), when the rig runs free, as a robot's world
    would. (The commands cannot be the measure: a diagram lagging its clock sends none.)"""

    def __init__(self, lcm, clock_channel: str, ahead_s: float = 0.01, timeout_s: float = 3.0,
                 heartbeat_s: float = 0.1):
        from drake import lcmt_header
        from lapdrake.hardware.clock import HARDWARE_PROGRESS_CHANNEL
        from lapdrake.hardware.lcm_tap import LcmTap
        self._lcm, self._clock_channel = lcm, clock_channel
        self.ahead_s, self.timeout_s, self.heartbeat_s = float(ahead_s), float(timeout_s), float(heartbeat_s)
        self._tap = LcmTap(lcm, HARDWARE_PROGRESS_CHANNEL, lcmt_header, clock=time.monotonic)
        self.waited_s = 0.0

    def _heartbeat(self, t: float):
        """The clock, repeated while paused: the sim-driver is alive, its time has not moved."""
        from drake import lcmt_header
        m = lcmt_header()
        m.utime = int(round(t * 1e6))
        m.frame_name = "lapdrake_sim_driver"
        self._lcm.Publish(self._clock_channel, m.encode())

    def hardware_progress_s(self) -> float | None:
        """The hardware diagram's newest reported time on the followed clock (None before its first)."""
        newest = self._tap.newest()
        return newest[2].utime * 1e-6 if newest is not None else None

    def wait(self, t: float):
        start = beat = time.monotonic()
        while True:
            newest = self._tap.newest()
            if (newest is None or time.monotonic() - newest[1] > self.timeout_s
                    or newest[2].utime * 1e-6 >= t - self.ahead_s):
                break
            self._lcm.HandleSubscriptions(1)
            if time.monotonic() - beat >= self.heartbeat_s:
                self._heartbeat(t)
                beat = time.monotonic()
        self.waited_s += time.monotonic() - start


def run_sim_driver(scenario: Scenario, hardware: HardwareStation, duration_s: float | None = None,
                   seed: int | None = None, stream_endoscope: bool = True, stop: threading.Event | None = None,
                   out="stdout", status_every_s: float = 10.0, endoscope_port: int = 0,
                   pace_to_hardware: bool = True) -> dict:
    """Serves the simulated rig (the module docstring) on `hardware.lcm_url` until `duration_s` of
    simulated time, a trocar violation or `stop` is set; returns the summary (`episodes`, `sim_driver`,
    `placement`). Prints "sim-driver serving ..." once it serves, the placement JSON, and a status line
    every `status_every_s` of host time.

    `pace_to_hardware`: while the hardware diagram reports its progress, the rig never runs more than
    10 ms (and a plant step) of simulated time ahead of it (HardwarePacer): on these two shared cores the
    hardware diagram's Python can be the slower side, and a diagram lagging its (followed) clock skips
    its commands, which on the rig would mean a host too slow for the robot — a fact about the host
    that the wall-clock tests measure, not one this test should invent. With it off (`--free-run`) the
    rig's time runs regardless of the hardware, as a real robot's does."""
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from lapdrake.systems.sim.stage_monitor import STAGES

    if hardware.lcm_url == "memq://":
        raise ScenarioError("the hardware scenario's `station.lcm_url` is memq://, which reaches no other "
                            "process: give the sim-driver a UDP URL (only inside a private network namespace)")
    seed = scenario.seed if seed is None else int(seed)
    duration_s = scenario.duration_s if duration_s is None else float(duration_s)
    if out == "stdout":
        out = sys.stdout
    say = (lambda line: print(line, file=out, flush=True)) if out is not None else (lambda line: None)
    lcm = make_lcm(hardware.lcm_url, hardware.lcm_open)  # ttl=0 unless the scenario opens it (lcm_url)
    stream = None
    if stream_endoscope and scenario.station.camera.enabled:
        from lapdrake.hardware.mjpeg_server import MjpegServer
        stream = MjpegServer(port=endoscope_port)
    stop = stop or threading.Event()
    ended_by, wall0 = "interrupted", time.perf_counter()
    try:
        builder = DiagramBuilder()
        handles = add_sim_driver(builder, scenario, hardware, lcm, seed, stream=stream)
        diagram = builder.Build()
        diagram.set_name("lapdrake_sim_driver")
        simulator = Simulator(diagram)
        simulator.set_target_realtime_rate(1.0)  # never faster than the wall clock
        context = simulator.get_context()
        monitor_context = handles.monitor.GetMyContextFromRoot(context)
        simulator.Initialize()
        say(f"placement: {handles.placement.to_json()}")
        if stream is not None:
            say(f"endoscope: {stream.url}")
        say(f"sim-driver serving {[getattr(hardware, a).command_channel for a in ARMS]} on "
            f"{hardware.lcm_url or 'the default LCM URL'}, clock on {hardware.sim_clock_channel}, seed {seed}")
        pacer = HardwarePacer(lcm, hardware.sim_clock_channel) if pace_to_hardware else None
        # Paced: one plant step at a time (the rig then leads the hardware by at most 10 ms + a step, well
        # inside the gate's lag bound of expire_sec / 2); free: chunks of 20 ms.
        step_s = scenario.station.time_step_s if pacer is not None else 0.02
        wall0 = time.perf_counter()
        next_status = wall0 + status_every_s
        rcm_peak = {arm: {"mm": 0.0, "at_s": None, "hardware_progress_s": None} for arm in ARMS}
        startup_trace = []
        window = {"next": 0.0, "accepted": {}, "periods": 0, "not_one": []}
        # What the diagnostics below read each step, looked up once.
        latches = {arm: (handles.latches[f"{arm}_position"],
                         handles.latches[f"{arm}_position"].GetMyContextFromRoot(context)) for arm in ARMS}
        splits = {arm: simulator.get_system().GetSubsystemByName(f"{arm}_measured_split") for arm in ARMS}
        split_contexts = {arm: splits[arm].GetMyContextFromRoot(context) for arm in ARMS}

        def accepted(arm) -> int:
            latch, latch_context = latches[arm]
            return latch.GetOutputPort("report").Eval(latch_context).accepted

        def advance(t):  # paced: never more than a step ahead of the hardware diagram's progress
            if pacer is not None:
                pacer.wait(context.get_time())
            return simulator.AdvanceTo(t)

        def after_step(_t, _wall_s):
            nonlocal next_status
            if stop.is_set():
                return "stopped"
            stages = handles.monitor.GetOutputPort("stages").Eval(monitor_context)
            rcm = handles.monitor.GetOutputPort("max_rcm_error").Eval(monitor_context)
            progress_s = pacer.hardware_progress_s() if pacer is not None else None
            for i, arm in enumerate(ARMS):  # when each arm's peak RCM error was reached, and where the hardware was
                if rcm[i] > rcm_peak[arm]["mm"] * 1e-3 + 1e-7:
                    rcm_peak[arm] = {"mm": float(rcm[i] * 1e3), "at_s": context.get_time(),
                                     "hardware_progress_s": progress_s}
            if progress_s is not None and len(startup_trace) < 1500:
                # The hand-over's trace: each step of the first 3 s after the hardware diagram's first
                # report — its progress, each arm's RCM error now (mm) and the commands each latch took.
                if not startup_trace or context.get_time() - startup_trace[0][0] < 3.0:
                    poses = handles.monitor.get_input_port(0).Eval(monitor_context)
                    row = [context.get_time(), progress_s]
                    for arm in ARMS:
                        X = handles.monitor.tip_pose(monitor_context, arm, poses)
                        row.append(1e3 * rcm_error(handles.monitor.trocar(arm), X.translation(), X.rotation().col(2)))
                    row += [accepted(arm) for arm in ARMS]
                    for arm in ARMS:  # the command each latch holds, and the arm's measured q
                        latch, latch_context = latches[arm]
                        row.append(latch.GetOutputPort("command").Eval(latch_context).tolist())
                        row.append(splits[arm].get_input_port().Eval(split_contexts[arm])[:NUM_JOINTS].tolist())
                    startup_trace.append(row)
            if progress_s is not None and context.get_time() >= window["next"] - 1e-9:
                # Commands each position latch took per command period (10 ms): a period with 0 or 2 is
                # a command the rig held for two periods or took two of (jitter on the wire).
                counts = []
                for arm in ARMS:
                    n = accepted(arm)
                    counts.append(n - window["accepted"].get(arm, n))
                    window["accepted"][arm] = n
                window["next"] = context.get_time() + hardware.command_period_s
                window["periods"] += 1
                if any(c != 1 for c in counts) and len(window["not_one"]) < 1000:
                    window["not_one"].append([round(context.get_time(), 4), *counts])
            if stages[STAGES.index("trocar_violation")] > 0.5:
                return "trocar violation"
            if time.perf_counter() >= next_status:
                wall = time.perf_counter() - wall0
                done = [s for s, v in zip(STAGES, stages) if v > 0.5]
                say(f"sim t={context.get_time():6.2f} s rtf={context.get_time() / wall:.3f} "
                    f"stages={','.join(done) or '-'}")
                next_status += status_every_s
            return None

        # Drake stopping the plant ends the run as "simulator error: …", reported as far as it got.
        ended_by = run_chunks(simulator, duration_s, chunk_s=step_s, advance=advance, on_chunk=after_step,
                              catch_interrupt=False).ended_by
        wall = time.perf_counter() - wall0
        report = sim_driver_report(handles, context)
        report["waited_for_hardware_s"] = pacer.waited_s if pacer is not None else 0.0
        # Each arm's peak RCM error, when (sim time), and the hardware diagram's reported progress then
        # (on the same clock; None: it had not reported yet, or the run is free): a peak after the
        # hardware stopped reporting is the held rig's, not the wire's.
        report["rcm_peak"] = rcm_peak
        report["command_periods"] = {"periods": window["periods"], "not_one": window["not_one"],
                                     "columns": ["t_s", "left_accepted", "right_accepted"]}
        report["handover_trace"] = {"columns": ["t_s", "hardware_progress_s", "left_rcm_mm", "right_rcm_mm",
                                                "left_accepted", "right_accepted", "left_command", "left_q",
                                                "right_command", "right_q"], "rows": startup_trace}
        return {"episodes": [episode_of(handles, context, seed, wall, ended_by)],
                "sim_driver": report,
                "placement": json.loads(handles.placement.to_json())}
    finally:
        if stream is not None:
            stream.close()
