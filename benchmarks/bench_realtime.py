"""Real-time factor of the simulated appendectomy, of the plant replaying its commands, and of the bare plant.

    python benchmarks/bench_realtime.py [--duration 15] [--seeds 0 1 2] [--no-camera] [--tets R S L]
                                        [--approximation sap|similar|lagged]

Three runs per seed, each the same SimStation (plant, deformable appendix, endoscope, logger models):

- full: the whole diagram, scripted surgeon → RCM IK → governors → interlock, stage monitor;
- replayed: the station alone fed the joint, jaw and energy commands the full run sent (recorded to
  MCAP in a first run, replayed through first-order holds), so the same contacts happen and only
  lapdrake's control stack is missing: `1 − full/replayed` is the share of wall time those systems take.
  The replay is open loop, so once the tissue is in the jaws its contact can diverge from the closed-loop
  run (harder or softer contact, another SAP cost); read that share as indicative, and the profile
  (python -m cProfile) as the direct measure;
- bare: the station with its commands held at the initial configuration (no contact at all), so
  `replayed` vs `bare` is the cost of the contact itself.

Reports medians over seeds.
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
from lapdrake.stations.rig import resolve_rig
from lapdrake.stations.sim_station import make_sim_station, set_initial_arm_positions


def bare_plant_rtf(scenario, seed, duration_s, q0):
    builder = DiagramBuilder()
    station, handles = make_sim_station(scenario.station, resolve_rig(scenario.rig), seed)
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


def recorded_commands(scenario, seed, duration_s, path):
    """(t, {arm: (positions (n, 7), jaw (n,))}, energy (n,)) the full diagram sent, from its MCAP."""
    from lapdrake.recording.mcap_reader import read_topics, time_s
    run_episode(scenario, seed, duration_s, record_path=str(path))
    topics = read_topics(path, [f"/{arm}/command" for arm in contract.ARMS] + ["/energy"])
    out = {}
    for arm in contract.ARMS:
        msgs = [m.message for m in topics[f"/{arm}/command"]]
        out[arm] = (np.array([time_s(m) for m in msgs]), np.array([m["position"] for m in msgs], float),
                    np.array([m["jaw"] for m in msgs], float))
    energy = [m.message for m in topics["/energy"]]
    return out, (np.array([time_s(m) for m in energy]), np.array([m["command"] or 0.0 for m in energy], float))


def replayed_plant_rtf(scenario, seed, duration_s, q0, commands) -> float:
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial
    per_arm, (t_energy, energy) = commands
    builder = DiagramBuilder()
    station, handles = make_sim_station(scenario.station, resolve_rig(scenario.rig), seed)
    builder.AddSystem(station)
    set_initial_arm_positions(handles.plant, handles.arms, q0)
    for arm in contract.ARMS:
        t, q, jaw = per_arm[arm]
        source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(t, q.T)))
        builder.Connect(source.get_output_port(), station.GetInputPort(contract.position_command_port(arm)))
        jaw_source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(t, jaw[None, :])))
        builder.Connect(jaw_source.get_output_port(), station.GetInputPort(contract.jaw_command_port(arm)))
    energy_source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(t_energy, energy[None, :])))
    builder.Connect(energy_source.get_output_port(), station.GetInputPort(contract.ENERGY_COMMAND))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    for arm in contract.ARMS:
        handles.interpolators[arm].set_initial_position(
            handles.interpolators[arm].GetMyMutableContextFromRoot(simulator.get_mutable_context()), q0[arm])
    simulator.Initialize()
    end = min(duration_s, min(per_arm[arm][0][-1] for arm in contract.ARMS))
    t0 = time.perf_counter()
    simulator.AdvanceTo(end)
    return end / (time.perf_counter() - t0)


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
    full, replayed, bare, stages, rcm = [], [], [], [], []
    for seed in args.seeds:
        ep = run_episode(scenario, seed, args.duration)
        full.append(ep["realtime_factor"])
        stages.append(sum(ep["stages"].values()))
        rcm.append(max(ep["max_rcm_error_mm"].values()))
        if not args.skip_bare:
            import tempfile
            q0 = build_diagram(scenario, seed=seed).q0
            with tempfile.TemporaryDirectory() as tmp:
                commands = recorded_commands(scenario, seed, args.duration, f"{tmp}/run.mcap")
            replayed.append(replayed_plant_rtf(scenario, seed, args.duration, q0, commands))
            bare.append(bare_plant_rtf(scenario, seed, args.duration, q0))
    print(f"appendix {a.rings}x{a.sectors}x{a.layers} = {n_tets} tets, time step {scenario.station.time_step_s * 1e3:.1f} ms, "
          f"{scenario.station.contact_approximation}, "
          f"camera {'on' if scenario.station.camera.enabled else 'off'}, {args.duration:.0f} s episodes, seeds {args.seeds}")
    print(f"full diagram real-time factor: median {statistics.median(full):.3f}  (all {np.round(full, 3).tolist()}); "
          f"stages reached {stages}; peak RCM error (worse arm) {np.round(rcm, 3).tolist()} mm")
    if bare:
        b, r, f = statistics.median(bare), statistics.median(replayed), statistics.median(full)
        print(f"plant replaying the commands:  median {r:.3f}  (all {np.round(replayed, 3).tolist()})")
        print(f"bare plant (no contact):       median {b:.3f}  (all {np.round(bare, 3).tolist()})")
        print(f"lapdrake systems' share of wall time: {100 * (1 - f / r):.1f} %  (goal ≤ 10 %); "
              f"contact's share of the replayed plant: {100 * (1 - r / b):.1f} %")


if __name__ == "__main__":
    main()
