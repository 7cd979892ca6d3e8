"""`lapdrake gates`: the paper's event-level acceptance gates of a checkpoint on held-out episodes.

    lapdrake gates --ckpt ckpt.pt --data DIR [--json out.json] [--anchor-period-s 0.1]

Held out = the last 5 % of episodes in recording order (sorted file names), as in training. Prints a
table (and writes JSON with --json): every jaw and energy gate on the stream the ChunkExecutor executes,
the raw step-0 reading beside it, jaw timing in ms; a gate that clears its threshold by less than its
resolution is AT LIMIT, not passed. The exit code is 0 when every gate passes (ACCEPTED), 1 otherwise.
The gates and their definitions are in lapdrake.learning.gates.
"""

from __future__ import annotations

import argparse
import sys

from lapdrake import arguments
from lapdrake.atomic_files import write_text_atomically


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from lapdrake.learning.gates import GateParams

    defaults = GateParams()
    parser.add_argument("--ckpt", type=arguments.policy_checkpoint, required=True,
                        help="policy checkpoint (`selected`: the selected policy that ships)")
    parser.add_argument("--data", required=True, help="folder of exported episode .npz files")
    parser.add_argument("--json", default=None, help="also write the report as JSON to this file")
    parser.add_argument("--anchor-period-s", type=arguments.positive, default=defaults.anchor_period_s,
                        help="policy period: anchor spacing and the jaw-timing tolerance (s)")
    parser.add_argument("--seed", type=arguments.non_negative_int, default=0, help="DDIM noise seed")
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scenario", default=None,
                        help="scenario YAML whose control.executor executes the jaw and energy channels "
                             "(default: diagrams/sim.yaml, what the closed loop runs)")


def run(args: argparse.Namespace) -> int:
    import functools

    from lapdrake.evaluation.executed_stream import executed_stream
    from lapdrake.learning.gates import GateParams, evaluate_checkpoint
    from lapdrake.scenario import ScenarioError, load_scenario

    try:
        executor = load_scenario(args.scenario).control.executor
    except ScenarioError as e:
        print(f"lapdrake gates: {e}", file=sys.stderr)
        return 2
    report = evaluate_checkpoint(args.ckpt, args.data, GateParams(anchor_period_s=args.anchor_period_s),
                                 seed=args.seed, device=args.device,
                                 execute=functools.partial(executed_stream, executor_params=executor))
    print(report.table())
    if args.json:
        write_text_atomically(args.json, report.to_json() + "\n")
    return 0 if report.passed else 1
