"""Where the wire's RCM error comes from (issue 24, item 2): the scripted surgeon's RCM error over time,
`lapdrake simulate` against the hardware diagram driving `lapdrake sim-driver` (both sides in this
process on memq://, stepped in lock-step: the rig by one command period, then the hardware diagram up
to the clock it follows — the wire's clock, expiry, latches and status path without UDP or pacing).

    python benchmarks/trace_wire_rcm.py --seed 0 --duration 8 --out trace.json

Prints each side's peak per arm and when, and writes the traces (t, RCM error per arm in mm, on the
plan's time: 0 = the scripted plan's start) plus, for the wire, the commands each latch accepted per
10 ms window (a window with 0 or 2 is a skipped or doubled command)."""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from lapdrake.contract import ARMS
from lapdrake.geometry import rcm_error
from lapdrake.resources import diagram_file
from lapdrake.scenario import load_scenario

HARDWARE = """scenario:
  duration_s: 30.0
  station: !HardwareStation
    lcm_url: "memq://"
    clock: sim_driver
    logger_transport: sim_driver
    operator_input: scripted
  control:
    driver: scripted
    phase_source: manual
"""


def _rcm_now(monitor, context):
    mc = monitor.GetMyContextFromRoot(context)
    poses = monitor.get_input_port(0).Eval(mc)
    out = []
    for arm in ARMS:
        X = monitor.tip_pose(mc, arm, poses)
        out.append(1e3 * rcm_error(monitor._arms[arm].p_WT, X.translation(), X.rotation().col(2)))
    return out


def trace_simulate(seed: int, duration_s: float, period_s: float = 0.01) -> dict:
    from pydrake.systems.analysis import Simulator
    from lapdrake.builder import build_diagram
    sim = load_scenario(diagram_file("sim.yaml"))
    sim.station.camera.enabled = False
    built = build_diagram(sim, seed=seed)
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    monitor = built.systems["stage_monitor"]
    rows = []
    while context.get_time() < duration_s - 1e-9:
        simulator.AdvanceTo(context.get_time() + period_s)
        rows.append([context.get_time(), *_rcm_now(monitor, context)])
    return {"t_s": [r[0] for r in rows], "rcm_mm": {arm: [r[1 + i] for r in rows] for i, arm in enumerate(ARMS)}}


def trace_wire(seed: int, duration_s: float, tmp: str, period_s: float = 0.01, in_order: bool = True,
               hardware_stops_at_s: float | None = None, startup_gap_s: float = 0.0,
               handover: str = "fixed", hold_plan: bool = True) -> dict:
    import os
    from pydrake.lcm import DrakeLcm
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from lapdrake.builder import build_diagram
    from lapdrake.hardware.operator_input import ScriptedKeys
    from lapdrake.sim_driver import add_sim_driver
    from lapdrake.stations.hardware_station import make_hardware_io, start_on_wall_clock
    from lapdrake.stations.placement import placement_for_seed
    from lapdrake.stations.rig import resolve_rig

    path = os.path.join(tmp, "hw.yaml")
    with open(path, "w") as f:
        f.write(HARDWARE)
    hardware = load_scenario(path)
    sim = load_scenario(diagram_file("sim.yaml"))
    sim.station.camera.enabled = False
    lcm = DrakeLcm("memq://")
    builder = DiagramBuilder()
    rig_side = add_sim_driver(builder, sim, hardware.station, lcm, seed=seed, in_order=in_order)
    rig = Simulator(builder.Build())
    rig.Initialize()
    keys = ScriptedKeys([(0.0, "a")] + ScriptedKeys.held(" ", 0.0, 3 * duration_s + 10))
    io = make_hardware_io(hardware.station, resolve_rig(hardware.rig), lcm=lcm, operator=keys)
    built = build_diagram(hardware, hardware_io=io, placement=placement_for_seed(sim.station, resolve_rig(hardware.rig), seed))
    rig.AdvanceTo(0.02)
    hw = start_on_wall_clock(built.diagram, io, clock_timeout_s=5.0)
    if startup_gap_s > 0:
        # The rig runs on before the hardware diagram's first step (over UDP: the backlog the hardware
        # process drained at its start was old, the followed clock then jumps to the present).
        rig.AdvanceTo(rig.get_context().get_time() + startup_gap_s)
    surgeon = built.systems["scripted_surgeon"]
    if hold_plan:  # as `lapdrake hardware`: the plan's first sample until the hand-over
        surgeon.set_plan_start(surgeon.GetMyMutableContextFromRoot(hw.get_mutable_context()), float("inf"))
    station = built.systems["station"]
    gate = station.GetSubsystemByName("hardware_command_gate")
    ik = {arm: built.systems[f"{arm}_rcm_ik"] for arm in ARMS}
    rows, accepted, start_rows, commands = [], [], [], []

    def record_commands():
        # Per arm: the IK's command and the gate's (what goes out: held, ramping or the IK's), joints in rad.
        c = hw.get_context()
        gc = gate.GetMyContextFromRoot(c)
        commands.append([c.get_time(), {arm: {
            "ik": ik[arm].GetOutputPort("position_command").Eval(ik[arm].GetMyContextFromRoot(c)).tolist(),
            "gate": np.asarray(gc.get_discrete_state(gate._arm_state[arm]).value())[2:9].tolist(),
            "resuming": bool(gc.get_discrete_state(gate._arm_state[arm]).value()[1] > 0.5)} for arm in ARMS}])

    def lock_step():
        rig.AdvanceTo(rig.get_context().get_time() + period_s)
        hw.AdvanceTo(max(hw.get_context().get_time(), io.clock.now()))
        start_rows.append([rig.get_context().get_time(), hw.get_context().get_time(), *_rcm_now(rig_side.monitor, rig.get_context()),
                           station.GetOutputPort("hardware_report").Eval(station.GetMyContextFromRoot(hw.get_context())).hold_reason])
        record_commands()
    try:
        if handover == "fixed":
            # Connect for 0.5 s (the streams, the clock mapping), then the plan starts, as at a hand-over.
            while rig.get_context().get_time() < 0.5:
                lock_step()
        else:  # as `lapdrake hardware` does it
            from lapdrake.hardware_run import wait_connected

            def advance(t):
                while hw.get_context().get_time() < t - 1e-9:
                    lock_step()
            wait_connected(built, hw.get_context(), advance, timeout_s=5.0)
        start_hw = hw.get_context().get_time()
        surgeon.set_plan_start(surgeon.GetMyMutableContextFromRoot(hw.get_mutable_context()), start_hw)
        start_rig = rig.get_context().get_time()
        last = {arm: 0 for arm in ARMS}
        while rig.get_context().get_time() < start_rig + duration_s - 1e-9:
            rig.AdvanceTo(rig.get_context().get_time() + period_s)
            if hardware_stops_at_s is None or rig.get_context().get_time() - start_rig < hardware_stops_at_s:
                hw.AdvanceTo(max(hw.get_context().get_time(), io.clock.now()))
            rows.append([rig.get_context().get_time() - start_rig, *_rcm_now(rig_side.monitor, rig.get_context())])
            if len(rows) <= 100:
                record_commands()
            counts = []
            for arm in ARMS:
                latch = rig_side.latches[f"{arm}_position"]
                r = latch.GetOutputPort("report").Eval(latch.GetMyContextFromRoot(rig.get_context()))
                counts.append(r.accepted - last[arm])
                last[arm] = r.accepted
            accepted.append(counts)
    finally:
        io.close()
    a = np.asarray(accepted)
    return {"start": start_rows, "commands": commands, "plan_start_hw_s": start_hw, "t_s": [r[0] for r in rows], "rcm_mm": {arm: [r[1 + i] for r in rows] for i, arm in enumerate(ARMS)},
            "accepted_per_window": {arm: a[:, i].tolist() for i, arm in enumerate(ARMS)},
            "windows_not_one": {arm: int(np.sum(a[:, i] != 1)) for i, arm in enumerate(ARMS)}}


def _peaks(trace):
    out = {}
    for arm, v in trace["rcm_mm"].items():
        i = int(np.argmax(v))
        out[arm] = {"peak_mm": float(v[i]), "at_s": float(trace["t_s"][i])}
    return out


def main(argv=None):
    import tempfile
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=8.0)
    p.add_argument("--out", default=None)
    p.add_argument("--side", choices=("both", "simulate", "wire"), default="both")
    p.add_argument("--hardware-stops-at", type=float, default=None,
                   help="the hardware diagram stops (as `lapdrake hardware` at its --duration) this long after the "
                        "plan's start; the rig runs on, holding the last commands")
    p.add_argument("--newest", action="store_true",
                   help="the sim-driver's latches take the newest command each period (the old path, which skips)")
    p.add_argument("--startup-gap", type=float, default=0.0,
                   help="the rig runs this long (sim s) after the hardware diagram's clock started and before its "
                        "first step, as the UDP backlog makes it")
    p.add_argument("--handover", choices=("fixed", "connected"), default="fixed",
                   help="fixed: the plan starts 0.5 s in; connected: when `lapdrake hardware` would hand over")
    p.add_argument("--plan-runs-while-connecting", action="store_true",
                   help="the old start: the plan's clock runs from the diagram's t = 0 and jumps back at the hand-over")
    args = p.parse_args(argv)
    result = {}
    if args.side in ("both", "simulate"):
        result["simulate"] = trace_simulate(args.seed, args.duration)
        print("simulate peaks:", json.dumps(_peaks(result["simulate"])), flush=True)
    if args.side in ("both", "wire"):
        with tempfile.TemporaryDirectory() as tmp:
            result["wire"] = trace_wire(args.seed, args.duration, tmp, in_order=not args.newest,
                                        hardware_stops_at_s=args.hardware_stops_at, startup_gap_s=args.startup_gap,
                                        handover=args.handover, hold_plan=not args.plan_runs_while_connecting)
        print("wire", "(newest)" if args.newest else "(in order)", "peaks:", json.dumps(_peaks(result["wire"])),
              "windows with != 1 command:",
              result["wire"]["windows_not_one"], "plan start (hardware time):", result["wire"]["plan_start_hw_s"], flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(result, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
