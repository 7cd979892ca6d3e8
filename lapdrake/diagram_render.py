"""Rendering a Drake diagram's Graphviz description to a file (SVG, PNG or PDF) with `dot`."""

from __future__ import annotations

import os
import shutil
import subprocess

FORMATS = ("svg", "png", "pdf")


class GraphvizNotFound(RuntimeError):
    """Graphviz's `dot` is not installed."""


def render_graphviz(dot_string: str, out_path: str | os.PathLike, fmt: str | None = None,
                    dot: str | None = None, timeout_s: float = 120.0) -> str:
    """Writes `dot_string` rendered by `dot -T<fmt>` to `out_path`; returns the path.

    fmt: "svg", "png" or "pdf"; by default the extension of `out_path` (else svg).
    Raises GraphvizNotFound when `dot` is missing and RuntimeError when it rejects the input.
    """
    out_path = os.fspath(out_path)
    if fmt is None:
        ext = os.path.splitext(out_path)[1].lstrip(".").lower()
        fmt = ext if ext in FORMATS else "svg"
    if fmt not in FORMATS:
        raise ValueError(f"format {fmt!r}: expected one of {FORMATS}")
    dot = dot or shutil.which("dot")
    if dot is None:
        raise GraphvizNotFound("Graphviz `dot` is not on PATH: install graphviz (apt-get install -y graphviz)")
    parent = os.path.dirname(os.path.abspath(out_path))
    os.makedirs(parent, exist_ok=True)
    result = subprocess.run([dot, f"-T{fmt}", "-o", out_path], input=dot_string.encode(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, timeout=timeout_s)
    if result.returncode != 0:
        raise RuntimeError(f"dot failed (exit {result.returncode}): {result.stderr.decode(errors='replace')}")
    return out_path


def render_diagram(diagram, out_path: str | os.PathLike, max_depth: int = 2, fmt: str | None = None) -> str:
    """Renders a pydrake Diagram (or any System) to `out_path`, down to `max_depth` levels."""
    return render_graphviz(diagram.GetGraphvizString(max_depth=max_depth), out_path, fmt)
