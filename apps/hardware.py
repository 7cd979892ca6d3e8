"""`lapdrake hardware`: the hardware diagram on the wall clock — two FR3s via drake-franka-driver over
LCM, the loggers over BLE, the endoscope, the console's keys (lapdrake.hardware_run)."""

from __future__ import annotations

import argparse
import json
import sys

from lapdrake import arguments
from lapdrake.atomic_files import write_text_atomically
from lapdrake.scenario import ScenarioError, load_scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default=None, help="scenario YAML (default: the shipped diagrams/hardware.yaml)")
    parser.add_argument("--simulated-driver", action="store_true",
                        help="simulated FR3 drivers and BLE loggers in this process (memq://)")
    parser.add_argument("--real-hardware", action="store_true",
                        help="command real robots (the scenario must also say station.real_hardware: true)")
    parser.add_argument("--policy", type=arguments.policy_checkpoint, default=None,
                        help="policy checkpoint (control.driver: policy; `selected`: the selected policy that ships)")
    parser.add_argument("--driver", choices=("scripted",), default=None,
                        help="scripted: the scripted surgeon drives (only against `lapdrake sim-driver`, "
                             "station.clock: sim_driver), planning from the rig the sim-driver was seeded with")
    parser.add_argument("--seed", type=arguments.non_negative_int, default=None,
                        help="with --driver scripted: the sim-driver's seed (the appendix pose it placed); with "
                             "--policy: the sim-driver's seed, for the trocars its scene placed (a widened scene "
                             "moves them: diagrams/sim_wide.yaml)")
    parser.add_argument("--sim-scenario", default=None,
                        help="with --driver scripted or --seed: the sim-driver's scenario (default: the shipped diagrams/sim.yaml)")
    parser.add_argument("--duration", type=arguments.duration_s, default=None, help="seconds of control (default: the scenario's)")
    parser.add_argument("--dry-run", action="store_true",
                        help="connect, run the hand-over check, print the latency budget and j0; command nothing")
    parser.add_argument("--auto-operator", action="store_true",
                        help="with --simulated-driver: arm and hold the dead-man for the whole run (no keyboard)")
    parser.add_argument("--record", default=None, help="record the run to this MCAP file")
    parser.add_argument("--meshcat", action="store_true", help="draw the measured state in Meshcat (prints the URL)")
    parser.add_argument("--summary", default=None, help="write the run's summary JSON here")
    parser.add_argument("--serve-drivers", action="store_true",
                        help="be the other side of the wire: simulated FR3 drivers on the scenario's LCM URL "
                             "for --duration (run it in a second process, inside a private network namespace)")


def run(args: argparse.Namespace) -> int:
    from lapdrake.hardware.operator_input import ScriptedKeys
    from lapdrake.hardware_run import RIG_LOST_EXIT_STATUS, check_may_command, run_hardware, serve_simulated_drivers
    from lapdrake.resources import diagram_file

    scenario = load_scenario(args.scenario or diagram_file("hardware.yaml"))
    if args.driver == "scripted" and getattr(scenario.station, "clock", None) != "sim_driver":
        # Said first: the scripted surgeon plans for the simulated rig, never for real robots.
        raise ScenarioError("--driver scripted drives the simulated rig: the scenario needs "
                            "`station.clock: sim_driver` (run it against `lapdrake sim-driver`)")
    if not args.serve_drivers:  # (the drivers check their scenario themselves)
        check_may_command(scenario, args.simulated_driver, args.real_hardware)  # before any notice below
    if args.serve_drivers:
        summary = serve_simulated_drivers(scenario, args.duration or scenario.duration_s)
        if args.summary:
            write_text_atomically(args.summary, json.dumps(summary, indent=2))
        return 0
    if args.policy and args.driver:
        raise ScenarioError("--policy and --driver scripted: choose one")
    if args.policy:
        scenario = scenario.with_overrides({"control.driver": "policy", "control.policy_checkpoint": args.policy})
    placement = None
    if args.driver == "scripted":
        from lapdrake.stations.placement import placement_for_seed
        from lapdrake.stations.rig import resolve_rig
        scenario = scenario.with_overrides({"control.driver": "scripted"})  # needs station.clock: sim_driver
        sim = load_scenario(args.sim_scenario or diagram_file("sim.yaml"))
        placement = placement_for_seed(sim.station, resolve_rig(scenario.rig),
                                       sim.seed if args.seed is None else args.seed)
        scenario.rig = placement.rig_config(scenario.rig)  # the trocars where the sim-driver's scene put them
    elif args.seed is not None and args.policy:  # the control stack's trocars where the sim-driver's scene put them
        from lapdrake.stations.placement import placement_for_seed
        from lapdrake.stations.rig import resolve_rig
        sim = load_scenario(args.sim_scenario or diagram_file("sim.yaml"))
        scenario.rig = placement_for_seed(sim.station, resolve_rig(scenario.rig), args.seed).rig_config(scenario.rig)
    elif args.seed is not None:
        raise ScenarioError("--seed is the sim-driver's, for --driver scripted or --policy")
    follows = scenario.station.clock == "sim_driver"
    if args.auto_operator and not (args.simulated_driver or follows):
        raise ScenarioError("--auto-operator holds the dead-man for you: only with --simulated-driver or "
                            "against the sim-driver (station.clock: sim_driver)")
    operator = None
    if args.auto_operator:
        end = (args.duration or scenario.duration_s) + 30.0
        operator = ScriptedKeys([(0.0, "a")] + ScriptedKeys.held(" ", 0.0, end))
    elif scenario.station.operator_input == "terminal" and not sys.stdin.isatty():
        # Nobody at a keyboard: disarmed, no dead-man.
        scenario = scenario.with_overrides({"station.operator_input": "scripted"})
        print("lapdrake hardware: stdin is not a terminal: no console keys (disarmed, dead-man released)",
              file=sys.stderr)
    meshcat = None
    if args.meshcat:
        from lapdrake.meshcat_server import start_meshcat
        meshcat = start_meshcat()
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    summary = run_hardware(scenario, simulated_driver=args.simulated_driver, real_hardware=args.real_hardware,
                           duration_s=args.duration, dry_run=args.dry_run, record_path=args.record,
                           operator=operator, meshcat=meshcat, placement=placement)
    if args.summary:
        write_text_atomically(args.summary, json.dumps(summary, indent=2))
    if summary.get("rig_lost"):  # one line, after the summary is written (lapdrake.hardware_run.rig_lost)
        print(f"lapdrake hardware: {summary['rig_lost']['line']}"
              + (f"; summary in {args.summary}" if args.summary else ""), file=sys.stderr, flush=True)
        return RIG_LOST_EXIT_STATUS
    return 0
