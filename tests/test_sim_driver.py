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
        while rig.get_context().get_time() < 1.2:
            rig.AdvanceTo(rig.get_context().get_time() + 0.01)
            hw.AdvanceTo(max(hw.get_context().get_time(), io.clock.now()))
        context = hw.get_context()
        gate = station.GetOutputPort("hardware_report").Eval(station.GetMyContextFromRoot(context))
        loggers = station.GetOutputPort("logger_report").Eval(station.GetMyContextFromRoot(context))
    finally:
        io.close()
    # The hardware time is the sim-driver's (less its start), within a status period and the clock's lead.
    assert abs(io.clock.wall_s() - rig.get_context().get_time()) <= 0.01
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


def test_the_sim_driver_app_refuses_a_memq_bus_in_one_line(capsys):
    from lapdrake.cli import main
    assert main(["sim-driver", "--duration", "0.1"]) == 2  # the shipped hardware.yaml is memq://
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "memq://" in err
