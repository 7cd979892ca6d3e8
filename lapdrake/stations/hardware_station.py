"""HardwareStation: two FR3s over LCM, the loggers over BLE, the endoscope, the console (docs/design.md §1, §8).

The station port contract is the same as the simulator's and the replay's (lapdrake.contract); here is
where each port comes from on the rig:

- `{arm}_robot_state` — drake-franka-driver's `lcmt_panda_status` on the arm's status channel,
  decoded by pydrake's PandaStatusReceiver (an LcmSubscriberSystem with the C++ serializer), gated by a
  PandaStatusMonitor watching the same messages (through an LcmTap): NaN (the contract's "unknown") while the stream is
  missing, silent past `status_stale_after_s`, non-finite, or its utime jumps.
- `{arm}_position_command`, `{arm}_jaw_command`, `energy_command` — through the HardwareCommandGate:
  `lcmt_panda_command` in position mode through pydrake's PandaCommandSender, stamped with the wall
  clock; the jaws and the energy command as `lcmt_robot_state` messages on their own channels.
- `{arm}_logger` — the instrument loggers over BLE (lapdrake.logger.ble_link, one asyncio thread),
  drained by a LoggerLinkSource; the measured jaw is the logger's Hall channel, as in simulation.
- `endoscope_image` — OpenCV capture on its own thread (lapdrake.hardware.capture), 320×192.
- `pedal`, `operator_enable` — the console's keys (lapdrake.hardware.operator_input); `armed` — the
  key switch, and nothing holding: any unhealthy stream (arm status, logger, camera), a take-over or an
  e-stop holds the arms at their last command and disarms energy.

Channel defaults are drake-franka-driver's flags, as read in its `franka-driver/franka_driver.cc`
(`--lcm_command_channel=PANDA_COMMAND`, `--lcm_status_channel=PANDA_STATUS`, `--expire_sec=0.1`; its
default `--control_mode` is velocity, so run it with `--control_mode=position`), suffixed
`_LEFT`/`_RIGHT` for one driver per arm. In position mode that driver low-pass filters (30 Hz) and
rate-limits the commanded position, and on an expired command leaves the arm at the last one.

Time: the diagram runs against the wall clock (`Simulator.set_target_realtime_rate(1)`), its time
starting at 0 at the station's HostClock epoch; every host stamp uses that clock, and command utimes
are the wall clock itself (see HardwareCommandGate). Against `lapdrake sim-driver` (`clock: sim_driver`)
the clock is a FollowedClock of the simulated time it publishes, the diagram is paced by `advance_to`
instead of a real-time rate, and every bound is in simulated seconds (lapdrake.sim_driver). Extra (non-contract) outputs: `{arm}_torque_external`
(Drake's sign), `{arm}_status_report`, `logger_report`, `hardware_report` (the gate's), `hold`.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Multiplexer

from lapdrake import contract
from lapdrake.contract import ARMS, NUM_JOINTS
from lapdrake.hardware.clock import HostClock
from lapdrake.stations.config import HardwareStation
from lapdrake.contract import ScenarioError
from lapdrake.stations.rig import Rig


@dataclasses.dataclass
class HardwareIo:
    """What a HardwareStation talks through, made from its config (`make_hardware_io`) or by a test.

    lcm: a DrakeLcm; clock: the station's HostClock; links: arm → lapdrake.logger.ble_link.LoggerLink;
    grabber: an EndoscopeGrabber or None; operator: an OperatorInput; peripherals: the simulated BLE
    peripherals when the transport is simulated (fault injection)."""

    lcm: object
    clock: HostClock
    links: dict
    grabber: object = None
    operator: object = None
    peripherals: dict = dataclasses.field(default_factory=dict)
    ble_thread: object = None
    dry_run: bool = False        # connect and measure; send no command at all

    def start(self):
        """Starts the BLE thread and the capture thread (after the clock's epoch is set)."""
        from lapdrake.logger.ble_link import BleLoggerThread
        self.ble_thread = BleLoggerThread(self.links).start()
        if self.grabber is not None:
            self.grabber.start()
        if hasattr(self.operator, "start"):
            self.operator.start()  # the terminal's keys
        return self

    def close(self):
        if self.ble_thread is not None:
            self.ble_thread.stop()
            self.ble_thread = None
        if self.grabber is not None:
            self.grabber.stop()


def make_hardware_io(config: HardwareStation, rig: Rig, *, duration_s: float = 60.0, lcm=None, clock=None,
                     transport=None, operator=None) -> HardwareIo:
    """The LCM bus, BLE links, capture and keys a HardwareStation config names (anything given is used
    instead). A simulated logger transport replays the firmware model of the rig's logger generation."""
    from lapdrake.hardware.lcm_url import make_lcm
    from lapdrake.hardware.operator_input import ScriptedKeys, TerminalKeys
    from lapdrake.logger.ble_link import BleakTransport, LinkParams, LoggerLink
    from lapdrake.logger.firmware_description import load_firmware

    try:
        layout = load_firmware(config.logger_firmware)
    except (ValueError, FileNotFoundError) as e:
        raise ScenarioError(f"scenario key `station.logger_firmware`: {e}") from None
    if lcm is None:
        lcm = make_lcm(config.lcm_url, config.lcm_open)
    if clock is None and config.clock == "sim_driver":
        from lapdrake.hardware.clock import FollowedClock
        clock = FollowedClock(lcm, config.sim_clock_channel, lost_after_s=config.clock_lost_after_s)
    clock = clock or HostClock()
    peripherals = {}
    if transport is None:
        if config.logger_transport == "bleak":
            transport = BleakTransport(layout.firmware.service_uuid)
        elif config.logger_transport == "sim_driver":
            from lapdrake.logger.ble_lcm import LcmBleTransport
            transport = LcmBleTransport(lcm, now=clock.wall_s)  # never steps back at the clock's restart
        elif config.logger_transport == "simulated":
            from lapdrake.logger.ble_fake import FakeBleTransport, FakePeripheral, firmware_payloads
            for i, arm in enumerate(ARMS):
                offsets, payloads = firmware_payloads(rig.logger_generation, duration_s + 5.0, seed=11 + i,
                                                      layout=layout)
                a = getattr(config, arm)
                peripherals[arm] = FakePeripheral(a.logger_address or f"SIM:{arm.upper()}",
                                                  a.logger_name or f"lapdrake-{arm}", offsets, payloads,
                                                  characteristic_uuid=layout.firmware.characteristic_uuid)
            transport = FakeBleTransport(peripherals.values())
        else:
            raise ScenarioError(f"scenario key `station.logger_transport` = {config.logger_transport!r} must be "
                                "'bleak', 'simulated' or 'sim_driver'")
    links = {}
    for arm in ARMS:
        a = getattr(config, arm)
        address = a.logger_address or (f"SIM:{arm.upper()}" if peripherals else "")
        name = a.logger_name or (f"lapdrake-{arm}" if config.logger_transport == "sim_driver" else "")
        if not (address or name):
            raise ScenarioError(f"scenario key `station.{arm}.logger_address`: give the {arm} logger's BLE "
                                "address or name")
        links[arm] = LoggerLink(LinkParams(address=address, name=name,
                                           characteristic_uuid=config.logger_characteristic_uuid,
                                           layout=layout),
                                transport, clock.now)
    grabber = None
    if config.capture_device:
        from lapdrake.hardware.capture import EndoscopeGrabber
        grabber = EndoscopeGrabber(config.capture_device, clock.now)
    if operator is None and config.operator_input == "evdev":
        import sys
        from lapdrake.hardware.evdev_input import EvdevKeys
        ev = config.evdev
        keyboard = TerminalKeys(clock.now) if sys.stdin.isatty() else None  # the toggles; never the dead-man
        operator = EvdevKeys(ev.device, clock.now, ev.dead_man_code, ev.pedal_code, ev.arm_code,
                             ev.next_phase_code, ev.take_over_code, ev.estop_code, keyboard=keyboard)
    if operator is None:
        operator = TerminalKeys(clock.now) if config.operator_input == "terminal" else ScriptedKeys()
    return HardwareIo(lcm=lcm, clock=clock, links=links, grabber=grabber, operator=operator,
                      peripherals=peripherals)


@dataclasses.dataclass
class HardwareHandles:
    io: HardwareIo
    gate: object
    monitors: dict
    loggers: object
    camera: object
    console: object


def make_hardware_station(config: HardwareStation, rig: Rig, io: HardwareIo):
    """The HardwareStation diagram (contract ports plus the extras in the module docstring) and its
    handles. Nothing is sent or received until the diagram runs and `io.start()` was called."""
    from drake import lcmt_panda_status
    from pydrake.manipulation import PandaStatusReceiver
    from pydrake.systems.lcm import LcmSubscriberSystem

    from lapdrake.hardware.lcm_tap import LcmTap
    from lapdrake.systems.hardware.endoscope_grabber_source import EndoscopeGrabberSource
    from lapdrake.systems.hardware.hardware_command_gate import STREAMS, HardwareCommandGate
    from lapdrake.systems.hardware.lcm_bus_handler import LcmBusHandler
    from lapdrake.systems.hardware.logger_link_source import LoggerLinkSource
    from lapdrake.systems.hardware.operator_console import OperatorConsole
    from lapdrake.systems.hardware.panda_status_monitor import PandaStatusMonitor

    b = DiagramBuilder()
    # Not Drake's LcmInterfaceSystem: its Python handlers would run without the GIL (LcmBusHandler).
    b.AddNamedSystem("lcm_interface", LcmBusHandler(io.lcm))
    monitors = {}
    for arm in ARMS:
        channel = getattr(config, arm).status_channel
        cpp = b.AddNamedSystem(f"{arm}_status_subscriber", LcmSubscriberSystem.Make(
            channel, lcmt_panda_status, io.lcm, use_cpp_serializer=True))
        receiver = b.AddNamedSystem(f"{arm}_panda_status_receiver", PandaStatusReceiver(NUM_JOINTS))
        b.Connect(cpp.get_output_port(), receiver.get_input_port())
        monitor = b.AddNamedSystem(f"{arm}_status_monitor", PandaStatusMonitor(
            LcmTap(io.lcm, channel, lcmt_panda_status), period_s=config.status_period_s, stale_after_s=config.status_stale_after_s,
            recover_after_s=config.recover_after_s, wall=io.clock.wall_s))
        for name in ("position_measured", "velocity_measured", "torque_external"):
            b.Connect(receiver.GetOutputPort(name), monitor.GetInputPort(name))
        monitors[arm] = monitor

    loggers = b.AddNamedSystem("logger_link_source", LoggerLinkSource(
        io.links, generation=rig.logger_generation, buffer_s=config.logger_buffer_s,
        stale_after_s=config.logger_stale_after_s, now=io.clock.now))
    camera = b.AddNamedSystem("endoscope_grabber_source", EndoscopeGrabberSource(
        io.grabber, stale_after_s=config.camera_stale_after_s, now=io.clock.now))
    console = b.AddNamedSystem("operator_console", OperatorConsole(io.operator))
    gate = b.AddNamedSystem("hardware_command_gate", HardwareCommandGate(
        io.lcm, io.clock, {arm: getattr(config, arm).command_channel for arm in ARMS},
        {arm: getattr(config, arm).jaw_channel for arm in ARMS}, config.energy_channel,
        period_s=config.command_period_s, resume_rate_rad_s=config.resume_rate_rad_s,
        max_lag_s=0.5 * config.expire_sec, send_commands=not io.dry_run))
    health = b.AddNamedSystem("stream_health", Multiplexer([1, 1, 2, 1]))
    assert len(STREAMS) == 5
    b.Connect(monitors["left"].GetOutputPort("healthy"), health.get_input_port(0))
    b.Connect(monitors["right"].GetOutputPort("healthy"), health.get_input_port(1))
    b.Connect(loggers.GetOutputPort("logger_healthy"), health.get_input_port(2))
    b.Connect(camera.GetOutputPort("endoscope_healthy"), health.get_input_port(3))
    b.Connect(health.get_output_port(), gate.GetInputPort("stream_healthy"))
    b.Connect(console.GetOutputPort("operator"), gate.GetInputPort("operator"))

    b.ExportOutput(camera.GetOutputPort(contract.ENDOSCOPE_IMAGE), contract.ENDOSCOPE_IMAGE)
    for arm in ARMS:
        b.ExportOutput(loggers.GetOutputPort(contract.logger_port(arm)), contract.logger_port(arm))
    for arm in ARMS:
        b.ExportOutput(monitors[arm].GetOutputPort("robot_state"), contract.robot_state_port(arm))
        b.Connect(monitors[arm].GetOutputPort("robot_state"), gate.GetInputPort(f"{arm}_robot_state"))
    b.ExportOutput(console.GetOutputPort(contract.PEDAL), contract.PEDAL)
    b.ExportOutput(gate.GetOutputPort("armed"), contract.ARMED)
    b.ExportOutput(console.GetOutputPort(contract.OPERATOR_ENABLE), contract.OPERATOR_ENABLE)
    for arm in ARMS:
        b.ExportInput(gate.GetInputPort(contract.position_command_port(arm)), contract.position_command_port(arm))
        b.ExportInput(gate.GetInputPort(contract.jaw_command_port(arm)), contract.jaw_command_port(arm))
    b.ExportInput(gate.GetInputPort(contract.ENERGY_COMMAND), contract.ENERGY_COMMAND)
    # Beyond the contract (no control-stack system reads these).
    for arm in ARMS:
        b.ExportOutput(monitors[arm].GetOutputPort("torque_external"), f"{arm}_torque_external")
        b.ExportOutput(monitors[arm].GetOutputPort("report"), f"{arm}_status_report")
    b.ExportOutput(loggers.GetOutputPort("logger_report"), "logger_report")
    b.ExportOutput(gate.GetOutputPort("report"), "hardware_report")
    b.ExportOutput(gate.GetOutputPort("hold"), "hold")
    diagram = b.Build()
    diagram.set_name("hardware_station")
    return diagram, HardwareHandles(io=io, gate=gate, monitors=monitors, loggers=loggers, camera=camera,
                                    console=console)


def simulated_driver_start(scenario) -> dict:
    """arm → the joint positions a simulated driver starts from: the SimStation's start pose for this
    rig (the instruments through their trocars, pointing at the default appendix), a stand-in for the
    surgeon placing the instruments."""
    from lapdrake.stations.config import SimStation
    from lapdrake.stations.rig import resolve_rig
    from lapdrake.stations.sim_station import start_configuration

    sim = SimStation()
    site = np.asarray(sim.appendix.base_xyz, float) + np.array([0.5 * sim.appendix.length_m, 0.0, 0.0])
    return start_configuration(sim, resolve_rig(scenario.rig), site)


def add_simulated_drivers(builder: DiagramBuilder, config: HardwareStation, io: HardwareIo, q0: dict,
                          faults: dict | None = None, period_s: float = 0.01) -> dict:
    """Adds a SimulatedFrankaDriver per arm on the station's bus (the other side of the wire, in the same
    process: `memq://`). faults: arm → SimulatedFrankaDriver faults. Returns arm → driver."""
    from drake import lcmt_panda_command
    from lapdrake.hardware.lcm_tap import LcmTap
    from lapdrake.systems.sim.simulated_franka_driver import SimulatedFrankaDriver

    drivers = {}
    for arm in ARMS:
        a = getattr(config, arm)
        driver = builder.AddNamedSystem(f"sim_driver_{arm}", SimulatedFrankaDriver(
            io.lcm, LcmTap(io.lcm, a.command_channel, lcmt_panda_command), a.status_channel, q0[arm],
            io.clock, period_s=period_s, expire_sec=config.expire_sec, faults=(faults or {}).get(arm, ())))
        drivers[arm] = driver
    return drivers


def start_on_wall_clock(diagram, io: HardwareIo, clock_timeout_s: float = 30.0):
    """A Simulator for a hardware diagram, started on the wall clock: the clock's epoch is now, the I/O
    threads start, the diagram's time starts at the clock's reading (so the time the threads took to
    start is not a lag it carries), real-time rate 1. Returns the initialized Simulator.

    On a FollowedClock (station.clock: sim_driver) it first waits up to `clock_timeout_s` (host) for the
    sim-driver's clock, handles the bus for a moment (FollowedClock.settle: what the bus kept while the
    diagram was built is old), and the Simulator keeps no real-time rate: `advance_to` paces it."""
    from pydrake.systems.analysis import Simulator
    simulator = Simulator(diagram)
    if getattr(io.clock, "followed", False):
        if not io.clock.wait_started(clock_timeout_s):
            raise ScenarioError(f"no sim-driver clock on `{io.clock.channel}` after {clock_timeout_s:.0f} s: "
                                "is `lapdrake sim-driver` running on the same LCM URL?")
        io.clock.settle()  # the bus's backlog handled: the clock's newest stamp is the present
    else:
        simulator.set_target_realtime_rate(1.0)
    io.clock.restart()
    io.start()
    simulator.get_mutable_context().SetTime(io.clock.now())
    if getattr(io.clock, "followed", False):
        io.clock.report_progress(simulator.get_context().get_time())  # the sim-driver waits from now on
    simulator.Initialize()
    return simulator


def advance_to(simulator, io: HardwareIo, t: float, max_step_s: float = 0.01, stop_when_lost: bool = False):
    """Advances a hardware diagram to time t on its clock. On the wall clock the Simulator's real-time
    rate paces it. On a FollowedClock the diagram never runs ahead of the clock: it advances in steps of
    at most `max_step_s` to the clock's reading, and while the clock has not moved on it handles the bus
    (which is what moves it), so the diagram keeps the sim-driver's time as it would keep the wall; after
    each step it reports its progress (FollowedClock.report_progress) for the sim-driver's pacer."""
    if not getattr(io.clock, "followed", False):
        return simulator.AdvanceTo(t)
    context = simulator.get_context()
    while context.get_time() < t - 1e-9:
        if stop_when_lost and io.clock.lost():
            return
        target = min(t, io.clock.now(), context.get_time() + max_step_s)
        if target - context.get_time() >= 1e-4 or target >= t - 1e-9:
            simulator.AdvanceTo(max(target, context.get_time()))
            io.clock.report_progress(context.get_time())
        else:
            io.lcm.HandleSubscriptions(1)  # waits up to 1 ms for the next message (the clock's, among others)
