"""The `lapdrake` console script: one subcommand per application in `apps/` (lapdrake.apps).

Each application module defines `add_arguments(parser)` and `run(args) -> int` and stays a thin layer
over library functions that tests call directly. A bad scenario (lapdrake.scenario.ScenarioError, which
names the key) ends any subcommand here, the same way: its message on stderr, exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# Subcommand name -> (module in lapdrake.apps, one-line help).
SUBCOMMANDS = {
    "simulate": ("simulate", "run simulated appendectomy episodes (scripted surgeon or a policy)"),
    "diagram": ("diagram", "render the diagram a scenario builds (Graphviz SVG)"),
    "identify": ("identify", "identify per-channel logger latency with the swept-sine protocol"),
    "demos": ("demos", "generate a synthetic demonstration corpus in a released layout"),
    "corpus": ("corpus", "inventory and quality check of a corpus before training (corpus check DIR)"),
    "replay": ("replay", "replay recorded episodes through the latency compensator"),
    "train": ("train", "train the diffusion policy"),
    "train-phase": ("train_phase", "train the causal TCN phase predictor"),
    "gates": ("gates", "event-level acceptance gates of a checkpoint on held-out episodes"),
    "evaluate": ("evaluate", "the paper's closed-loop protocol: seeded episodes on Ray, counts with Wilson intervals"),
    "sweep": ("sweep", "a study of configurations (train or reuse, evaluate) on Ray, as the paper's Table 2"),
}


def _available():
    for name, (module, help_text) in SUBCOMMANDS.items():
        try:
            yield name, importlib.import_module(f"lapdrake.apps.{module}"), help_text
        except ModuleNotFoundError as e:
            if e.name != f"lapdrake.apps.{module}":
                raise


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="lapdrake", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for name, module, help_text in _available():
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    args = parser.parse_args(argv)
    from lapdrake.scenario import ScenarioError
    try:
        return int(args._run(args) or 0)
    except ScenarioError as e:
        print(f"lapdrake {args.command}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
