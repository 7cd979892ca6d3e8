"""`lapdrake evaluate`: the paper's closed-loop protocol (16 seeded 15 s episodes), one Ray task per episode.

    lapdrake evaluate [--policy CKPT|selected] [--episodes 16] [--duration 15] [--seed FIRST] [--phase oracle|manual|tcn]
                      [--cell instant|latency_faithful|blind_image|open_loop_replay [--replay-pairs DIR]]
                      [--workers N] [--ray-address ADDR] --out DIR
    lapdrake evaluate --selection --policy CKPT --replay-pairs PAIRS [--scenario S] [--episodes 16] --out DIR

Without --policy it evaluates the scripted surgeon; `--policy selected` the selected policy that ships
(models/policy_selected, docs/selection.md). Writes DIR/episodes/seed_<n>.json as each episode
finishes, DIR/summary.json (the `lapdrake simulate` summary plus counts, Wilson 95 % intervals and the
full approach) and DIR/timeline.png. Run again with the same options to resume. See
lapdrake.evaluation.evaluate. `--cell` runs one protocol cell of a policy (lapdrake.evaluation.baselines);
`--selection` its four cells on the same seeds and DIR/selection_deployed.json (docs/selection.md).
"""

from __future__ import annotations

import sys

from lapdrake import arguments
from lapdrake.scenario import load_scenario


def add_arguments(parser):
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (resumed if it holds this evaluation)")
    parser.add_argument("--policy", type=arguments.policy_checkpoint, default=None, metavar="CKPT.pt",
                        help="a trained policy (default: scripted surgeon; `selected`: the selected policy that ships)")
    parser.add_argument("--episodes", type=arguments.positive_int, default=16, help="episodes, seeds FIRST, FIRST+1, ... (default 16)")
    parser.add_argument("--duration", type=arguments.duration_s, default=15.0, help="seconds per episode (default 15)")
    parser.add_argument("--seed", type=arguments.non_negative_int, default=0, help="first seed (default 0)")
    parser.add_argument("--phase", default=None, help="phase source for the policy: oracle, manual or tcn "
                        "(default: the scenario's, oracle)")
    parser.add_argument("--phase-ckpt", default=None, metavar="PHASE.pt", help="TCN phase predictor for --phase tcn")
    parser.add_argument("--workers", type=int, default=None,
                        help="parallel episodes (local Ray with N CPUs; default: 1, or the cluster's with "
                             "--ray-address); 1 without an address runs in this process")
    parser.add_argument("--ray-address", default=None, metavar="HOST:PORT",
                        help="a running Ray cluster (ray start --head); 'auto' finds a local one")
    parser.add_argument("--scenario", default=None, help="scenario YAML (default: diagrams/sim.yaml)")
    parser.add_argument("--latency-faithful", action="store_true",
                        help="the SimStation's station.latency_faithful on: the FR3's measured command response "
                             "and the policy's measured inference time, in simulated time")
    parser.add_argument("--cell", default=None, choices=("instant", "latency_faithful", "blind_image", "open_loop_replay"),
                        help="a protocol cell of --policy (lapdrake.evaluation.baselines): the instant or the "
                             "latency-faithful loop, or a blind row: the image held at the episode's first frame, "
                             "or the mean demonstration of --replay-pairs replayed on the oracle phase clock")
    parser.add_argument("--replay-pairs", default=None, metavar="DIR",
                        help="training pairs (lapdrake replay --export) whose mean --cell open_loop_replay replays")
    parser.add_argument("--selection", action="store_true",
                        help="the selection of --policy in the deployed loop: the four cells (instant, "
                             "latency_faithful, blind_image, open_loop_replay with --replay-pairs) on the same "
                             "seeds, into OUT/<cell>/, and OUT/selection_deployed.json with each blind row's "
                             "Fisher p on full approach against the policy (lapdrake.evaluation.selection)")
    parser.add_argument("--note", default="", help="with --selection: the `note` of selection_deployed.json")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--profile", action="store_true",
                        help="profile each episode run (in its task); print the merged profile and write "
                             "OUT/profile.json (and its wall-time timeline, OUT/profile_timeline.png)")


def _fail(message: str) -> int:
    print(f"lapdrake evaluate: {message}", file=sys.stderr)
    return 2


def _selection(scenario, args, cluster) -> int:
    from lapdrake.evaluation.evaluate import EvaluationError
    from lapdrake.evaluation.selection import format_selection, run_selection

    for flag, given in (("--cell", args.cell), ("--latency-faithful", args.latency_faithful),
                        ("--phase-ckpt", args.phase_ckpt), ("--profile", args.profile)):
        if given:
            return _fail(f"--selection runs its own cells on the oracle phase: no {flag}")
    if not args.policy:
        return _fail("--selection needs --policy CKPT")
    if not args.replay_pairs:
        return _fail("--selection needs --replay-pairs DIR (the pairs whose mean open_loop_replay replays)")
    try:
        run = run_selection(scenario, args.policy, args.replay_pairs, args.out, episodes=args.episodes,
                            first_seed=args.seed, duration_s=args.duration, cluster=cluster, note=args.note,
                            progress=not args.no_progress, scenario_name=args.scenario or "diagrams/sim.yaml")
    except EvaluationError as e:
        return _fail(str(e))
    except ConnectionError as e:
        return _fail(f"--ray-address {args.ray_address}: {e}".splitlines()[0])
    print(f"selection of {args.policy}: {args.episodes} seeds from {args.seed}, {run.wall_s:.1f} s wall")
    print("\n".join(format_selection(run.result)))
    print(f"result: {run.path}")
    for cell, seeds in sorted(run.failed.items()):
        for seed, message in sorted(seeds.items()):
            print(f"{cell} seed {seed} failed: {message}", file=sys.stderr)
    return 1 if run.failed else 0


def _cell_scenario(scenario, args):
    """The scenario of `--cell` (lapdrake.evaluation.baselines); open_loop_replay writes the mean
    demonstration of --replay-pairs to OUT/mean_demonstration.npz first."""
    from pathlib import Path

    from lapdrake.evaluation.baselines import configure_cell, write_mean_demonstration
    from lapdrake.evaluation.evaluate import EvaluationError

    if args.phase_ckpt:
        raise EvaluationError("--cell runs on the oracle phase clock: no --phase-ckpt")
    replay = None
    if args.cell == "open_loop_replay":
        if not args.replay_pairs:
            raise EvaluationError("--cell open_loop_replay needs --replay-pairs DIR")
        if not Path(args.replay_pairs).exists():
            raise EvaluationError(f"--replay-pairs {args.replay_pairs}: no such folder")
        try:
            replay = write_mean_demonstration(args.replay_pairs, Path(args.out) / "mean_demonstration.npz")
        except (OSError, KeyError, ValueError) as e:
            raise EvaluationError(f"--replay-pairs {args.replay_pairs}: {e}".splitlines()[0]) from None
    return configure_cell(scenario, args.cell, args.policy, replay, args.phase)


def run(args) -> int:
    from lapdrake.tasks import Cluster
    from lapdrake.evaluation.evaluate import EvaluationError, configure, evaluate, format_summary

    cluster = Cluster.from_arguments(args.workers, args.ray_address)  # a ValueError exits 2 (lapdrake.cli)
    if args.phase is not None and not args.policy:
        return _fail("--phase applies to a policy: give --policy CKPT")
    scenario = load_scenario(args.scenario)  # a ScenarioError exits 2 naming the key (lapdrake.cli)
    if args.selection:
        return _selection(scenario, args, cluster)
    if args.replay_pairs and args.cell != "open_loop_replay":
        return _fail("--replay-pairs is for --cell open_loop_replay")
    if args.cell and args.latency_faithful:
        return _fail("--cell names the loop: --cell latency_faithful, not --latency-faithful with --cell")
    try:
        if args.cell:
            scenario = _cell_scenario(scenario, args)
        else:
            scenario = configure(scenario, args.policy, args.phase, args.phase_ckpt,
                                 latency_faithful=args.latency_faithful or None)
        result = evaluate(scenario, args.out, episodes=args.episodes, first_seed=args.seed,
                          duration_s=args.duration, cluster=cluster, progress=not args.no_progress,
                          profile=args.profile)
    except EvaluationError as e:
        return _fail(str(e))
    except ConnectionError as e:
        return _fail(f"--ray-address {args.ray_address}: {e}".splitlines()[0])
    s = result.summary
    print(f"{s['n']} episodes of {args.duration:g} s ({s['protocol']['driver']}); ran {len(result.ran)}, "
          f"kept {len(result.kept)}, in {result.wall_s:.1f} s wall")
    print("\n".join(format_summary(s)))
    if result.profile is not None:
        print(f"profile of the {len(result.ran)} episode(s) run (shares of their simulation wall time):")
        print(result.profile.table())
        timeline = result.out_dir / "profile_timeline.png"
        print(f"profile: {result.out_dir / 'profile.json'}"
              + (f"; wall-time timeline: {timeline}" if result.profile.timeline else ""))
    print(f"summary: {result.out_dir / 'summary.json'}; timeline: {result.out_dir / 'timeline.png'}")
    if result.failed:
        for seed, message in sorted(result.failed.items()):
            print(f"seed {seed} failed: {message}", file=sys.stderr)
        return 1
    return 0
