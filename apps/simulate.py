"""`lapdrake simulate`: simulated bimanual appendectomy episodes (scripted surgeon or a trained policy)."""

from __future__ import annotations

import contextlib
import sys

from lapdrake import arguments
from lapdrake.scenario import load_scenario


def add_arguments(parser):
    parser.add_argument("--scenario", default=None, help="scenario YAML (default: diagrams/sim.yaml)")
    parser.add_argument("--duration", type=arguments.duration_s, default=None, help="seconds per episode (default: scenario, 15)")
    parser.add_argument("--seed", type=arguments.non_negative_int, default=None, help="first episode seed (default: scenario seed)")
    parser.add_argument("--episodes", type=arguments.positive_int, default=1, help="number of episodes (default 1)")
    parser.add_argument("--one-diagram", action="store_true",
                        help="build once and seed each episode through the Context (logger noise, surgeon); "
                             "the appendix stays the first seed's")
    parser.add_argument("--meshcat", action="store_true", help="visualise in Meshcat (prints the URL)")
    parser.add_argument("--meshcat-open", action="store_true",
                        help="let Meshcat listen on all network interfaces (default: localhost only)")
    parser.add_argument("--record", default=None, metavar="RUN.mcap", help="record an MCAP of the run")
    parser.add_argument("--summary", default=None, metavar="OUT.json", help="write the summary JSON")
    parser.add_argument("--policy", type=arguments.policy_checkpoint, default=None, metavar="CKPT.pt",
                        help="drive with a trained policy (`selected`: the selected policy that ships, docs/selection.md)")
    parser.add_argument("--profile", action="store_true",
                        help="print where the wall time went: each Python system's callbacks and the C++ rest")
    parser.add_argument("--profile-json", default=None, metavar="PROFILE.json",
                        help="also write the profile as JSON, and its wall-time timeline beside it as "
                             "PROFILE_timeline.png (implies --profile)")
    parser.add_argument("--phase", default=None, choices=("manual", "tcn", "oracle"),
                        help="phase source for the policy (default: scenario, oracle)")
    parser.add_argument("--phase-ckpt", default=None, metavar="PHASE.pt",
                        help="TCN phase predictor checkpoint for --phase tcn (lapdrake train-phase)")


def run(args) -> int:
    from lapdrake.simulation import run_episodes, write_summary

    if args.one_diagram and args.record:
        print("lapdrake simulate: --record needs a diagram per episode; drop --one-diagram", file=sys.stderr)
        return 2
    overrides = {}
    if args.policy:
        overrides.update({"control.driver": "policy", "control.policy_checkpoint": args.policy})
    if args.phase:
        overrides["control.phase_source"] = args.phase
    if args.phase_ckpt:
        overrides["control.phase_checkpoint"] = args.phase_ckpt
    scenario = load_scenario(args.scenario, overrides)  # a ScenarioError exits 2 naming the key (lapdrake.cli)
    if scenario.control.driver == "policy":  # read once now: a bad file exits 2 before the episode starts
        from lapdrake.learning.policy import load_checkpoint
        load_checkpoint(scenario.control.policy_checkpoint)
        if scenario.control.phase_source == "tcn" and scenario.control.phase_checkpoint:
            from lapdrake.learning.phase_tcn import load_phase_predictor
            load_phase_predictor(scenario.control.phase_checkpoint)
    meshcat = None
    if args.meshcat:
        from lapdrake.meshcat_server import start_meshcat
        meshcat = start_meshcat(open_to_network=args.meshcat_open)
        print(f"Meshcat: {meshcat.web_url()}", flush=True)
    first = scenario.seed if args.seed is None else args.seed
    profiler = None
    if args.profile or args.profile_json:
        from lapdrake.profiling import SystemProfiler
        profiler = SystemProfiler()
    with profiler if profiler is not None else contextlib.nullcontext():
        summary = run_episodes(scenario, range(first, first + args.episodes), args.duration,
                               meshcat=meshcat, record_path=args.record, one_diagram=args.one_diagram)
    for ep in summary["episodes"]:
        reached = [name for name, ok in ep["stages"].items() if ok]
        print(f"seed {ep['seed']}: stages {reached or 'none'}; violation {ep['trocar_violation']}; "
              f"peak RCM left {ep['max_rcm_error_mm']['left']:.3f} mm right {ep['max_rcm_error_mm']['right']:.3f} mm; "
              f"energy {ep['energy']['granted_s']:.2f} s; real-time factor {ep['realtime_factor']:.2f}")
    if profiler is not None:
        print(profiler.table())
        if args.profile_json:
            plot = profiler.write_json(args.profile_json, episodes=summary["episodes"])
            print(f"profile: {args.profile_json}" + (f"; wall-time timeline: {plot}" if plot else ""))
    if args.summary:
        write_summary(summary, args.summary)
        print(f"summary: {args.summary}")
    if args.meshcat:
        # No Meshcat recording: recordings do not capture the deformable appendix, so a replay would
        # show it frozen. The page keeps the final state.
        print("Meshcat shows the final state; press Ctrl-C to exit.", flush=True)
        try:
            import time
            while sys.stdin is not None and sys.stdin.isatty():
                time.sleep(1)
        except KeyboardInterrupt:
            pass
    return 0

