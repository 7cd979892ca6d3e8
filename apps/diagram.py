"""`lapdrake diagram`: render the diagram a scenario builds as a Graphviz SVG (or PNG/PDF)."""

from __future__ import annotations

import argparse
import sys

from lapdrake import arguments
from lapdrake.diagram_render import GraphvizNotFound, render_diagram
from lapdrake.scenario import ScenarioError, load_scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default=None, help="scenario YAML (default: the shipped diagrams/sim.yaml)")
    parser.add_argument("--out", required=True, help="output file; .svg, .png or .pdf")
    parser.add_argument("--max-depth", type=arguments.non_negative_int, default=2, help="diagram nesting depth drawn (default: %(default)s)")


# The scenario file is missing or invalid: lapdrake.cli reports it (naming the key) and exits 2.
ScenarioFailure = ScenarioError


def build_from_scenario(path: str | None):
    """The Diagram that `lapdrake.builder.build_diagram` builds from the scenario file (no Meshcat)."""
    from lapdrake.builder import build_diagram
    return build_diagram(load_scenario(path)).diagram


def run(args: argparse.Namespace) -> int:
    diagram = build_from_scenario(args.scenario)
    try:
        out = render_diagram(diagram, args.out, max_depth=args.max_depth)
    except GraphvizNotFound as e:
        print(f"lapdrake diagram: {e}", file=sys.stderr)
        return 2
    print(out)
    return 0
