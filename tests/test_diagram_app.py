"""`lapdrake diagram` and render_graphviz, on a small diagram built here (not the full builder)."""

import shutil

import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Gain

from lapdrake import cli
from lapdrake.apps import diagram as diagram_app
from lapdrake.diagram_render import GraphvizNotFound, render_diagram, render_graphviz

needs_dot = pytest.mark.skipif(shutil.which("dot") is None,
                               reason="Graphviz `dot` is absent (apt-get install -y graphviz; CI installs it)")


def _small_diagram():
    builder = DiagramBuilder()
    source = builder.AddNamedSystem("jaw_source", ConstantVectorSource([0.5]))
    gain = builder.AddNamedSystem("jaw_gain", Gain(2.0, 1))
    builder.Connect(source.get_output_port(), gain.get_input_port())
    builder.ExportOutput(gain.get_output_port(), "jaw_command")
    diagram = builder.Build()
    diagram.set_name("small")
    return diagram


@needs_dot
def test_render_graphviz_writes_svg_naming_the_systems(tmp_path):
    out = render_graphviz(_small_diagram().GetGraphvizString(max_depth=2), tmp_path / "d.svg")
    svg = open(out).read()
    assert svg.lstrip().startswith("<?xml") and "<svg" in svg
    assert "jaw_source" in svg and "jaw_gain" in svg and "jaw_command" in svg


@needs_dot
def test_format_follows_the_extension(tmp_path):
    out = render_diagram(_small_diagram(), tmp_path / "nested" / "d.png")
    assert open(out, "rb").read(8) == b"\x89PNG\r\n\x1a\n"


def test_missing_dot_is_a_clear_error(tmp_path, monkeypatch):
    monkeypatch.setattr("lapdrake.diagram_render.shutil.which", lambda name: None)
    with pytest.raises(GraphvizNotFound, match="install graphviz"):
        render_graphviz("digraph { a -> b }", tmp_path / "d.svg")


@needs_dot
def test_cli_renders_the_scenario_diagram(tmp_path, monkeypatch, capsys):
    built = []
    monkeypatch.setattr(diagram_app, "build_from_scenario", lambda path: built.append(path) or _small_diagram())
    out = tmp_path / "sim.svg"
    assert cli.main(["diagram", "--scenario", "diagrams/sim.yaml", "--out", str(out)]) == 0
    assert built == ["diagrams/sim.yaml"]
    assert "jaw_gain" in out.read_text()
    assert capsys.readouterr().out.strip() == str(out)


def test_cli_without_dot_exits_2(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(diagram_app, "build_from_scenario", lambda path: _small_diagram())
    monkeypatch.setattr("lapdrake.diagram_render.shutil.which", lambda name: None)
    assert cli.main(["diagram", "--out", str(tmp_path / "x.svg")]) == 2
    assert "dot" in capsys.readouterr().err



def test_cli_reports_a_bad_scenario(tmp_path, monkeypatch, capsys):
    def fail(path):
        raise diagram_app.ScenarioFailure(f"scenario file not found: {path}")

    monkeypatch.setattr(diagram_app, "build_from_scenario", fail)
    assert cli.main(["diagram", "--scenario", "nope.yaml", "--out", str(tmp_path / "x.svg")]) == 2
    assert "scenario file not found: nope.yaml" in capsys.readouterr().err
