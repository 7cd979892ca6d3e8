"""`lapdrake sim-driver` in-process over `memq://`: the hardware diagram follows its clock, commands the
simulated FR3s through PandaCommandReceiver with expiry on that clock, reads the simulated loggers over
the bus at bleak's interface, and the sim-driver scores the run in the `lapdrake simulate` schema."""

import dataclasses
import json

import numpy as np
import pytest

from lapdrake.contract import ARMS
from lapdrake.resources import diagram_file
from lapdrake.scenario import ScenarioError, load_scenario

HARDWARE = """scenario:
  duration_s: 2.0
  station: !HardwareStation
    lcm_url: "memq://"
    clock: sim_driver
    clock_lost_after_s: 0.5
    logger_transport: sim_driver
    operator_input: scripted
  control:
    driver: scripted
    phase_source: manual
"""


def _scenarios(tmp_path):
    path = tmp_path / "hw.yaml"
    path.write_text(HARDWARE)
    hardware = load_scenario(path)
    sim = load_scenario(diagram_file("sim.yaml"))
    sim.station.camera.enabled = False  # the stream is the two-process test's (rendering costs here)
    return hardware, sim


def test_the_hardware_diagram_follows_the_sim_driver_in_one_process(tmp_path):
    from pydrake.lcm import DrakeLcm
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from lapdrake.builder import build_diagram
    from lapdrake.hardware.operator_input import ScriptedKeys
    from lapdrake.sim_driver import add_sim_driver, episode_of, sim_driver_report
    from lapdrake.stations.hardware_station import make_hardware_io, start_on_wall_clock
    from lapdrake.stations.placement import placement_for_seed
    from lapdrake.stations.rig import resolve_rig

    hardware, sim = _scenarios(tmp_path)
    lcm = DrakeLcm("memq://")
    builder = DiagramBuilder()
    rig_side = add_sim_driver(builder, sim, hardware.station, lcm, seed=3)
    rig = Simulator(builder.Build())
    rig.Initialize()

    placement = placement_for_seed(sim.station, resolve_rig(hardware.rig), 3)
    assert placement == rig_side.placement  # the seed alone tells the hardware side where things are
    keys = ScriptedKeys([(0.0, "a")] + ScriptedKeys.held(" ", 0.0, 10.0))
    io = make_hardware_io(hardware.station, resolve_rig(hardware.rig), lcm=lcm, operator=keys)
    built = build_diagram(hardware, hardware_io=io, placement=placement)
    rig.AdvanceTo(0.02)  # the clock is on the bus (memq:// delivers to whoever subscribed by then)
    station = built.systems["station"]
    hw = start_on_wall_clock(built.diagram, io, clock_timeout_s=5.0)
    try:
        # One thread steps both: the rig by a command period, then the hardware up to the clock it follows.
        while rig.get_context().get_time() < 1.0:
            rig.AdvanceTo(rig.get_context().get_time() + 0.01)
            hw.AdvanceTo(max(hw.get_context().get_time(), io.clock.now()))
        context = hw.get_context()
        gate = station.GetOutputPort("hardware_report").Eval(station.GetMyContextFromRoot(context))
        loggers = station.GetOutputPort("logger_report").Eval(station.GetMyContextFromRoot(context))
        wall_then = io.clock.wall_s()
        # The sim-driver dies (nothing steps it): the followed clock stops, and after clock_lost_after_s
        # of host time runs on, so the status streams go stale on it: the arms hold, energy is disarmed.
        t_stop = context.get_time()
        while context.get_time() < t_stop + 0.2:
            hw.AdvanceTo(max(context.get_time(), io.clock.now()))
        dead = station.GetOutputPort("hardware_report").Eval(station.GetMyContextFromRoot(context))
        status = station.GetOutputPort("left_status_report").Eval(station.GetMyContextFromRoot(context))
    finally:
        io.close()
    assert io.clock.lost() and dead.hold_reason.endswith("STATUS_UNHEALTHY") and not dead.armed, dead
    stale_at = next(t for t, fault in status.faults if fault == "STALE")
    # Held within the staleness bound on the followed clock (+ one status sample), from the last status.
    assert stale_at - (wall_then - io.clock.epoch_s) <= hardware.station.status_stale_after_s + 0.02
    # The hardware time was the sim-driver's (less its start), within a status period and the clock's lead.
    assert abs(wall_then - rig.get_context().get_time()) <= 0.01
    assert gate.hold_reason == "" and gate.published > 50, gate
    report = sim_driver_report(rig_side, rig.get_context())
    for arm in ARMS:
        c = report["commands"][f"{arm}_position"]
        # Stamped on the followed clock and checked on the sim-driver's: nothing expires in one process.
        assert c["accepted"] > 50 and c["expired"] == 0, c
        assert abs(c["age_p99_s"]) <= hardware.station.expire_sec
        assert report["loggers"][arm]["notifications"] > 50
    for stats in loggers:
        assert stats["connected"] and stats["accepted"] > 50 and not any(stats["dropped"].values()), stats
    # The scripted surgeon has started its approach on the hardware side: the simulated left arm moved.
    q = rig_side.sim.plant.GetPositions(rig_side.sim.plant.GetMyContextFromRoot(rig.get_context()),
                                        rig_side.sim.arms["left"].arm)
    assert np.max(np.abs(q - np.asarray(rig_side.q0["left"]))) > 1e-3
    episode = episode_of(rig_side, rig.get_context(), 3, 1.0, "duration")
    assert set(episode) >= {"seed", "stages", "stage_times_s", "trocar_violation", "max_rcm_error_mm", "energy",
                            "sim_s", "wall_s", "realtime_factor", "ended_by"}
    assert not episode["trocar_violation"]
    json.dumps(episode)


def test_scripted_on_hardware_needs_the_sim_driver_clock(tmp_path):
    path = tmp_path / "hw.yaml"
    path.write_text(HARDWARE.replace("    clock: sim_driver\n", ""))
    with pytest.raises(ScenarioError, match="sim_driver"):
        load_scenario(path)


def test_hardware_driver_scripted_on_the_wall_clock_is_refused_in_one_line(capsys):
    from lapdrake.cli import main
    assert main(["hardware", "--driver", "scripted", "--seed", "0", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "sim_driver" in err


def test_the_sim_driver_app_refuses_a_memq_bus_in_one_line(capsys):
    from lapdrake.cli import main
    assert main(["sim-driver", "--duration", "0.1"]) == 2  # the shipped hardware.yaml is memq://
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "memq://" in err


def test_the_sim_driver_arm_response_puts_the_fr3_response_in_front_of_the_rig_arms():
    from pydrake.systems.framework import DiagramBuilder
    from apps.sim_driver import rig_scenario
    from lapdrake.stations.rig import resolve_rig
    from lapdrake.stations.sim_station import add_sim_station

    plain, fr3 = rig_scenario(None), rig_scenario(None, arm_response=True)
    assert not plain.station.latency_faithful.enabled
    lf = fr3.station.latency_faithful
    assert (lf.enabled, lf.arm_response, lf.inference_delay) == (True, True, False)
    for scenario, expected in ((plain, False), (fr3, True)):
        builder = DiagramBuilder()
        add_sim_station(builder, scenario.station, resolve_rig(scenario.rig), 0)
        names = {s.get_name() for s in builder.GetSystems()}
        assert all((f"{arm}_fr3_response_delay" in names) == expected for arm in ARMS), names


class _Host:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _clock_message(sim_s: float) -> bytes:
    from drake import lcmt_header
    m = lcmt_header()
    m.utime = int(round(sim_s * 1e6))
    m.frame_name = "test"
    return m.encode()


def test_the_followed_clock_runs_at_the_sim_rate_stalls_with_it_and_runs_on_once_lost():
    from pydrake.lcm import DrakeLcm
    from lapdrake.hardware.clock import SIM_CLOCK_CHANNEL, FollowedClock

    lcm, host = DrakeLcm("memq://"), _Host()
    clock = FollowedClock(lcm, max_lead_s=0.005, lost_after_s=2.0, monotonic=host)
    assert not clock.started() and clock.lost()
    # The sim at a real-time factor of 0.1: a 2 ms stamp every 20 ms of host time.
    for k in range(60):
        lcm.Publish(SIM_CLOCK_CHANNEL, _clock_message(0.002 * k))
        lcm.HandleSubscriptions(0)
        host.t += 0.02
    assert clock.rate == pytest.approx(0.1, rel=1e-6)
    newest = 0.002 * 59
    clock.restart()
    assert clock.now() == pytest.approx(0.0, abs=1e-12)
    # Between stamps it moves at the measured rate; when the simulator stalls, it stops at the lead cap.
    assert clock.wall_s() == pytest.approx(newest + 0.1 * 0.02)
    host.t += 1.0
    stalled = clock.wall_s()
    assert stalled == pytest.approx(newest + 0.005)
    host.t += 0.5
    assert clock.wall_s() == stalled and not clock.lost()
    # A stamp from the past (behind the reading) never moves it back; repeated (a paused sim-driver's
    # heartbeat) it keeps the clock from being declared lost.
    lcm.Publish(SIM_CLOCK_CHANNEL, _clock_message(newest + 0.001))
    lcm.HandleSubscriptions(0)
    assert clock.wall_s() >= stalled
    host.t += 1.5
    stalled = clock.wall_s()  # newest + 1 ms + the lead cap
    for _ in range(3):
        lcm.Publish(SIM_CLOCK_CHANNEL, _clock_message(newest + 0.001))
        lcm.HandleSubscriptions(0)
        host.t += 1.5
        assert clock.wall_s() == stalled and not clock.lost()
    # Silent past lost_after_s of host time: the sim-driver is gone, the clock runs on at the rate last
    # measured (the stall lowered it) without bound, so every stream goes stale on it.
    host.t += 3.0
    assert clock.lost() and clock.wall_s() > stalled + 2.0 * clock.rate


def test_the_loopback_mjpeg_stream_reaches_the_capture_which_survives_a_pause_and_stops_promptly():
    import threading
    import time
    from lapdrake.hardware.capture import EndoscopeGrabber
    from lapdrake.hardware.mjpeg_server import MjpegServer

    server = MjpegServer()
    assert server.url.startswith("http://127.0.0.1:")  # loopback only
    server.offer(0, np.zeros((192, 320, 3), np.uint8))

    def feed(first, last):
        for k in range(first, last):
            time.sleep(0.05)
            server.offer(k, np.full((192, 320, 3), 10 * k, np.uint8))

    threading.Thread(target=feed, args=(1, 8), daemon=True).start()
    grabber = EndoscopeGrabber(server.url, time.monotonic).start()
    try:
        time.sleep(1.5)   # the stream pauses (a paused simulator) past the capture's read timeout
        before = grabber.frames
        feed(8, 12)       # and resumes: the capture is still there
        time.sleep(0.3)
        assert before >= 4 and grabber.frames > before and not grabber.ended
        stamp, _, rgb = grabber.newest()
        assert rgb.shape == (192, 320, 3)
    finally:
        t0 = time.monotonic()
        grabber.stop()
        server.close()
    assert time.monotonic() - t0 < 2.0 and not grabber._thread.is_alive()


def test_a_start_up_hold_neither_runs_the_ik_away_nor_hands_over_as_it_ends(tmp_path):
    """Issue 24 item 2: over UDP the first clock stamp the hardware process handled was old (the bus's
    backlog) and the next 150 ms later, so both arms' status went STALE 70 ms in and held for the 0.5 s
    recovery; the hand-over came as the hold ended and the left arm left its trocar by 3-4 mm. Here, in
    one process, the rig runs 0.2 s on after the hardware diagram's clock started: the same start-up
    hold. The IK's command holds with the arm while its state is unknown, and the hand-over waits for
    healthy streams: the left arm stays on its trocar (5.1 mm before both, 0.67 with the IK's hold only)."""
    from pydrake.lcm import DrakeLcm
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder

    from lapdrake.builder import build_diagram
    from lapdrake.geometry import rcm_error
    from lapdrake.hardware.operator_input import ScriptedKeys
    from lapdrake.hardware_run import wait_connected
    from lapdrake.sim_driver import add_sim_driver
    from lapdrake.stations.hardware_station import make_hardware_io, start_on_wall_clock
    from lapdrake.stations.placement import placement_for_seed
    from lapdrake.stations.rig import resolve_rig

    hardware, sim = _scenarios(tmp_path)
    hardware = hardware.with_overrides({"station.clock_lost_after_s": 2.0})
    lcm = DrakeLcm("memq://")
    builder = DiagramBuilder()
    rig_side = add_sim_driver(builder, sim, hardware.station, lcm, seed=0)
    rig = Simulator(builder.Build())
    rig.Initialize()
    keys = ScriptedKeys([(0.0, "a")] + ScriptedKeys.held(" ", 0.0, 30.0))
    io = make_hardware_io(hardware.station, resolve_rig(hardware.rig), lcm=lcm, operator=keys)
    built = build_diagram(hardware, hardware_io=io,
                          placement=placement_for_seed(sim.station, resolve_rig(hardware.rig), 0))
    rig.AdvanceTo(0.02)
    hw = start_on_wall_clock(built.diagram, io, clock_timeout_s=5.0)
    rig.AdvanceTo(0.22)  # the rig runs on before the hardware diagram's first step: its clock jumps
    surgeon = built.scripted_surgeon  # its first sample until the hand-over, as `lapdrake hardware` holds it
    surgeon.set_plan_start(surgeon.GetMyMutableContextFromRoot(hw.get_mutable_context()), float("inf"))
    station, ik = built.systems["station"], built.systems["left_rcm_ik"]
    gate = station.GetSubsystemByName("hardware_command_gate")
    monitor = rig_side.monitor
    lead = []

    def left_rcm_mm():
        mc = monitor.GetMyContextFromRoot(rig.get_context())
        X = monitor.tip_pose(mc, "left", monitor.get_input_port(0).Eval(mc))
        return 1e3 * rcm_error(monitor._arms["left"].p_WT, X.translation(), X.rotation().col(2))

    def lock_step():
        rig.AdvanceTo(rig.get_context().get_time() + 0.01)
        hw.AdvanceTo(max(hw.get_context().get_time(), io.clock.now()))
        c = hw.get_context()
        if not station.GetOutputPort("hardware_report").Eval(station.GetMyContextFromRoot(c)).hold_reason.endswith(
                "STATUS_UNHEALTHY"):
            return
        held = np.asarray(gate.GetMyContextFromRoot(c).get_discrete_state(gate._arm_state["left"]).value())[2:9]
        lead.append(float(np.max(np.abs(ik.GetOutputPort("position_command").Eval(ik.GetMyContextFromRoot(c)) - held))))

    def advance(t):
        while hw.get_context().get_time() < t - 1e-9:
            lock_step()
    try:
        wait_connected(built, hw.get_context(), advance, timeout_s=5.0)
        context = hw.get_context()
        status = station.GetOutputPort("left_status_report").Eval(station.GetMyContextFromRoot(context))
        holds = station.GetOutputPort("hardware_report").Eval(station.GetMyContextFromRoot(context)).holds
        assert [f for _, f in status.faults] == ["STALE"], status.faults  # the start-up hold, reproduced
        hold_end = [t for t, reason in holds if reason == ""][-1]
        assert context.get_time() - hold_end >= 0.3 - 1e-6, holds  # healthy for a while before the hand-over
        # While the arm was held, the IK's command stayed with the held one (it had run 0.08 rad away).
        # (The largest: the tick the hold ends, the IK stepping as the gate lets its command through.)
        assert len(lead) > 20 and np.median(lead) < 1e-3 and max(lead) < 0.03, (len(lead), sorted(lead)[-3:])
        surgeon.set_plan_start(surgeon.GetMyMutableContextFromRoot(hw.get_mutable_context()), context.get_time())
        peak = 0.0
        t_plan = rig.get_context().get_time()
        while rig.get_context().get_time() < t_plan + 0.5:
            lock_step()
            peak = max(peak, left_rcm_mm())
    finally:
        io.close()
    assert peak < 0.15, peak  # 5.1 mm before
