"""`lapdrake sim-driver`: the simulated rig served on the hardware diagram's wire — two FR3s as
drake-franka-driver presents them, the jaws, two BLE loggers, the endoscope stream, scored by the
StageMonitor (lapdrake.sim_driver). Run it in a second process; `lapdrake hardware` with a scenario
whose `station.clock` is `sim_driver` follows its clock."""

from __future__ import annotations

import argparse
import json
import signal
import threading

from lapdrake import arguments
from lapdrake.scenario import ScenarioError, load_scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default=None, help="the simulated rig (default: the shipped diagrams/sim.yaml)")
    parser.add_argument("--hardware-scenario", default=None,
                        help="whose channels, LCM URL and expiry to serve (default: the shipped diagrams/hardware.yaml)")
    parser.add_argument("--duration", type=arguments.duration_s, default=None, help="simulated seconds to serve (default: the scenario's)")
    parser.add_argument("--seed", type=arguments.non_negative_int, default=None, help="the rig's seed: appendix pose and stiffness (default: the scenario's)")
    parser.add_argument("--summary", default=None, help="write the `lapdrake simulate` summary JSON here when it stops")
    parser.add_argument("--placement", default=None, help="write the placement JSON (appendix pose, start q) here at start")
    parser.add_argument("--arm-response", action="store_true",
                        help="the rig's arms answer commands as the FR3 does (station.latency_faithful's measured "
                             "85 ms delay + 205 ms lag; no simulated inference: the hardware side's is real). "
                             "Default: as the scenario says (the shipped ones: an instant arm)")
    parser.add_argument("--no-endoscope", action="store_true", help="serve no endoscope stream")
    parser.add_argument("--free-run", action="store_true",
                        help="let the rig's time run however far the hardware diagram lags (default: at most "
                             "10 ms and a plant step ahead of the hardware diagram's reported progress)")
    parser.add_argument("--endoscope-port", type=int, default=None,
                        help="the MJPEG stream's port on 127.0.0.1 (default: the port of the hardware scenario's "
                             "capture_device when it names http://127.0.0.1:PORT/..., else a free one, printed)")


def rig_scenario(path: str | None, arm_response: bool = False):
    """The rig's scenario: `path` (default: the shipped sim.yaml), with `arm_response` its arms answering
    as the FR3 does and no simulated inference (the hardware process infers for real)."""
    from lapdrake.resources import diagram_file

    scenario = load_scenario(path or diagram_file("sim.yaml"))
    if arm_response:
        scenario = scenario.with_overrides({"station.latency_faithful.enabled": True,
                                            "station.latency_faithful.inference_delay": False,
                                            "station.latency_faithful.arm_response": True})
    return scenario


def run(args: argparse.Namespace) -> int:
    from lapdrake.atomic_files import write_text_atomically
    from lapdrake.resources import diagram_file
    from lapdrake.sim_driver import run_sim_driver
    from lapdrake.stations.config import HardwareStation

    scenario = rig_scenario(args.scenario, args.arm_response)
    hardware = load_scenario(args.hardware_scenario or diagram_file("hardware.yaml")).station
    if not isinstance(hardware, HardwareStation):
        raise ScenarioError("--hardware-scenario must name a !HardwareStation scenario")
    if args.duration is not None and not args.duration > 0:
        raise ScenarioError(f"--duration must be positive, got {args.duration}")
    port = args.endoscope_port
    if port is None:
        from lapdrake.hardware.mjpeg_server import loopback_port
        port = loopback_port(hardware.capture_device) or 0
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())  # stop at the next step and write the summary
    if args.placement:
        from lapdrake.stations.placement import placement_for_seed
        from lapdrake.stations.rig import resolve_rig
        seed = scenario.seed if args.seed is None else args.seed
        write_text_atomically(args.placement, placement_for_seed(scenario.station, resolve_rig(scenario.rig), seed).to_json())
    summary = run_sim_driver(scenario, hardware, duration_s=args.duration, seed=args.seed,
                             stream_endoscope=not args.no_endoscope, stop=stop, endoscope_port=port,
                             pace_to_hardware=not args.free_run)
    if args.summary:
        write_text_atomically(args.summary, json.dumps(summary, indent=2))
    return 0
