"""`lapdrake diagram`: render the diagram a scenario builds as a Graphviz SVG (or PNG/PDF)."""

from __future__ import annotations

import argparse
import sys

from lapdrake.diagram_render import GraphvizNotFound, render_diagram


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", default="diagrams/sim.yaml", help="scenario YAML (default: %(default)s)")
    parser.add_argument("--out", required=True, help="output file; .svg, .png or .pdf")
    parser.add_argument("--max-depth", type=int, default=2, help="diagram nesting depth drawn (default: %(default)s)")


class ScenarioFailure(RuntimeError):
    """The scenario file is missing or invalid (the message says which key)."""


def build_from_scenario(path: str):
    """The Diagram that `lapdrake.builder.build_diagram` builds from the scenario file (no Meshcat)."""
    from lapdrake.builder import build_diagram
    from lapdrake.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(path)
    except ScenarioError as e:
        raise ScenarioFailure(str(e)) from e
    built = build_diagram(scenario)
    if isinstance(built, tuple):  # (diagram, handles)
        return built[0]
    return getattr(built, "diagram", built)


def run(args: argparse.Namespace) -> int:
    try:
        diagram = build_from_scenario(args.scenario)
    except ScenarioFailure as e:
        print(f"lapdrake diagram: {e}", file=sys.stderr)
        return 2
    try:
        out = render_diagram(diagram, args.out, max_depth=args.max_depth)
    except GraphvizNotFound as e:
        print(f"lapdrake diagram: {e}", file=sys.stderr)
        return 2
    print(out)
    return 0
