"""The HardwareStation against simulated FR3 drivers on the other side of LCM (`memq://`, one process),
simulated BLE loggers through a transport at bleak's interface, a video file as the endoscope and a
scripted console. These runs are on the wall clock (real-time rate 1), a few seconds each."""

import dataclasses

import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from lapdrake import contract
from lapdrake.builder import build_diagram
from lapdrake.hardware.operator_input import ScriptedKeys
from lapdrake.resources import diagram_file
from lapdrake.scenario import load_scenario
from lapdrake.stations.hardware_station import make_hardware_io, start_on_wall_clock
from lapdrake.stations.rig import resolve_rig
from lapdrake.systems.control.energy_interlock import EnergyInterlock, EnergyInterlockParams, InterlockReason
from lapdrake.systems.hardware.operator_console import OperatorConsole
from lapdrake.systems.hardware.panda_status_monitor import PandaStatusMonitor, StreamFault
from tests.test_station_contract import control_wiring, non_contract_wires


def hardware_scenario(**station):
    s = load_scenario(diagram_file("hardware.yaml"))
    s.station.operator_input = "scripted"
    # A loaded two-core test machine lags the wall clock by up to ~0.2 s (load 4–5 seen): with the
    # drivers' 0.1 s expiry most commands would rightly not be sent. The logic is the same at 0.5 s.
    s.station.expire_sec = 0.5
    s.station = dataclasses.replace(s.station, **station)
    return s


def armed_and_held(t1=10.0):
    """The console: key switch armed at 0.1 s, the dead-man held from 0.2 s to t1."""
    return ScriptedKeys([(0.1, "a")] + ScriptedKeys.held(" ", 0.2, t1))


@pytest.fixture
def video(tmp_path):
    path = tmp_path / "endoscope.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 384))
    for i in range(600):  # 20 s at 30 Hz
        frame = np.full((384, 640, 3), i % 255, np.uint8)
        writer.write(frame)
    writer.release()
    return str(path)




class Run:
    def __init__(self, scenario, keys, faults=None):
        self.io = make_hardware_io(scenario.station, resolve_rig(scenario.rig), duration_s=scenario.duration_s,
                                   lcm=DrakeLcm("memq://"), operator=keys)
        self.built = build_diagram(scenario, hardware_io=self.io, simulated_drivers=faults or {})
        self.station = self.built.systems["station"]

    def __enter__(self):
        self.sim = start_on_wall_clock(self.built.diagram, self.io)
        return self

    def __exit__(self, *exc):
        self.io.close()

    def advance(self, t):
        self.sim.AdvanceTo(t)
        return self

    def out(self, name, system=None):
        system = system or self.station
        return system.GetOutputPort(name).Eval(system.GetMyContextFromRoot(self.sim.get_context()))

    def driver(self, arm):
        return self.out("driver_report", self.built.simulated_drivers[arm])

    def driver_q(self, arm):
        return np.asarray(self.out("position", self.built.simulated_drivers[arm]))[:7]


@pytest.mark.parametrize("driver", ["none", "policy"])
def test_the_hardware_station_gets_the_identical_control_stack_through_contract_ports(driver, tiny_checkpoint):
    sim = load_scenario(diagram_file("sim.yaml"))
    sim.station.camera.enabled = False
    hw = hardware_scenario()
    for s in (sim, hw):
        s.control.driver, s.control.phase_source = driver, "manual"
        if driver == "policy":
            s.control.policy_checkpoint = str(tiny_checkpoint)
    io = make_hardware_io(hw.station, resolve_rig(hw.rig), duration_s=1.0, lcm=DrakeLcm("memq://"),
                          operator=ScriptedKeys())
    a, b = build_diagram(sim, seed=0), build_diagram(hw, hardware_io=io)
    assert a.control_systems == b.control_systems
    assert control_wiring(a) == control_wiring(b)
    assert non_contract_wires(b) == []
    station = b.systems["station"]
    outputs = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    inputs = {station.get_input_port(i).get_name() for i in range(station.num_input_ports())}
    assert set(contract.station_outputs()) <= outputs and set(contract.station_inputs()) == inputs


def test_status_reaches_the_state_ports_and_commands_reach_the_driver_with_fresh_utime(video):
    with Run(hardware_scenario(capture_device=video), armed_and_held()) as run:
        run.advance(1.5)
        for arm in contract.ARMS:
            x = np.asarray(run.out(contract.robot_state_port(arm)))
            # The newest status: the arm creeps (the IK's posture term), one 10 ms message behind.
            np.testing.assert_allclose(x[:7], run.driver_q(arm), atol=1e-4)
            report = run.driver(arm)
            # Commands at 100 Hz for ~1.4 s (~140); a busy machine skips some: the gate sends nothing
            # while the diagram lags the wall clock by more than expire_sec / 2, so few expire there.
            gate = run.out("hardware_report")
            assert report.accepted >= min(20, gate.published // 4) and report.expired <= 0.05 * report.accepted
            assert np.median(report.ages_s) < 0.05 and max(report.ages_s) <= 0.5   # vs expire_sec
            buffer = run.out(contract.logger_port(arm))
            assert len(buffer.channels["hall"]) > 50 and len(buffer.channels["imu"]) > 50
        image = run.out(contract.ENDOSCOPE_IMAGE)
        assert image.rgb.shape == (contract.IMAGE_HEIGHT, contract.IMAGE_WIDTH, 3) and image.frame_index > 10
        # Stamped at grab on the station's clock: 30 Hz frames, never later than now (a busy machine's
        # diagram lags the wall clock, so a frame may be stamped after the diagram's own time).
        assert 1.5 - 0.2 < image.capture_time_s <= run.io.clock.now()
        gate = run.out("hardware_report")
        assert gate.hold_reason == "" and gate.armed and run.out(contract.ARMED)[0] == 1.0
        assert run.out(contract.OPERATOR_ENABLE)[0] == 1.0


def _hold_time(report, reason, after_s):
    return next(t for t, r in report.holds if r == reason and t >= after_s)


def test_silent_status_a_lost_logger_and_a_stalled_camera_each_hold_and_disarm(video):
    scenario = hardware_scenario(capture_device=video)
    bound = scenario.station.status_stale_after_s + 2 * scenario.station.status_period_s
    with Run(scenario, armed_and_held(), faults={"left": [(1.0, 1.3, "silent")]}) as run:
        run.advance(0.9)
        held_before = run.driver(arm="left").target
        run.advance(1.15)
        gate = run.out("hardware_report")
        assert gate.hold_reason == "LEFT_STATUS_UNHEALTHY" and run.out(contract.ARMED)[0] == 0.0
        assert np.all(np.isnan(run.out(contract.robot_state_port("left"))))
        assert _hold_time(gate, "LEFT_STATUS_UNHEALTHY", 1.0) - 1.0 <= bound + 0.02
        governor = run.out("status", run.built.systems["left_safety_governor"])
        assert governor.mode == "HOLD"
        # Status back at 1.3 s, sane for recover_after_s (0.5 s): commands flow again.
        run.advance(2.0)
        assert run.out("hardware_report").hold_reason == "" and run.out(contract.ARMED)[0] == 1.0
        np.testing.assert_allclose(run.driver("left").target, held_before, atol=1e-6)  # "none" holds still

        peripheral = run.io.peripherals["right"]
        peripheral.available = False
        run.io.ble_thread.call(peripheral.drop_connection)
        run.advance(2.4)
        assert run.out("hardware_report").hold_reason == "RIGHT_LOGGER_UNHEALTHY"
        assert run.out(contract.ARMED)[0] == 0.0
        peripheral.available = True
        # The link retries with a doubling backoff (0.1 s … 2 s): back within a few seconds.
        t = 2.4
        while run.out("hardware_report").hold_reason != "" and t < 6.0:
            t += 0.1
            run.advance(t)
        assert run.out("hardware_report").hold_reason == ""
        stats = run.out("logger_report")[1]
        assert stats["connects"] == 2 and 0.3 < stats["gaps_s"][0] < 5.0   # the gap is reported

        run.io.grabber.stalled_for_test = True
        run.advance(t + 0.7)   # camera_stale_after_s 0.25 past the last frame, on the wall clock
        assert run.out("hardware_report").hold_reason == "ENDOSCOPE_UNHEALTHY"


def test_nan_positions_and_a_utime_jump_on_the_wire_hold_the_arms():
    faults = {"left": [(0.8, 0.85, "nan")], "right": [(0.8, 0.85, "utime_jump")]}
    with Run(hardware_scenario(), armed_and_held(), faults=faults) as run:
        run.advance(1.0)
        gate = run.out("hardware_report")
        assert gate.hold_reason.endswith("STATUS_UNHEALTHY") and run.out(contract.ARMED)[0] == 0.0
        assert [f for _, f in run.out("left_status_report").faults] == ["NAN"]
        assert "UTIME_JUMP" in [f for _, f in run.out("right_status_report").faults]
        assert any(reason.startswith("LEFT_STATUS") and t >= 0.8 for t, reason in gate.holds)


def test_an_rcm_error_past_5_mm_on_hardware_aborts_through_the_governor():
    scenario = hardware_scenario()
    with Run(scenario, armed_and_held(), faults={"right": [(0.8, 1.0, "displaced")]}) as run:
        run.advance(0.7)
        assert run.out("status", run.built.systems["right_safety_governor"]).mode == "OK"
        run.advance(1.5)
        rcm = float(run.out("rcm_error", run.built.systems["right_rcm_ik"])[0])
        governor = run.out("status", run.built.systems["right_safety_governor"])
        # Joint 1 reported 20 mrad off: the shaft leaves the trocar by more than the 5 mm abort.
        assert (governor.mode, governor.reason) == ("ABORT", "RCM_ERROR") and 0.8 <= governor.since_s <= 0.9
        assert rcm < scenario.control.governor.abort_rcm_error_m   # back on the trocar: still aborted
        inhibit = run.out("energy_inhibit", run.built.systems["right_safety_governor"])[0]
        assert inhibit == 1.0


def test_the_energy_gates_use_the_measured_jaw_on_hardware():
    scenario = hardware_scenario()
    scenario.duration_s = 3.0
    energy = []
    with Run(scenario, armed_and_held()) as run:
        run.io.lcm.Subscribe(scenario.station.energy_channel, lambda data: energy.append(data))
        context = run.sim.get_mutable_context()
        request = run.built.systems["no_energy_request"]
        request.get_mutable_source_value(request.GetMyMutableContextFromRoot(context)).SetFromVector([1.0])
        interlock = run.built.systems["energy_interlock"]
        jaw = run.built.systems["cutting_jaw_measured"]
        measured = []
        for t in np.arange(0.1, 2.6, 0.1):
            run.advance(t)
            measured.append((t, float(run.out("aperture", jaw)[0])))
        log = run.out("log", interlock)
    # The simulated logger's jaw closes once (0.5 + 0.5 sin πt ≤ 0.1 near t ≈ 1.3–1.7 s): energy is
    # granted only there, and never with the measured jaw open.
    grants = [e.time_s for e in log.entries if e.granted]
    assert grants and log.granted_with_jaw_open_s == 0.0
    assert log.denials_by_reason[InterlockReason.JAW_OPEN] > 0
    closed = [t for t, a in measured if a <= 0.1]
    assert min(grants) >= min(closed) - 0.11 and max(grants) <= max(closed) + 0.11
    # On the bus: the ESU was told 1 only while granted (a tick is sent unless the diagram lagged the
    # wall clock past expire_sec / 2 on this busy machine, so not every granted tick reaches the bus).
    from drake import lcmt_robot_state
    values = [lcmt_robot_state.decode(d) for d in energy]
    on = [m.utime * 1e-6 - run.io.clock.epoch_s for m in values if m.joint_position[0] == 1.0]
    assert values and values[0].joint_position[0] == 0.0
    assert all(min(grants) - 0.2 <= t <= max(grants) + 0.3 for t in on)


def _monitor_run(messages):
    """PandaStatusMonitor alone, fed (time, utime, q) messages; returns (time, fault, healthy) per step."""
    from drake import lcmt_panda_status
    class Tap:  # the newest message, as lapdrake.hardware.lcm_tap.LcmTap holds it
        message = None

        def newest(self):
            return None if self.message is None else (1, None, self.message)

    times, tap = {}, Tap()
    monitor = PandaStatusMonitor(tap, period_s=0.005, stale_after_s=0.05, recover_after_s=0.2,
                                 wall=lambda: 1.0 + times["context"].get_time())  # wall = diagram + 1 s
    context = times["context"] = monitor.CreateDefaultContext()
    simulator = Simulator(monitor, context)
    out = []
    for t, utime, q in messages:
        m = lcmt_panda_status()
        m.utime, m.num_joints = utime, 7
        m.joint_position = list(q)
        tap.message = m
        monitor.GetInputPort("position_measured").FixValue(context, np.asarray(q, float))
        monitor.GetInputPort("velocity_measured").FixValue(context, np.zeros(7))
        monitor.GetInputPort("torque_external").FixValue(context, np.ones(7))
        simulator.AdvanceTo(t + 1e-4)  # past the update at t (k · 0.005 may round above t)
        out.append((t, monitor.GetOutputPort("report").Eval(context).fault,
                    monitor.GetOutputPort("healthy").Eval(context)[0],
                    np.asarray(monitor.GetOutputPort("robot_state").Eval(context))))
    return out, monitor, context


def test_nan_positions_or_a_utime_jump_hold_until_the_stream_is_sane_again():
    q = np.zeros(7)
    steps = [(0.005 * k, 1_000_000 + 5000 * k, q) for k in range(1, 20)]
    steps += [(0.1, 1_095_000 + 10_000_000, q)]                          # utime 10 s ahead
    steps += [(0.1 + 0.005 * k, 11_095_000 + 5000 * k, q) for k in range(1, 10)]
    steps += [(0.15, 11_145_000, np.full(7, np.nan))]                   # NaN positions
    steps += [(0.15 + 0.005 * k, 11_145_000 + 5000 * k, q) for k in range(1, 80)]
    out, monitor, context = _monitor_run(steps)
    by_time = {round(t, 3): (fault, healthy, x) for t, fault, healthy, x in out}
    assert by_time[0.09][0] == StreamFault.NONE and by_time[0.09][1] == 1.0
    assert by_time[0.1][0] == StreamFault.UTIME_JUMP and by_time[0.1][1] == 0.0
    assert np.all(np.isnan(by_time[0.1][2]))
    assert by_time[0.145][0] == StreamFault.RECOVERING
    assert by_time[0.15][0] == StreamFault.NAN and np.all(np.isnan(by_time[0.15][2]))
    assert by_time[0.3][0] == StreamFault.RECOVERING and by_time[0.36][1] == 1.0
    np.testing.assert_allclose(monitor.GetOutputPort("torque_external").Eval(context), -np.ones(7))


def test_a_status_stream_that_falls_silent_is_stale_after_its_bound():
    q = np.zeros(7)
    steps = [(0.005 * k, 1_000_000 + 5000 * k, q) for k in range(1, 20)]
    steps += [(0.095 + 0.005 * k, 1_095_000, q) for k in range(1, 20)]   # the same message: silence
    out, _, _ = _monitor_run(steps)
    stale = [t for t, fault, _, _ in out if fault == StreamFault.STALE]
    assert stale and 0.095 + 0.05 <= stale[0] <= 0.095 + 0.05 + 0.011


KEYS = st.sampled_from([" ", "f", "a", "n", "t", "e", "x"])


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(0.0, 2.0), KEYS), max_size=60))
def test_the_interlock_never_grants_without_the_dead_man_held(presses):
    keys = ScriptedKeys(presses)
    b = DiagramBuilder()
    console = b.AddSystem(OperatorConsole(keys))
    interlock = b.AddSystem(EnergyInterlock(EnergyInterlockParams(period_s=0.05)))
    for name, value in (("energy_request", 1.0), ("cutting_jaw_aperture", 0.0), ("armed", 1.0), ("stale", 0.0)):
        b.Connect(b.AddSystem(ConstantVectorSource([value])).get_output_port(), interlock.GetInputPort(name))
    b.Connect(console.GetOutputPort(contract.OPERATOR_ENABLE), interlock.GetInputPort("operator_enable"))
    diagram = b.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(2.2)
    log = interlock.GetOutputPort("log").Eval(interlock.GetMyContextFromRoot(simulator.get_context()))
    space = sorted(t for t, k in presses if k == " ")
    estop = min([t for t, k in presses if k in ("e",)], default=np.inf)
    for entry in log.entries:
        if entry.granted:
            # The console samples every 10 ms: the dead-man was pressed within its hold timeout.
            assert any(entry.time_s - keys.hold_timeout_s - 0.011 <= t <= entry.time_s for t in space)
            assert entry.time_s < estop + 0.011


def test_meshcat_draws_the_measured_state_on_hardware():
    from lapdrake.meshcat_server import start_meshcat
    meshcat = start_meshcat()  # localhost only
    scenario = hardware_scenario()
    io = make_hardware_io(scenario.station, resolve_rig(scenario.rig), duration_s=2.0, lcm=DrakeLcm("memq://"),
                          operator=ScriptedKeys())
    built = build_diagram(scenario, meshcat=meshcat, hardware_io=io, simulated_drivers={})
    simulator = start_on_wall_clock(built.diagram, io)
    try:
        simulator.AdvanceTo(0.5)
    finally:
        io.close()
    drawn = [s for s in built.diagram.GetSystems() if s.get_name() == "measured_arm_positions"][0]
    q = drawn.get_output_port().Eval(drawn.GetMyContextFromRoot(simulator.get_context()))
    left = built.simulated_drivers["left"]
    q_left = left.GetOutputPort("position").Eval(left.GetMyContextFromRoot(simulator.get_context()))[:7]
    assert any(np.allclose(q[i:i + 7], q_left, atol=1e-3) for i in range(len(q) - 6))
    assert meshcat.HasPath("/drake/measured")


def test_the_policy_runs_on_hardware_with_the_phase_by_keypress(tiny_checkpoint, video):
    from lapdrake.hardware_run import demonstration_band, handover_check
    scenario = hardware_scenario(capture_device=video)
    scenario.control.driver, scenario.control.policy_checkpoint = "policy", str(tiny_checkpoint)
    keys = ScriptedKeys([(0.1, "a"), (0.6, "n")] + ScriptedKeys.held(" ", 0.2, 10.0))
    with Run(scenario, keys) as run:
        phase = run.built.systems["phase_source"]
        keys.on_press = lambda key: phase.advance() if key == "n" else None
        assert run.built.systems["policy"].synchronous is False   # inference off the diagram's thread
        run.advance(1.5)
        assert run.out("phase", phase)[0] == 1.0                 # one "n": grasp approach → lift
        executor = run.built.systems["chunk_executor"]
        assert np.all(np.isfinite(run.out("left_trocar_target", executor)))
        band = demonstration_band(str(tiny_checkpoint))
        checks = handover_check(run.built, run.sim.get_context(), scenario, band)
    names = [c.name for c in checks]
    assert "left IK conditioning" in names and any("demonstration band" in n for n in names)
    assert band is not None and band[0].shape == (len(contract.OBS_NAMES),)


def test_simulated_drivers_start_where_an_undrawn_sim_station_starts():
    # The simulated drivers' start and the SimStation's are one start IK (sim_station.start_configuration):
    # with nothing drawn (the appendix at its configured pose, the configured instrument start) they agree.
    from lapdrake.stations.config import SimStation
    from lapdrake.stations.hardware_station import simulated_driver_start
    from lapdrake.stations.placement import placement_for_seed

    scenario = hardware_scenario()
    sim = SimStation()
    sim.randomization.enabled = False
    q0 = simulated_driver_start(scenario)
    expected = placement_for_seed(sim, resolve_rig(scenario.rig), seed=3).q0
    assert list(q0) == list(contract.ARMS)
    for arm in contract.ARMS:
        np.testing.assert_array_equal(np.asarray(q0[arm]), np.asarray(expected[arm]))
