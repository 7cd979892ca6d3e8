"""Thin apps over library functions, and what repeated builds leave behind."""

from lapdrake import cli
from lapdrake.builder import build_diagram
from lapdrake.resources import diagram_file
from lapdrake.scenario import load_scenario


def test_every_subcommand_reports_a_bad_scenario_naming_the_key(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("scenario:\n  station: !SimStation\n    appendix: {youngs_modulus_pa: 5.0e8}\n")
    for command in (["simulate", "--duration", "0.1"], ["demos", "--layout", "invivo", "--out", str(tmp_path)],
                    ["diagram", "--out", str(tmp_path / "d.svg")]):
        assert cli.main(command + ["--scenario", str(bad)]) == 2
        err = capsys.readouterr().err
        assert f"lapdrake {command[0]}:" in err and "station.appendix.youngs_modulus_pa" in err


def test_builds_share_one_appendix_mesh_file(tmp_path):
    scenario = load_scenario(diagram_file("sim.yaml"))
    scenario.station.camera.enabled = False
    from lapdrake.stations import sim_station
    before = set(sim_station.MESH_CACHE_DIR.glob("*")) if sim_station.MESH_CACHE_DIR.exists() else set()
    for seed in (0, 1):
        build_diagram(scenario, seed=seed)
    after = set(sim_station.MESH_CACHE_DIR.glob("*"))
    assert len(after - before) <= 1  # the first build may write it; the second reuses it
    assert not any(p.suffix == ".partial" for p in after)
