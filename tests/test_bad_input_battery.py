"""The bad-input battery: one parametrised test per case class of the bad-input issue, through the CLI.

Every refusal is checked the same way (`_refused`): the exit status (2 input error, 1 ran but nothing
came of it; lapdrake.cli), exactly one line on stderr, naming the file, key or argument, and no
traceback. Cases already tested elsewhere are not repeated here; the list of where they live:

- path traversal by episode name: test_corpus_safety (export_path); MCAP CRCs, symlink loops, videos
  linked from outside the corpus, zero valid frames, re-export of a skipped episode: test_corpus_safety;
- interlock parameters refused by the system itself: test_energy_interlock; Meshcat on localhost:
  test_meshcat_server;
- demos into a folder that holds data: test_demos; a SIGINT-stopped recording: test_corpus_mcap;
- stuck clocks, negative ranges, impossible shaft lengths, labels outside the recording, non-monotonic
  stamps: test_corpus_quality; a missing latency channel and a bad latency file: test_corpus_safety;
- bad checkpoints through `gates`, an output path under a file, a negative seed and duration, YAML 1.2
  numbers (youngs_modulus_pa: 2e4), duplicate keys, random loader input (hypothesis): test_cli_errors;
- an unreachable trocar: test_scenario.

Property tests of the study and training-config loaders are at the end (the scenario's and the latency
table's are in test_cli_errors).
"""

import dataclasses
import json

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings, strategies as st

from lapdrake.cli import main
from lapdrake.corpus.invivo import write_invivo_episode
from lapdrake.corpus.synthetic import make_episode, synthetic_frames


def _refused(capsys, argv, status, *needles):
    """Runs the CLI and checks the refusal: the status, one stderr line with every needle, no traceback."""
    assert main([str(a) for a in argv]) == status
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    for needle in needles:
        assert str(needle) in err, err
    return err


def _scenario(tmp_path, body: str, name="s.yaml"):
    path = tmp_path / name
    path.write_text("scenario:\n" + body)
    return path


@pytest.fixture(scope="module")
def episode():
    return make_episode("invivo", duration_s=3.0, seed=1, name="20260915_091500")[0]


@pytest.fixture(scope="module")
def corpus(tmp_path_factory, episode):
    root = tmp_path_factory.mktemp("corpus")
    write_invivo_episode(root / episode.name, episode)
    return root


# -- Names from a corpus's metadata never escape the output folder -----------------------------------

@pytest.mark.parametrize("layout", ["exvivo_labels", "mcap_metadata"])
def test_names_from_a_corpus_never_leave_the_export_folder(tmp_path, layout):
    from lapdrake.corpus.exvivo import write_exvivo_session
    from lapdrake.corpus.mcap_episode import write_mcap_episode
    ep = make_episode("exvivo" if layout == "exvivo_labels" else "invivo", duration_s=3.0, seed=2,
                      name="20260915_101500")[0]
    frames = list(synthetic_frames(len(ep.frame_times_s), 24, 40))
    corpus = tmp_path / "deep" / "er" / "corpus"
    if layout == "exvivo_labels":
        write_exvivo_session(corpus, [ep], video_frames={ep.name: frames})
        labels = next((corpus / "labels").glob("*.jsonl"))
        record = json.loads(labels.read_text().splitlines()[0])
        with labels.open("a") as f:   # a second line naming an episode outside every folder
            f.write(json.dumps({**record, "episode": "../../../evil"}) + "\n")
    else:
        write_mcap_episode(corpus / "ep.mcap", dataclasses.replace(ep, name="../../../evil"), video_frames=frames)
    out = tmp_path / "deep" / "er" / "pairs"
    assert main(["replay", str(corpus), "--export", str(out), "--no-video"]) == 0
    written = [p for p in tmp_path.rglob("*.npz")]
    assert written and all(out in p.parents for p in written), written
    assert not any("evil" in str(p) for p in tmp_path.rglob("*"))


# -- Safety parameters that would defeat a gate, each bound ------------------------------------------

_SAFETY = {"interlock": {"period_s": (0.01, 0.5), "activation_threshold": (0.05, 1.0), "jaw_closed_max": (0.0, 0.3)},
           "governor": {"period_s": (1e-3, 0.05), "abort_rcm_error_m": (1e-4, 0.01),
                        "joint_limit_margin_rad": (0.0, 0.5), "min_inverse_condition": (1e-3, 1.0),
                        "stale_after_s": (0.01, 1.0)}}
_BOUNDS = [(group, key, value) for group, keys in _SAFETY.items() for key, (lo, hi) in keys.items()
           for value in (lo - max(abs(lo), 1e-3) * 0.5, hi * 1.5 + 1e-3, ".nan", ".inf")]


@pytest.mark.parametrize("group, key, value", _BOUNDS)
def test_a_safety_parameter_outside_its_range_is_refused_naming_the_key(tmp_path, capsys, group, key, value):
    path = _scenario(tmp_path, f"  control:\n    {group}: {{{key}: {value}}}\n")
    _refused(capsys, ["simulate", "--scenario", path, "--duration", "0.01"], 2,
             f"scenario key `control.{group}.{key}`", "out of range")


@pytest.mark.parametrize("group, key", [(g, k) for g, keys in _SAFETY.items() for k in keys])
def test_each_safety_range_bound_itself_is_accepted(group, key, tmp_path):
    from lapdrake.scenario import load_scenario
    for bound in _SAFETY[group][key]:
        s = load_scenario(_scenario(tmp_path, f"  control:\n    {group}: {{{key}: {bound}}}\n"))
        assert getattr(getattr(s.control, group), key) == bound


@pytest.mark.parametrize("bad", [dict(abort_rcm_error_m=0.0), dict(abort_rcm_error_m=float("inf")),
                                 dict(min_inverse_condition=0.0), dict(joint_limit_margin_rad=-0.1),
                                 dict(stale_after_s=float("nan")), dict(period_s=-1.0)])
def test_the_governor_refuses_parameters_that_defeat_a_gate(bad):
    from lapdrake.systems.safety_governor import SafetyGovernor, SafetyGovernorParams
    with pytest.raises(ValueError, match="would defeat a gate"):
        SafetyGovernor(SafetyGovernorParams(**bad), np.full(7, -2.0), np.full(7, 2.0))


# -- Nothing listens beyond this host by default -----------------------------------------------------

@pytest.mark.parametrize("url, open_, expected", [
    ("udpm://239.255.76.67:7667", False, "udpm://239.255.76.67:7667?ttl=0"),
    ("udpm://239.255.76.67:7667?recv_buf_size=4096", False, "udpm://239.255.76.67:7667?recv_buf_size=4096&ttl=0"),
    ("udpm://239.255.76.67:7667?ttl=0", False, "udpm://239.255.76.67:7667?ttl=0"),
    ("memq://", False, "memq://"),
    ("", False, ""),
    ("udpm://239.255.76.67:7667?ttl=1", True, "udpm://239.255.76.67:7667?ttl=1"),
])
def test_lcm_multicast_stays_on_this_host_unless_opened(tmp_path, url, open_, expected):
    from lapdrake.hardware.lcm_url import checked_lcm_url
    from lapdrake.scenario import load_scenario
    s = load_scenario(_scenario(tmp_path, f"  station: !HardwareStation\n    lcm_url: '{url}'\n"
                                          f"    lcm_open: {str(open_).lower()}\n  control: {{driver: none}}\n"))
    assert s.station.lcm_url == url  # validation is pure: the scenario says what its file says
    assert checked_lcm_url(s.station.lcm_url, s.station.lcm_open) == expected  # what make_lcm opens


@pytest.mark.parametrize("url, needle", [("udpm://239.255.76.67:7667?ttl=1", "ttl 1 sends"),
                                         ("udpm://239.255.76.67:7667?ttl=x", "ttl must be an integer"),
                                         ("http://robot:7667", "is not an LCM URL")])
def test_an_lcm_url_that_leaves_the_host_is_refused_naming_the_key(tmp_path, capsys, url, needle):
    path = _scenario(tmp_path, f"  station: !HardwareStation\n    lcm_url: '{url}'\n  control: {{driver: none}}\n")
    _refused(capsys, ["hardware", "--scenario", path, "--simulated-driver", "--dry-run"], 2,
             "scenario key `station.lcm_url`", needle)


def test_an_opened_lcm_bus_is_warned(monkeypatch, capsys):
    import pydrake.lcm
    from lapdrake.hardware.lcm_url import make_lcm
    monkeypatch.setattr(pydrake.lcm, "DrakeLcm", lambda *url: url)   # no socket in the test
    assert make_lcm("udpm://239.255.76.67:7667?ttl=1", open_to_network=True) == ("udpm://239.255.76.67:7667?ttl=1",)
    assert "warning: LCM multicast" in capsys.readouterr().err
    assert make_lcm("udpm://239.255.76.67:7667") == ("udpm://239.255.76.67:7667?ttl=0",)
    assert capsys.readouterr().err == ""


def test_a_local_ray_starts_no_dashboard(monkeypatch):
    ray = pytest.importorskip("ray")
    from lapdrake.evaluation.engine import Cluster, _start_ray
    seen = {}
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **kwargs: seen.update(kwargs))
    assert _start_ray(Cluster.from_arguments(2, "local"))
    assert seen["address"] == "local" and seen["include_dashboard"] is False


# -- Data is never lost ------------------------------------------------------------------------------

@pytest.mark.parametrize("argv, status", [
    (["simulate", "--scenario", "{tmp}/missing.yaml", "--summary", "{tmp}/new/deep/summary.json"], 2),
    (["evaluate", "--out", "{tmp}/new/deep/eval", "--workers", "0"], 2),
    (["replay", "{tmp}/empty", "--export", "{tmp}/new/deep/pairs"], 1),
])
def test_a_refused_run_leaves_no_empty_output_folder(tmp_path, capsys, argv, status):
    (tmp_path / "empty").mkdir()
    assert main([a.format(tmp=tmp_path) for a in argv]) == status
    assert not (tmp_path / "new").exists()


def test_a_refused_demos_run_keeps_the_corpus_there_byte_for_byte(tmp_path, capsys, episode):
    folder = write_invivo_episode(tmp_path / "corpus" / "batch_0000" / episode.name, episode)
    before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    _refused(capsys, ["demos", "--layout", "invivo", "--out", tmp_path / "corpus", "--duration", "0.5"], 2,
             tmp_path / "corpus", "--append")
    assert {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before


@pytest.mark.parametrize("there, layout, needle", [("invivo", "exvivo", "holds in-vivo episodes"),
                                                   ("exvivo", "invivo", "holds an ex-vivo corpus")])
def test_demos_never_append_one_layout_to_a_corpus_of_the_other(tmp_path, capsys, episode, there, layout, needle):
    from lapdrake.corpus.discover import episode_sources
    from lapdrake.corpus.exvivo import write_exvivo_session
    corpus = tmp_path / "corpus"
    if there == "invivo":
        write_invivo_episode(corpus / "batch_0000" / episode.name, episode)
    else:
        ep = make_episode("exvivo", duration_s=3.0, seed=2, name="20260915_101500")[0]
        write_exvivo_session(corpus, [ep], video_frames={ep.name: list(synthetic_frames(len(ep.frame_times_s), 24, 40))})
    before = [s.name for s in episode_sources(corpus)]
    _refused(capsys, ["demos", "--layout", layout, "--append", "--out", corpus, "--duration", "0.5"], 2, corpus, needle)
    assert [s.name for s in episode_sources(corpus)] == before


# -- Silent wrong results become refusals or skipped episodes ----------------------------------------

_TABLE = {"attitude": {"L_ms": 6.0, "T_ms": 0.0}, "depth": {"L_ms": 20.0, "T_ms": 40.0},
          "jaw": {"L_ms": 43.0, "T_ms": 0.0}, "endoscope_ms": 55.0}


@pytest.mark.parametrize("change, needle", [
    (lambda t: t["depth"].update(L_ms=-5.0), "depth.L_ms = -5.0 is outside"),
    (lambda t: t["jaw"].update(T_ms=float("nan")), "jaw.T_ms = nan is outside"),
    (lambda t: t["attitude"].update(L_ms=1e6), "attitude.L_ms = 1000000.0 is outside"),
    (lambda t: t.update({k: {"L_ms": v["L_ms"] / 1e3, "T_ms": v["T_ms"] / 1e3} for k, v in t.items()
                         if isinstance(v, dict)}, endoscope_ms=0.055), "were seconds written"),
    (lambda t: t.update(endoscope_ms=-1.0), "endoscope_ms = -1.0 is outside"),
])
def test_a_latency_table_that_would_compensate_wrongly_is_refused(tmp_path, capsys, corpus, change, needle):
    table = json.loads(json.dumps(_TABLE))
    change(table)
    path = tmp_path / "latency.yaml"
    path.write_text(yaml.safe_dump(table))
    _refused(capsys, ["replay", corpus, "--latency", path, "--no-video"], 2, path, needle)


def _frame_times(episode, how):
    t = episode.frame_times_s.copy()
    if how == "duplicated":
        t[10:20] = t[10]          # one frame stamp repeated: duplicated frame indices
    elif how == "backwards":
        t = t[::-1].copy()
    elif how == "negative":
        t = t - t[-1] - 1.0       # every frame before the loggers started
    return t


@pytest.mark.parametrize("how, reason", [("duplicated", "non-monotonic time: camera frame times"),
                                         ("backwards", "non-monotonic time: camera frame times"),
                                         ("negative", "skipped")])
def test_an_episode_with_broken_frame_stamps_is_skipped_not_replayed(tmp_path, capsys, episode, how, reason):
    bad = dataclasses.replace(episode, frame_times_s=_frame_times(episode, how))
    write_invivo_episode(tmp_path / "corpus" / bad.name, bad)
    assert main(["replay", str(tmp_path / "corpus"), "--export", str(tmp_path / "pairs")]) == 1
    printed = capsys.readouterr().out
    assert "replayed 0 of 1" in printed and reason in printed


def test_a_corrupt_video_is_caught_at_replay_naming_the_file(tmp_path, episode):
    """Through the real console script: OpenCV's own warning (printed by its C++ code, past Python's
    stderr) must not reach the user beside lapdrake's reason."""
    import subprocess
    import sys
    folder = write_invivo_episode(tmp_path / "corpus" / episode.name, episode)
    (folder / "camera.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + b"garbage" * 200)
    run = subprocess.run([sys.executable, "-m", "lapdrake.cli", "replay", str(tmp_path / "corpus"), "--export",
                          str(tmp_path / "pairs")], capture_output=True, text=True, timeout=120)
    assert run.returncode == 1
    assert "unreadable video" in run.stdout and str(folder / "camera.mp4") in run.stdout
    noise = [line for line in run.stderr.replace("\r", "\n").splitlines() if line.strip() and "replay:" not in line]
    assert noise == [], run.stderr


def test_a_policy_given_to_replay_is_never_silently_ignored(tmp_path, capsys, corpus):
    bad = tmp_path / "ckpt.pt"
    bad.write_bytes(b"garbage")
    _refused(capsys, ["replay", corpus, "--policy", bad], 2, "--policy runs with --export OUT or --meshcat")
    _refused(capsys, ["replay", corpus, "--policy", bad, "--export", tmp_path / "pairs"], 2, bad,
             "not a readable lapdrake policy checkpoint")
    assert not (tmp_path / "pairs").exists()


# -- Exit codes: 2 for input errors, 1 when the work ran and produced nothing ------------------------

@pytest.mark.parametrize("argv, status, needle", [
    (["replay", "{tmp}/file.txt"], 2, "is neither a folder nor an MCAP recording"),
    (["replay", "{tmp}/missing"], 2, "is neither a folder nor an MCAP recording"),
    (["corpus", "check", "{tmp}/file.txt", "--no-progress"], 2, "is neither a folder nor an MCAP recording"),
    (["replay", "{tmp}/empty"], 1, "no episodes under"),
    (["corpus", "check", "{tmp}/empty", "--no-progress"], 1, "no episode found"),
    (["frobnicate"], 2, "invalid choice: 'frobnicate'"),
    (["demos", "--layout", "invivo"], 2, "the following arguments are required: --out"),
])
def test_exit_status_follows_the_policy(tmp_path, capsys, argv, status, needle):
    (tmp_path / "file.txt").write_text("not a corpus")
    (tmp_path / "empty").mkdir()
    _refused(capsys, [a.format(tmp=tmp_path) for a in argv], status, needle)


# -- Valid input is accepted, and a number too large is a range error, not "must be float" -----------

def test_scientific_notation_is_a_number_and_ranges_are_named(tmp_path, capsys):
    from lapdrake.scenario import load_scenario
    assert load_scenario(_scenario(tmp_path, "  duration_s: 3.6e3\n")).duration_s == 3600.0
    _refused(capsys, ["simulate", "--scenario", _scenario(tmp_path, "  duration_s: 1e9\n")], 2,
             "scenario key `duration_s` = 1000000000.0 is out of range [0.0, 3600.0]")


# -- No traceback: each of these was one, or an internal error, or a Drake assertion -----------------

@pytest.mark.parametrize("argv, needle", [
    (["simulate", "--duration", "inf"], "argument --duration: inf is not a finite number"),
    (["simulate", "--duration", "1e9"], "argument --duration: 1e9 must be > 0 and at most 3600 s"),
    (["simulate", "--seed", "abc"], "argument --seed: 'abc' is not an integer"),
    (["evaluate", "--out", "{tmp}/ev", "--duration", "nan"], "argument --duration: nan is not a finite number"),
    (["demos", "--layout", "invivo", "--out", "{tmp}/d", "--duration", "nan"], "argument --duration"),
    (["hardware", "--simulated-driver", "--dry-run", "--duration", "-1"], "argument --duration: -1 must be > 0"),
    (["diagram", "--out", "{tmp}/d.svg", "--max-depth", "-1"], "argument --max-depth: -1 must be >= 0"),
    (["replay", "{tmp}", "--realtime", "-1"], "argument --realtime: -1 must be > 0"),
    (["identify", "--logger", "invivo", "--seed", "-1"], "argument --seed: -1 must be >= 0"),
    (["gates", "--ckpt", "{tmp}/bad.pt", "--data", "{tmp}", "--anchor-period-s", "0"], "argument --anchor-period-s"),
    (["train", "--data", "{tmp}", "--out", "{tmp}/c.pt", "--steps", "0"], "argument --steps: 0 must be >= 1"),
    (["evaluate", "--out", "{tmp}/ev", "--policy", "{tmp}/bad.pt", "--episodes", "1"], "{tmp}/bad.pt: not a readable"),
    (["simulate", "--policy", "{tmp}/bad.pt"], "{tmp}/bad.pt: not a readable"),
    (["simulate", "--scenario", "{tmp}/syntax.yaml"], "{tmp}/syntax.yaml: not valid YAML"),
    (["replay", "{tmp}", "--latency", "{tmp}/syntax.yaml"], "{tmp}/syntax.yaml: not valid YAML"),
    (["sweep", "{tmp}/syntax.yaml", "--out", "{tmp}/sw"], "{tmp}/syntax.yaml: not valid YAML"),
    (["sweep", "{tmp}/list.yaml", "--out", "{tmp}/sw"], "lapdrake sweep: {tmp}/list.yaml: expected a mapping with the top-level key `study`"),
    (["train", "--data", "{tmp}", "--out", "{tmp}/c.pt", "--config", "{tmp}/syntax.yaml"], "{tmp}/syntax.yaml: not valid YAML"),
    (["train", "--data", "{tmp}", "--out", "{tmp}/c.pt", "--config", "{tmp}/missing.yaml"], "config file not found"),
    (["hardware", "--scenario", "{tmp}/sim.yaml", "--simulated-driver", "--dry-run"], "needs a !HardwareStation"),
    (["train", "--data", "{tmp}/npz", "--out", "{tmp}/c.pt", "--steps", "1"], "{tmp}/npz/ep.npz: not a readable exported episode"),
    (["train", "--data", "{tmp}/list.yaml", "--out", "{tmp}/c.pt", "--steps", "1"], "not an .npz archive of arrays"),
    (["hardware", "--real-hardware", "--dry-run"], "refusing to command real robots"),
    (["corpus", "check", "{tmp}", "--plot", "{tmp}/p.xyz"], "--plot {tmp}/p.xyz: expected a .png, .svg or .pdf"),
    (["sweep", "{tmp}/study_nan.yaml", "--out", "{tmp}/sw"], "study key `protocol.duration_s` = nan"),
    (["sweep", "{tmp}/study_cpus.yaml", "--out", "{tmp}/sw"], "study key `resources.eval_cpus` = -1.0 must be > 0"),
    (["evaluate", "--out", "{tmp}/ev", "--ray-address", "nohost"], "--ray-address nohost"),
    (["demos", "--layout", "invivo", "--out", "{tmp}/d", "--workers", "0"], "--workers 0 must be at least 1"),
])
def test_bad_input_is_one_line_never_a_traceback(tmp_path, capsys, argv, needle):
    (tmp_path / "bad.pt").write_bytes(b"PK\x03\x04cut")
    (tmp_path / "syntax.yaml").write_text("scenario:\n  duration_s: [1,\n")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    (tmp_path / "npz").mkdir()
    (tmp_path / "npz" / "ep.npz").write_bytes(b"PK\x03\x04 a cut export")
    for name, protocol in (("study_nan", "protocol: {episodes: 1, duration_s: .nan}"),
                           ("study_cpus", "resources: {eval_cpus: -1}")):
        (tmp_path / f"{name}.yaml").write_text(f"study:\n  name: x\n  {protocol}\n  reference: {{label: R}}\n")
    _scenario(tmp_path, "  duration_s: 1.0\n", "sim.yaml")
    _refused(capsys, [a.format(tmp=tmp_path) for a in argv], 2, needle.format(tmp=tmp_path))


# -- Loaders: random input of the right shape raises only the project's own error --------------------


_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=True),
                     st.text(max_size=6), st.lists(st.integers(-3, 3), max_size=3))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(study=st.dictionaries(st.sampled_from(["name", "protocol", "resources", "reference", "factors", "bogus"]),
                             st.one_of(_SCALARS, st.dictionaries(st.sampled_from(
                                 ["episodes", "duration_s", "first_seed", "train_cpus", "eval_cpus", "label",
                                  "checkpoint", "x"]), _SCALARS, max_size=3)), max_size=4))
def test_random_study_files_raise_only_sweep_errors(tmp_path, study):
    from lapdrake.evaluation.sweep import SweepError, load_study
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump({"study": study}))
    try:
        load_study(path)
    except SweepError:
        pass


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(config=st.dictionaries(st.sampled_from(["train", "data", "model", "bogus"]),
                              st.one_of(_SCALARS, st.dictionaries(st.sampled_from(
                                  ["steps", "lr", "batch_size", "n_obs", "image_height", "x"]), _SCALARS,
                                  max_size=3)), max_size=3))
def test_random_training_configs_raise_only_value_errors_naming_the_file(tmp_path, config):
    from lapdrake.learning.config import load_config
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump(config))
    try:
        load_config(path)
    except ValueError as e:
        assert str(path) in str(e)
