"""Real-time factor of the simulated appendectomy, and of the bare plant alone.

    python benchmarks/bench_realtime.py [--duration 15] [--seeds 0 1 2] [--no-camera] [--tets R S L]

The bare plant is the same SimStation (plant, deformable appendix, endoscope) with its command inputs
held at the initial configuration, so the difference is the cost of lapdrake's own systems (RCM IK,
governors, interlock, surgeon, stage monitor). Reports medians over seeds.
"""

import argparse
import statistics
import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from lapdrake import contract
from lapdrake.builder import build_diagram
from lapdrake.scenario import load_scenario
from lapdrake.simulation import run_episode
from lapdrake.stations.sim_station import make_sim_station, set_initial_arm_positions


def bare_plant_rtf(scenario, seed, duration_s, q0):
    builder = DiagramBuilder()
    station, handles = make_sim_station(scenario.station, seed)
    builder.AddSystem(station)
    set_initial_arm_positions(handles.plant, handles.arms, q0)
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = station.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    for arm in contract.ARMS:
        station.GetInputPort(contract.position_command_port(arm)).FixValue(context, q0[arm])
        station.GetInputPort(contract.jaw_command_port(arm)).FixValue(context, [1.0])
        handles.interpolators[arm].set_initial_position(
            handles.interpolators[arm].GetMyMutableContextFromRoot(simulator.get_mutable_context()), q0[arm])
    station.GetInputPort(contract.ENERGY_COMMAND).FixValue(context, [0.0])
    simulator.Initialize()
    t0 = time.perf_counter()
    simulator.AdvanceTo(duration_s)
    return duration_s / (time.perf_counter() - t0)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--no-camera", action="store_true")
    parser.add_argument("--tets", type=int, nargs=3, metavar=("RINGS", "SECTORS", "LAYERS"))
    parser.add_argument("--approximation", choices=("sap", "similar", "lagged", "tamsi"),
                        help="discrete contact approximation (default: the scenario's)")
    parser.add_argument("--skip-bare", action="store_true")
    args = parser.parse_args()
    scenario = load_scenario()
    if args.no_camera:
        scenario.station.camera.enabled = False
    if args.approximation:
        scenario.station.contact_approximation = args.approximation
    if args.tets:
        a = scenario.station.appendix
        a.rings, a.sectors, a.layers = args.tets
    a = scenario.station.appendix
    n_tets = 3 * a.layers * (a.sectors + 2 * a.sectors * (a.rings - 1))
    full, bare, stages, rcm = [], [], [], []
    for seed in args.seeds:
        ep = run_episode(scenario, seed, args.duration)
        full.append(ep["realtime_factor"])
        stages.append(sum(ep["stages"].values()))
        rcm.append(max(ep["max_rcm_error_mm"].values()))
        if not args.skip_bare:
            q0 = build_diagram(scenario, seed=seed).q0
            bare.append(bare_plant_rtf(scenario, seed, args.duration, q0))
    print(f"appendix {a.rings}x{a.sectors}x{a.layers} = {n_tets} tets, time step {scenario.station.time_step_s * 1e3:.1f} ms, "
          f"{scenario.station.contact_approximation}, "
          f"camera {'on' if scenario.station.camera.enabled else 'off'}, {args.duration:.0f} s episodes, seeds {args.seeds}")
    print(f"full diagram real-time factor: median {statistics.median(full):.3f}  (all {np.round(full, 3).tolist()}); "
          f"stages reached {stages}; peak RCM error (worse arm) {np.round(rcm, 3).tolist()} mm")
    if bare:
        b = statistics.median(bare)
        f = statistics.median(full)
        print(f"bare plant real-time factor:   median {b:.3f}  (all {np.round(bare, 3).tolist()})")
        print(f"lapdrake systems' share of wall time: {100 * (1 - f / b):.1f} %  (goal ≤ 10 %)")


if __name__ == "__main__":
    main()
