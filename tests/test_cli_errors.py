"""Bad input is one line naming what was wrong and a non-zero exit, never a traceback (issue: bad input)."""

import pytest
import torch
import yaml
from hypothesis import HealthCheck, given, settings, strategies as st

from lapdrake.cli import main
from lapdrake.latency import LatencyTableError, loads_latency_table
from lapdrake.scenario import ScenarioError, load_scenario


def _one_line_error(capsys, *needles):
    err = capsys.readouterr().err
    assert "Traceback" not in err and err.strip().count("\n") == 0, err
    for needle in needles:
        assert needle in err, err
    return err


@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--duration", "-1"], "argument --duration: -1 must be > 0"),
    (["simulate", "--duration", "nan"], "argument --duration: nan is not a finite number"),
    (["simulate", "--seed", "-3"], "argument --seed: -3 must be >= 0"),
    (["simulate", "--episodes", "0"], "argument --episodes: 0 must be >= 1"),
    (["train", "--data", "/nonexistent/pairs", "--out", "/tmp/x.pt"], "no episode .npz files"),
])
def test_bad_arguments_are_one_line_and_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    _one_line_error(capsys, needle)


def test_an_output_path_that_cannot_be_written_fails_before_the_simulation(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    assert main(["simulate", "--summary", str(tmp_path / "file" / "s.json")]) == 2
    _one_line_error(capsys, "cannot write --summary")


@pytest.mark.parametrize("content", [b"garbage", b"PK\x03\x04cut", None])
def test_a_bad_checkpoint_names_the_file_and_never_suggests_unsafe_loading(tmp_path, capsys, content):
    path = tmp_path / "ckpt.pt"
    if content is None:
        torch.save({"x": torch.zeros(2)}, path)   # a tensor file, but not a lapdrake checkpoint
    else:
        path.write_bytes(content)
    assert main(["gates", "--ckpt", str(path), "--data", str(tmp_path)]) == 2
    err = _one_line_error(capsys, str(path), "not a")
    assert "weights_only" not in err


def test_debug_shows_the_traceback(tmp_path):
    path = tmp_path / "ckpt.pt"
    path.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="not a readable lapdrake policy checkpoint"):
        main(["--debug", "gates", "--ckpt", str(path), "--data", str(tmp_path)])


def test_scenario_numbers_read_as_yaml_1_2_and_duplicate_keys_are_refused(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("scenario:\n  station: !SimStation\n    appendix: {youngs_modulus_pa: 2e4}\n  duration_s: 1e1\n")
    s = load_scenario(path)
    assert s.station.appendix.youngs_modulus_pa == 2e4 and s.duration_s == 10.0
    path.write_text("scenario:\n  duration_s: 1.0\n  duration_s: 2.0\n")
    with pytest.raises(ScenarioError, match="`duration_s` is given twice"):
        load_scenario(path)


_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                     st.text(max_size=8), st.lists(st.floats(allow_nan=False, width=32), max_size=4))


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(control=st.dictionaries(st.sampled_from(["driver", "trocar_violation_m", "policy_period_s",
                                                "interlock", "governor", "bogus"]),
                               st.one_of(_scalars, st.dictionaries(st.sampled_from(
                                   ["period_s", "activation_threshold", "jaw_closed_max", "stale_after_s",
                                    "x"]), _scalars, max_size=3)), max_size=4),
       duration=_scalars)
def test_random_scenarios_of_the_right_shape_raise_only_scenario_errors(tmp_path, control, duration):
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump({"scenario": {"duration_s": duration, "control": control}}))
    try:
        load_scenario(path)
    except ScenarioError:
        pass


@settings(max_examples=60, deadline=None)
@given(table=st.dictionaries(st.sampled_from(["attitude", "depth", "jaw", "endoscope_ms", "depth_gain", "zz"]),
                             st.one_of(_scalars, st.dictionaries(st.sampled_from(["L_ms", "T_ms", "q"]), _scalars,
                                                                 max_size=3)), max_size=6))
def test_random_latency_tables_raise_only_latency_table_errors(table):
    try:
        loads_latency_table(yaml.safe_dump(table))
    except LatencyTableError:
        pass


@pytest.mark.parametrize("argv", [["train", "--data", "x", "--out", "{bad}/ckpt.pt"],
                                  ["identify", "--report", "{bad}/r.json"],
                                  ["gates", "--ckpt", "x.pt", "--data", "x", "--json", "{bad}/g.json"],
                                  ["demos", "--layout", "invivo", "--out", "{bad}/corpus"]])
def test_every_output_path_is_checked_before_the_work_starts(tmp_path, capsys, argv):
    (tmp_path / "file").write_text("")
    bad = str(tmp_path / "file")
    assert main([a.format(bad=bad) for a in argv]) == 2
    _one_line_error(capsys, "cannot write --", "is a file, not a folder")


def test_a_file_output_that_is_an_existing_folder_is_refused_before_the_work(tmp_path, capsys):
    from lapdrake.cli import main
    assert main(["simulate", "--duration", "0.1", "--summary", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--summary" in err and "is a folder, not a file" in err
