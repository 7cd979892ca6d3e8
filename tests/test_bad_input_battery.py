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

Property tests of the study and training-config loaders follow (the scenario's and the latency table's
are in test_cli_errors). The last part is issue 26's, files as they come (docs/files-as-they-come.md),
one block per class: files that contradict their description (clip vs stamps, duplicated stamps, metres
for millimetres, a fraction for percent, pedal states 2 and −1, unsorted events, backwards or unordered
label segments, conflicting ex-vivo label lines, a missing clip); gates, exports and training on zero
valid rows; cut and flipped recordings; sizes claimed past the file, deep JSON, non-numeric frames,
string quaternions, mismatched checkpoints; outputs over their inputs and interrupted demo writes;
links from outside the corpus, FIFOs, escaped tables; the IMU's shaft axis.
"""

import dataclasses
import json

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings, strategies as st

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
    from lapdrake.systems.control.safety_governor import SafetyGovernor, SafetyGovernorParams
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
    from lapdrake.tasks import Cluster, _start_ray
    seen = {}
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray, "init", lambda **kwargs: seen.update(kwargs))
    assert _start_ray(Cluster.from_arguments(2, "local"))
    assert seen["address"] == "local" and seen["include_dashboard"] is False


def test_a_local_rays_workers_inherit_the_task_environment_and_the_commands_niceness():
    """The local Ray gets one thread per task through the environment its raylet starts in, not a job
    runtime_env (which would leave the workers Ray prestarts unused), and its workers run at the command's
    niceness (Ray's default renices them to 15, the background corpus's level); the driver's own
    environment is left as it was. A fresh process at nice 3, so no Ray of another test is running."""
    pytest.importorskip("ray")
    import subprocess
    import sys
    names = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "DRAKE_NUM_THREADS", "RAY_worker_niceness")
    code = ("import os; from lapdrake.tasks import Cluster, run_tasks; "
            f"names = {names[:3]!r}; "
            "seen = dict(run_tasks(os.getenv, [(n,) for n in names], Cluster(workers=2))); "
            "nice = dict(run_tasks(os.nice, [(0,)], Cluster(workers=2))); "
            f"print([seen[i] for i in range(3)], nice[0], os.nice(0), [os.environ.get(n) for n in {names!r}])")
    env = {k: v for k, v in os.environ.items() if k not in names}
    out = subprocess.run(["nice", "-n", "3", sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.splitlines()[-1] == f"['1', '1', '1'] {os.nice(0) + 3} {os.nice(0) + 3} [None, None, None, None]"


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


# ====================================================================================================
# Files as they come (issue 26): every reader checks its file against its description, one verdict per
# episode, inputs never destroyed, links a decision, tables escaped, the IMU's shaft axis checked.

import csv  # noqa: E402
import io  # noqa: E402
import os  # noqa: E402
import shutil  # noqa: E402

import h5py  # noqa: E402


def _invivo(tmp_path, episode, name="corpus", video=False):
    """One in-vivo episode folder under tmp_path/name/batch_0000 (with a tiny clip when `video`)."""
    frames = list(synthetic_frames(len(episode.frame_times_s), 24, 40)) if video else None
    return write_invivo_episode(tmp_path / name / "batch_0000" / episode.name, episode, video_frames=frames)


def _board(folder):
    return sorted(p for p in folder.glob("*.h5") if p.name not in ("camera.h5", "energy.h5"))[0]


def _rewrite(path, dataset, change):
    """Replaces one dataset of an HDF5 file by change(old values)."""
    with h5py.File(path, "a") as f:
        value = change(f[dataset][()])
        del f[dataset]
        f[dataset] = value


def _reasons(path, **kwargs):
    from lapdrake.corpus.inventory import inventory
    rows = inventory(path, **kwargs)
    assert len(rows) == 1
    return rows[0], " | ".join(rows[0].reasons)


# -- Silent misreadings become reasons ---------------------------------------------------------------

def _fewer_stamps(folder):
    _rewrite(folder / "camera.h5", "timestamp", lambda t: t[:-20])
    _rewrite(folder / "camera.h5", "frame_index", lambda i: i[:-20])


def _duplicated_block(folder):
    _rewrite(_board(folder), "timestamp", lambda t: np.concatenate([t[:50], t[30:50], t[70:]]))


def _dist_in_metres(folder):
    _rewrite(_board(folder), "dist", lambda d: d / 1000.0)


def _grip_as_fraction(folder):
    _rewrite(_board(folder), "grip", lambda g: g / 100.0)


def _pedal_state_two(folder):
    _rewrite(folder / "energy.h5", "event/state", lambda s: np.where(s == 1, 2, s))


def _pedal_state_negative(folder):
    _rewrite(folder / "energy.h5", "state", lambda s: np.where(s == 1, -1, s).astype(np.int8))


def _events_unsorted(folder):
    _rewrite(folder / "energy.h5", "event/timestamp", lambda t: t[::-1].copy())


def _labels(folder, change):
    labels = json.loads((folder / "labels.json").read_text())
    change(labels)
    (folder / "labels.json").write_text(json.dumps(labels))


def _segment_backwards_t(folder):
    _labels(folder, lambda d: d["steps"][1].update(t1=d["steps"][1]["t0"] - 0.5))


def _segment_backwards_f(folder):
    _labels(folder, lambda d: d["steps"][2].update(f1=d["steps"][2]["f0"] - 3))


def _segments_unordered(folder):
    _labels(folder, lambda d: d.update(steps=[d["steps"][1], d["steps"][0], *d["steps"][2:]]))


@pytest.mark.parametrize("damage, needle", [
    (_fewer_stamps, "misaligned: camera.h5 stamps"),
    (_duplicated_block, "timestamp steps back"),
    (_dist_in_metres, "looks written in metres"),
    (_grip_as_fraction, "looks written in a 0…1 fraction"),
    (_pedal_state_two, "energy.h5:event/state holds [2.0], outside [0, 1]"),
    (_pedal_state_negative, "energy.h5:state holds [-1.0]"),
    (_events_unsorted, "energy.h5:event/timestamp steps back"),
    (_segment_backwards_t, "ends before it starts (t1"),
    (_segment_backwards_f, "ends before it starts (f1"),
    (_segments_unordered, "out of order"),
])
def test_a_file_that_contradicts_its_description_drops_the_episode_with_the_reason(tmp_path, episode, damage, needle):
    folder = _invivo(tmp_path, episode, video=damage is _fewer_stamps)
    row, reasons = _reasons(tmp_path / "corpus")
    assert row.readable and row.kept, reasons      # the sound episode first
    damage(folder)
    row, reasons = _reasons(tmp_path / "corpus")
    assert not row.kept and needle in reasons, reasons


def test_two_conflicting_exvivo_label_lines_use_neither(tmp_path, capsys):
    from lapdrake.corpus.exvivo import write_exvivo_session
    ep = make_episode("exvivo", duration_s=3.0, seed=2, name="20260915_101500")[0]
    write_exvivo_session(tmp_path / "ex", [ep])
    labels = next((tmp_path / "ex" / "labels").glob("*.jsonl"))
    record = json.loads(labels.read_text().splitlines()[0])
    record["steps"][1]["t0"] += 0.25
    with labels.open("a") as f:
        f.write(json.dumps(record) + "\n")
    row, reasons = _reasons(tmp_path / "ex")
    assert not row.kept and "conflicts with an earlier line for episode 20260915_101500" in reasons


def test_a_missing_clip_is_named_and_training_never_gets_the_episode(tmp_path, capsys, episode):
    _invivo(tmp_path, episode)                       # no camera.mp4
    row, _ = _reasons(tmp_path / "corpus")
    assert row.video.startswith("no camera.mp4")
    assert main(["corpus", "check", str(tmp_path / "corpus"), "--no-progress"]) == 0
    assert "[no video: no camera.mp4" in capsys.readouterr().out
    assert main(["replay", str(tmp_path / "corpus"), "--export", str(tmp_path / "pairs"), "--no-video"]) == 0
    capsys.readouterr()
    _refused(capsys, ["train", "--data", tmp_path / "pairs", "--out", tmp_path / "c.pt", "--steps", "1"], 2,
             "no readable training episode", "no `frames` array and no video")


# -- Nothing is computed on zero valid rows ----------------------------------------------------------

def _nan_pairs(tmp_path, n=3, valid=False):
    from lapdrake.learning.synthetic import write_corpus
    paths = write_corpus(tmp_path / "pairs", num_episodes=n, num_frames=24)
    for path in paths if not valid else []:
        with np.load(path) as data:
            arrays = dict(data)
        arrays["obs"] = np.full_like(arrays["obs"], np.nan)
        np.savez(path, **arrays)
    return paths


def _table():
    from lapdrake.resources import diagram_file
    return str(diagram_file("latency_invivo.yaml"))


def test_a_lerobot_export_of_pairs_with_no_valid_row_is_refused(tmp_path, capsys):
    pytest.importorskip("pyarrow")
    _nan_pairs(tmp_path)
    _refused(capsys, ["export", "--format", "lerobot", tmp_path / "pairs", "--out", tmp_path / "ds", "--no-progress",
                      "--latency", _table()],
             2, "has frames and a valid row", "no valid row")
    assert not (tmp_path / "ds").exists()


def test_gates_on_episodes_with_no_valid_row_are_an_error_not_a_pass(tmp_path, capsys, tiny_checkpoint):
    _nan_pairs(tmp_path)
    _refused(capsys, ["gates", "--ckpt", tiny_checkpoint, "--data", tmp_path / "pairs"], 2,
             "no held-out episode can be gated", "no valid row")


def test_the_gates_themselves_refuse_zero_anchors():
    from lapdrake.learning.dataset import Episode as Pairs, WindowDataset
    from lapdrake.learning.gates import evaluate_gates
    from lapdrake.learning.synthetic import tiny_config
    n = 20
    ep = Pairs("e", np.arange(n) / 10.0, np.zeros((n, 8, 8, 3), np.uint8), np.zeros((n, 8), np.float32),
               np.zeros((n, 16, 11), np.float32), np.zeros(n, np.int64), np.zeros((n, 2), np.float32), np.zeros(n, bool))
    with pytest.raises(ValueError, match="no valid anchor"):
        evaluate_gates([ep], WindowDataset([ep], tiny_config().data), lambda batch: np.zeros((len(batch["obs"]), 16, 11)))


def test_training_skips_an_episode_whose_camera_times_run_backwards_and_says_so(tmp_path, capsys):
    from lapdrake.learning.synthetic import tiny_config
    from lapdrake.learning.train import train_policy
    paths = _nan_pairs(tmp_path, n=3, valid=True)
    with np.load(paths[0]) as data:
        arrays = dict(data)
    arrays["t"] = arrays["t"][::-1].copy()
    np.savez(paths[0], **arrays)
    said = []
    train_policy(tmp_path / "pairs", tiny_config(), tmp_path / "c.pt", steps=1, progress=False, log=said.append)
    assert any(str(paths[0]) in s and "camera times t are not finite and increasing" in s for s in said), said
    import torch
    report = torch.load(tmp_path / "c.pt", weights_only=True)["data_report"]
    assert report["skipped"][0][0] == str(paths[0]) and report["train"] == ["episode_0001"]


def test_one_unreadable_pair_is_a_verdict_in_export_and_the_rest_are_written(tmp_path, capsys):
    pytest.importorskip("pyarrow")
    paths = _nan_pairs(tmp_path, n=3, valid=True)
    paths[1].write_bytes(b"PK\x03\x04 cut")
    assert main(["export", "--format", "lerobot", str(tmp_path / "pairs"), "--out", str(tmp_path / "ds"),
                 "--no-progress", "--latency", _table()]) == 0
    out = capsys.readouterr().out
    assert "skipped episode_0001/episode" in out and "2 episodes" in out
    info = json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())
    assert [s["episode"] for s in info["lapdrake"]["skipped"]] == ["episode_0001/episode"]
    stats = json.loads((tmp_path / "ds" / "meta" / "stats.json").read_text())
    assert all(np.all(np.isfinite(v)) for key, st in stats.items() if key != "tip_state" for v in st.values())


# -- A damaged recording is one line naming the file ----------------------------------------------------

@pytest.fixture(scope="module")
def sweep_recording(tmp_path_factory):
    from lapdrake.contract import LoggerChannelSamples
    from lapdrake.logger.protocol import Segment
    from lapdrake.logger.sweep_recording import write_sweep_recording
    t = np.arange(0.0, 4.0, 0.005)
    raw = {"imu": LoggerChannelSamples(t, t, np.column_stack([np.ones_like(t), np.zeros((len(t), 9))])),
           "tof": LoggerChannelSamples(t, t, np.full((len(t), 1), 0.2)),
           "hall": LoggerChannelSamples(t, t, np.column_stack([np.ones_like(t), np.zeros_like(t)]))}
    path = tmp_path_factory.mktemp("sweep") / "sweep.mcap"
    write_sweep_recording(path, generation="invivo", arm="left", shaft_length_m=0.3, imu_mount_roll_rad=0.0,
                          t=t, coords=np.zeros((len(t), 4)), jaw=np.ones(len(t)), raw=raw,
                          segments=[Segment(1.0, 0.5, 3.5)], calibration_max_hz=1.0, free_motion_s=[0, 0],
                          truth_source="test")
    return path


def _cut_in_last_chunk(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 400])


def _flipped_byte(path):
    """One byte flipped in the middle of the first chunk's compressed records."""
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(path.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("damage, needle", [(_cut_in_last_chunk, "truncated: the file was not finished"),
                                            (_flipped_byte, "damaged recording"), (None, "cannot identify from it")])
def test_identify_from_a_cut_or_flipped_recording_is_one_line_exit_2(tmp_path, capsys, sweep_recording, damage, needle):
    path = tmp_path / "sweep.mcap"
    shutil.copyfile(sweep_recording, path)
    if damage is not None:   # None: the sound file, whose motionless channels are a fit on nothing
        damage(path)
    _refused(capsys, ["identify", "--from-log", path], 2, path, needle)


def _cut_inside_the_only_chunk(path):
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[-1]
    path.write_bytes(path.read_bytes()[: chunk.chunk_start_offset + chunk.chunk_length // 2])


@pytest.mark.parametrize("damage, needle", [(_cut_inside_the_only_chunk, "ep.mcap: missing logger channels"),
                                            (_cut_inside_the_only_chunk, "truncated: the file was not finished"),
                                            (_flipped_byte, "ep.mcap: damaged MCAP recording (CRCValidationError")])
def test_a_damaged_mcap_episode_is_a_verdict_naming_the_file(tmp_path, capsys, damage, needle):
    from lapdrake.corpus.mcap_episode import write_mcap_episode
    ep = make_episode("invivo", duration_s=2.0, seed=3, name="20260915_111500")[0]
    path = write_mcap_episode(tmp_path / "rec" / "ep.mcap", ep, video_frames=list(synthetic_frames(len(ep.frame_times_s), 24, 40)))
    damage(path)
    assert main(["replay", str(tmp_path / "rec"), "--no-video"]) == 1
    out = capsys.readouterr().out
    assert "skipped ep: " in out and needle in out, out


# -- No traceback: a claimed size, a deep JSON, a non-numeric frame, a string quaternion, a checkpoint ---

def test_a_dataset_that_claims_a_billion_rows_is_refused_before_allocating(tmp_path, episode):
    folder = _invivo(tmp_path, episode)
    with h5py.File(_board(folder), "a") as f:
        del f["grip"]
        f.create_dataset("grip", shape=(10**9,), dtype="f8", chunks=(1024,))
    row, reasons = _reasons(tmp_path / "corpus")
    assert not row.readable and ":grip claims (1000000000,)" in reasons and "not read" in reasons


def test_a_deep_session_json_is_ignored_with_a_reason_not_a_recursion_error(tmp_path, episode):
    folder = _invivo(tmp_path, episode)
    (folder / "session.json").write_text("[" * 100_000 + "]" * 100_000)
    row, reasons = _reasons(tmp_path / "corpus")
    assert row.readable and "unreadable session.json: JSON nested deeper than 32 levels; not read; ignored" in reasons


def test_a_non_numeric_label_frame_is_the_episodes_reason(tmp_path, episode):
    folder = _invivo(tmp_path, episode)
    _labels(folder, lambda d: (d.pop("steps"), d.update(marks=[["ten", "grasper_approach"], *d["marks"][1:]])))
    row, reasons = _reasons(tmp_path / "corpus")
    assert row.readable and not row.kept and "labels.json mark 0 frame = 'ten' is not a number" in reasons


def test_a_string_quaternion_is_refused_naming_the_dataset(tmp_path, episode, capsys):
    folder = _invivo(tmp_path, episode)
    board = _board(folder)
    _rewrite(board, "raw_quat", lambda q: np.array([",".join(map(str, r)) for r in q], dtype="S64"))
    row, reasons = _reasons(tmp_path / "corpus")
    assert not row.readable and f"{board.name}:raw_quat: dtype |S64 is not numeric" in reasons
    assert main(["corpus", "check", str(tmp_path / "corpus"), "--no-progress"]) == 0   # a verdict, not a crash
    assert "raw_quat" in capsys.readouterr().out


def test_a_checkpoint_whose_tensors_do_not_fit_its_config_is_one_line(tmp_path, capsys, tiny_checkpoint):
    import torch
    payload = torch.load(tiny_checkpoint, weights_only=True)
    payload["ema"] = {k: (v[..., :1] if v.ndim else v) for k, v in payload["ema"].items()}
    torch.save(payload, tmp_path / "bad.pt")
    _nan_pairs(tmp_path, valid=True)
    _refused(capsys, ["gates", "--ckpt", tmp_path / "bad.pt", "--data", tmp_path / "pairs"], 2,
             tmp_path / "bad.pt", "weights do not fit its config", "size mismatch")


# -- Inputs are never destroyed ---------------------------------------------------------------------

@pytest.mark.parametrize("where", ["same", "inside", "holds"])
def test_an_export_onto_or_into_its_own_pairs_is_refused_and_the_pairs_stay(tmp_path, capsys, where):
    pytest.importorskip("pyarrow")
    paths = _nan_pairs(tmp_path, valid=True)
    before = {p: p.read_bytes() for p in paths}
    inputs, out = {"same": (tmp_path / "pairs", tmp_path / "pairs"),
                   "inside": (tmp_path / "pairs", tmp_path / "pairs" / "ds"),
                   "holds": (tmp_path / "pairs" / "episode_0000" / "episode.npz", tmp_path / "pairs")}[where]
    _refused(capsys, ["export", "--format", "lerobot", inputs, "--out", out, "--overwrite", "--no-progress",
                      "--latency", _table()], 2,
             "refusing --out", "an output must never replace its input")
    assert {p: p.read_bytes() for p in paths} == before


def test_a_replay_export_into_the_corpus_is_refused(tmp_path, capsys, episode):
    _invivo(tmp_path, episode)
    _refused(capsys, ["replay", tmp_path / "corpus", "--export", tmp_path / "corpus" / "pairs", "--no-video"], 2,
             "refusing --export", "lies inside the input")


def test_a_corpus_check_report_over_a_corpus_file_is_refused(tmp_path, capsys, episode):
    folder = _invivo(tmp_path, episode)
    before = (folder / "camera.h5").read_bytes()
    _refused(capsys, ["corpus", "check", tmp_path / "corpus", "--csv", folder / "camera.h5", "--no-progress"], 2,
             "refusing --csv", "lies inside the input")
    assert (folder / "camera.h5").read_bytes() == before


def test_an_interrupted_demo_write_leaves_no_half_episode_for_append(tmp_path, monkeypatch, episode):
    from lapdrake import demos
    from lapdrake.corpus import invivo
    from lapdrake.corpus.discover import episode_sources

    def killed(path, frames, fps):
        Path_ = type(tmp_path)
        Path_(path).write_bytes(b"\x00\x00\x00\x18ftypmp42 half a clip")
        raise KeyboardInterrupt
    monkeypatch.setattr(invivo, "write_mp4", killed)
    with pytest.raises(KeyboardInterrupt):
        _invivo(tmp_path, episode, video=True)
    assert not demos.episode_written(tmp_path / "corpus", "invivo", episode.name)
    assert episode_sources(tmp_path / "corpus") == []
    assert [p.name for p in (tmp_path / "corpus" / "batch_0000").iterdir()] == []


# -- Links are a decision; tables escape what they quote --------------------------------------------

def test_a_board_file_linked_from_outside_needs_follow_links_and_is_listed(tmp_path, capsys, episode):
    folder = _invivo(tmp_path, episode)
    board = _board(folder)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    shutil.move(board, elsewhere / board.name)
    board.symlink_to(elsewhere / board.name)
    row, reasons = _reasons(tmp_path / "corpus")
    assert not row.readable and "links outside the corpus" in reasons and "--follow-links" in reasons
    assert row.links_outside and str(elsewhere) in row.links_outside[0]
    row, _ = _reasons(tmp_path / "corpus", options=__import__("lapdrake.corpus.episode", fromlist=["x"]).ReadOptions(follow_links=True))
    assert row.readable and row.kept and row.links_outside
    assert main(["corpus", "check", str(tmp_path / "corpus"), "--no-progress"]) == 0
    assert "links outside the corpus (1; read only with --follow-links)" in capsys.readouterr().out
    assert main(["replay", str(tmp_path / "corpus"), "--no-video", "--follow-links"]) == 0


def test_an_episode_folder_linked_from_outside_is_refused_without_follow_links(tmp_path, capsys, episode):
    folder = _invivo(tmp_path, episode, name="outside")
    (tmp_path / "corpus" / "batch_0000").mkdir(parents=True)
    (tmp_path / "corpus" / "batch_0000" / episode.name).symlink_to(folder)
    assert main(["replay", str(tmp_path / "corpus"), "--no-video"]) == 1
    assert "links outside the corpus" in capsys.readouterr().out


def test_a_labels_fifo_never_hangs_the_reader(tmp_path, episode):
    folder = _invivo(tmp_path, episode)
    (folder / "labels.json").unlink()
    os.mkfifo(folder / "labels.json")
    row, reasons = _reasons(tmp_path / "corpus")
    assert "labels.json is a FIFO, not a regular file" in reasons and not row.kept


def test_corpus_check_csv_never_hands_a_spreadsheet_a_formula(tmp_path, episode):
    from lapdrake.corpus.inventory import inventory, to_csv
    write_invivo_episode(tmp_path / "corpus" / "=HYPERLINK(1)", dataclasses.replace(episode, name="=HYPERLINK(1)"))
    rows = list(csv.reader(io.StringIO(to_csv(inventory(tmp_path / "corpus")))))
    assert rows[1][0] == "'=HYPERLINK(1)" and not any(c.startswith(("=", "+", "@")) for row in rows for c in row)


def test_sweep_tables_escape_what_they_quote():
    from lapdrake.evaluation.sweep import csv_table, latex_table
    wilson = {"trocar_violation": [0.0, 0.2], "full_approach": [0.1, 0.9]}
    counts = {"trocar_violation": 1, "lift": 4, "at_site": 4, "jaw_on_tissue": 3, "cut": 3, "full_approach": 3}
    rows = [{"factor": "", "label": r"\input{/etc/passwd}", "slug": "a", "reference": True, "n": 8, "counts": counts,
             "wilson95": wilson, "val_mae": 0.1, "checkpoint": "c.pt", "wall_s": 1.0},
            {"factor": "=cmd|' /C calc'!A0", "label": "@SUM(A1)", "slug": "b", "reference": False, "n": 8,
             "counts": counts, "wilson95": wilson, "val_mae": 0.2, "checkpoint": "-c.pt", "wall_s": 1.0}]
    tex = latex_table(rows, "study\n\\input{x}")
    assert r"\input" not in tex.replace(r"\textbackslash{}input", "") and r"\textbackslash{}input\{/etc/passwd\}" in tex
    cells = [line.split(",") for line in csv_table(rows).splitlines()]
    assert all(not c.startswith(("=", "+", "@")) for line in cells for c in line)
    assert any(c == "'@SUM(A1)" for c in cells[2]) and "'-c.pt" in cells[2]


def test_a_markdown_cell_never_adds_a_column():
    from lapdrake.escaping import markdown_cell
    cell = markdown_cell("a | b\nc\\")
    row = f"| {cell} | 1 |"
    # Unescaped pipes delimit columns: exactly the row's own three.
    assert len([i for i, ch in enumerate(row) if ch == "|" and (i == 0 or row[i - 1] != "\\")]) == 3
    assert "\n" not in cell


# -- The IMU's shaft axis is checked, corrected and reported ----------------------------------------

def _remounted_exvivo(tmp_path, axis_quaternion_wxyz, write_rcm=True, generation="exvivo"):
    """A corpus whose boards carry the shaft on another axis: q_WB' = q_WB ⊗ q_BB', with
    rcm_position = depth · (shaft direction) as the firmware computes it from its own attitude."""
    from lapdrake.contract import LoggerChannelSamples
    from lapdrake.corpus.exvivo import write_exvivo_session
    from lapdrake.corpus.quirks import quaternion_product, quaternions_to_matrices
    ep = make_episode(generation, duration_s=4.0, seed=4, name="20260915_121500")[0]
    loggers, extras = {}, {}
    for arm, channels in ep.loggers.items():
        imu = channels["imu"]
        q = imu.values[:, :4]
        shaft_W = quaternions_to_matrices(q)[:, :, 2]
        tof = channels["tof"]
        depth = ep.shaft_length_m(arm) - np.interp(imu.host_time_s, tof.host_time_s, tof.values[:, 0])
        values = imu.values.copy()
        values[:, :4] = quaternion_product(q, np.asarray(axis_quaternion_wxyz, float))
        loggers[arm] = {**channels, "imu": LoggerChannelSamples(imu.host_time_s, imu.board_time_s, values)}
        # The firmware's tip position carries its own error: 1 mm per axis (the ToF's noise and rounding).
        noise = np.random.default_rng(7).normal(0.0, 1e-3, (len(q), 3))
        extras[arm] = {"rcm_position": depth[:, None] * shaft_W + noise if write_rcm else np.zeros((len(q), 3))}
    remounted = dataclasses.replace(ep, loggers=loggers, extras=extras)
    frames = list(synthetic_frames(len(ep.frame_times_s), 24, 40))
    if generation == "exvivo":
        write_exvivo_session(tmp_path / "ex", [remounted], video_frames={ep.name: frames})
    else:
        write_invivo_episode(tmp_path / "in" / ep.name, remounted, video_frames=frames)
    return ep


def _roll_depression(episode):
    from lapdrake.corpus.align import trocar_angles_from_quaternions
    return {arm: trocar_angles_from_quaternions(episode.loggers[arm]["imu"].values[:, :4], episode.imu_mount_roll_rad)[:, :2]
            for arm in episode.loggers}


def _rms_deg(a, b):
    from lapdrake.geometry import wrap_angle
    return float(np.degrees(np.sqrt(np.mean(wrap_angle(a - b) ** 2))))


SHAFT_ON_X = [np.cos(-np.pi / 4), 0.0, np.sin(-np.pi / 4), 0.0]   # q_BB' = RotY(−90°): board +x down the shaft


def test_a_board_with_the_shaft_on_x_is_corrected_to_within_2_degrees(tmp_path, capsys):
    from lapdrake.corpus.discover import load_episode
    truth = _roll_depression(_remounted_exvivo(tmp_path, SHAFT_ON_X))
    read = load_episode(tmp_path / "ex")
    got = _roll_depression(read)
    for arm in truth:
        assert read.metadata["imu_shaft_axis"][arm]["status"] == "corrected"
        assert _rms_deg(got[arm][:, 0], truth[arm][:, 0]) < 2.0 and _rms_deg(got[arm][:, 1], truth[arm][:, 1]) < 2.0
    assert any("IMU shaft axis +x fixed" in r for r in read.metadata["repairs"])
    assert main(["corpus", "check", str(tmp_path / "ex"), "--no-progress"]) == 0
    assert "+x fixed/+x fixed" in capsys.readouterr().out
    assert main(["replay", str(tmp_path / "ex"), "--no-video"]) == 0
    assert "repaired ex/20260915_121500: left: IMU shaft axis +x fixed" in capsys.readouterr().out


def test_an_invivo_board_with_the_shaft_on_minus_y_is_corrected_too(tmp_path):
    from lapdrake.corpus.discover import load_episode
    shaft_on_minus_y = [np.cos(-np.pi / 4), np.sin(-np.pi / 4), 0.0, 0.0]   # RotX(−90°) takes −y onto z
    truth = _roll_depression(_remounted_exvivo(tmp_path, shaft_on_minus_y, generation="invivo"))
    read = load_episode(tmp_path / "in" / "20260915_121500")
    got = _roll_depression(read)
    for arm in truth:
        assert read.metadata["imu_shaft_axis"][arm]["status"] == "corrected", read.metadata["imu_shaft_axis"][arm]
        assert _rms_deg(got[arm][:, 0], truth[arm][:, 0]) < 2.0 and _rms_deg(got[arm][:, 1], truth[arm][:, 1]) < 2.0


def test_without_rcm_rows_the_axis_is_assumed_and_the_override_corrects_it(tmp_path):
    from lapdrake.corpus.discover import load_episode
    from lapdrake.corpus.episode import ReadOptions
    truth = _roll_depression(_remounted_exvivo(tmp_path, SHAFT_ON_X, write_rcm=False))
    assumed = load_episode(tmp_path / "ex")
    assert assumed.metadata["imu_shaft_axis"]["left"]["status"] == "assumed (no rcm_position)"
    wrong = _roll_depression(assumed)
    assert _rms_deg(wrong["left"][:, 1], truth["left"][:, 1]) > 10.0   # what reading it as +z costs
    given = _roll_depression(load_episode(tmp_path / "ex", options=ReadOptions(imu_shaft_axis="+x")))
    for arm in truth:
        assert _rms_deg(given[arm][:, 0], truth[arm][:, 0]) < 2.0 and _rms_deg(given[arm][:, 1], truth[arm][:, 1]) < 2.0


def test_a_board_on_the_assumed_axis_agrees():
    from lapdrake.corpus.quirks import check_shaft_axis, quaternions_to_matrices
    ep = make_episode("exvivo", duration_s=2.0, seed=5, name="x")[0]
    q = ep.loggers["left"]["imu"].values[:, :4]
    verdict = check_shaft_axis(q, 0.1 * quaternions_to_matrices(q)[:, :, 2])
    assert verdict["status"] == "agrees" and verdict["angle_deg"] < 1.0 and verdict["correction_wxyz"] is None

# Local services: Ray 2.60 binds its services on every interface whatever `_node_ip_address` says (checked
# with `ss -ltnp` beside a local Ray; docs/files-as-they-come.md says which ports and how to close them);
# the dashboard is off (test_a_local_ray_starts_no_dashboard above).


# -- Random JSON where the layout has labels.json and session.json: a verdict, never an internal error --

_JSON = st.recursive(st.one_of(st.none(), st.booleans(), st.integers(-5, 400), st.floats(allow_nan=True),
                               st.text(max_size=5), st.sampled_from(["grasper_approach", "appendix_cut", "left"])),
                     lambda inner: st.one_of(st.lists(inner, max_size=4),
                                             st.dictionaries(st.sampled_from(["step", "f0", "f1", "t0", "t1", "frame",
                                                                              "phase", "side", "name"]), inner, max_size=5)),
                     max_leaves=12)


@pytest.fixture(scope="module")
def fuzz_folder(tmp_path_factory, episode):
    return _invivo(tmp_path_factory.mktemp("fuzz"), episode)


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(labels=st.dictionaries(st.sampled_from(["marks", "steps", "reviewed", "excluded", "note"]), _JSON, max_size=4),
       session=st.dictionaries(st.sampled_from(["sides", "devices", "left_board", "right_board"]), _JSON, max_size=3))
def test_random_labels_and_session_files_give_a_verdict_never_an_internal_error(fuzz_folder, labels, session):
    from lapdrake.corpus.inventory import inventory
    (fuzz_folder / "labels.json").write_text(json.dumps(labels))
    (fuzz_folder / "session.json").write_text(json.dumps(session))
    rows = inventory(fuzz_folder.parent)
    assert len(rows) == 1 and not any("internal error" in r for r in rows[0].reasons), rows[0].reasons


_H5_DATASETS = ["timestamp", "device_ms", "dist", "grip", "raw_quat", "rcm_position", "pc_recv", "tof/t", "tof/range_mm",
                "tof/range_status", "hall/t", "hall/adc", "imu/gyro"]
_REPLACEMENTS = st.sampled_from(["empty", "scalar", "strings", "2d", "short", "nan", "huge", "group", "bool"])


def _replacement(kind, old):
    old = np.atleast_1d(old)
    n = len(old)
    return {"empty": np.zeros(0), "scalar": np.float64(3.0), "strings": np.array([b"x"] * n),
            "2d": np.zeros((n, 7)), "short": old[: max(0, n // 3)], "nan": np.full(old.shape, np.nan),
            "huge": np.full(old.shape, 1e300), "bool": np.ones(old.shape, bool)}.get(kind)


@pytest.fixture(scope="module")
def fuzz_board_folder(tmp_path_factory, episode):
    root = tmp_path_factory.mktemp("fuzz_h5")
    folder = _invivo(root, episode)
    shutil.copyfile(_board(folder), root / "original.h5")
    return folder, root / "original.h5"


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(changes=st.lists(st.tuples(st.sampled_from(_H5_DATASETS), _REPLACEMENTS), min_size=1, max_size=3))
def test_random_logger_datasets_give_a_verdict_never_an_internal_error(fuzz_board_folder, changes):
    from lapdrake.corpus.inventory import inventory
    folder, original = fuzz_board_folder
    board = _board(folder)
    shutil.copyfile(original, board)
    with h5py.File(board, "a") as f:
        for name, kind in changes:
            old = f[name][()] if name in f and isinstance(f[name], h5py.Dataset) else np.zeros(5)
            if name in f:
                del f[name]
            if kind == "group":
                f.create_group(name)
            else:
                f[name] = _replacement(kind, np.asarray(old))
    rows = inventory(folder.parent)
    assert len(rows) == 1 and not any("internal error" in r for r in rows[0].reasons), (changes, rows[0].reasons)


@pytest.fixture(scope="module")
def fuzz_pair(tmp_path_factory):
    from lapdrake.learning.synthetic import write_corpus
    path = write_corpus(tmp_path_factory.mktemp("fuzz_npz"), num_episodes=1, num_frames=12)[0]
    with np.load(path) as data:
        return path, dict(data)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(changes=st.lists(st.tuples(st.sampled_from(["t", "obs", "actions", "phase", "phase_fraction", "time_to_boundary",
                                                   "valid", "frames", "frame_index", "obs_names"]),
                                  st.sampled_from(["drop", "empty", "scalar", "strings", "2d", "short", "nan"])),
                        min_size=1, max_size=3))
def test_random_pairs_are_a_verdict_for_training_never_an_exception_of_their_own(fuzz_pair, changes):
    from lapdrake.learning.dataset import load_episodes_reporting
    from lapdrake.learning.synthetic import tiny_config
    path, original = fuzz_pair
    arrays = dict(original)
    for name, kind in changes:
        if kind == "drop":
            arrays.pop(name, None)
        else:
            arrays[name] = _replacement(kind, np.asarray(arrays.get(name, np.zeros(5))))
    np.savez(path, **arrays)
    episodes, skipped = load_episodes_reporting([path], tiny_config().data)   # raises nothing else
    assert len(episodes) + len(skipped) == 1 and all(str(path) not in reason for _, reason in skipped)


@pytest.fixture(scope="module")
def fuzz_exvivo(tmp_path_factory):
    from lapdrake.corpus.exvivo import write_exvivo_session
    ep = make_episode("exvivo", duration_s=2.0, seed=6, name="20260915_131500")[0]
    root = write_exvivo_session(tmp_path_factory.mktemp("fuzz_ex") / "ex", [ep])
    return root, next((root / "labels").glob("*.jsonl"))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(record=st.dictionaries(st.sampled_from(["frames", "fps", "steps"]), _JSON, max_size=3),
       clip=st.dictionaries(st.sampled_from(["start_time", "stop_time", "fps", "frame_rate"]),
                            st.one_of(st.floats(allow_nan=True), st.integers(-10, 10**12),
                                      # h5py cannot store a NUL inside a string attribute: not a file to test
                                      st.text(st.characters(exclude_characters="\x00"), max_size=8),
                                      st.sampled_from(["2026-09-15T13:15:00", "x"])), max_size=3))
# Found by a CI run: a start ~1e16 s and a stop before it made a negative frame count, then an internal error.
@example(record={}, clip={"start_time": 1.52452430361236e+16, "fps": 605, "stop_time": 0.0})
@example(record={}, clip={"start_time": 100.0, "stop_time": 50.0})
def test_random_exvivo_labels_lines_and_clip_files_give_a_verdict(fuzz_exvivo, record, clip):
    from lapdrake.corpus.inventory import inventory
    root, labels = fuzz_exvivo
    labels.write_text(json.dumps({"episode": "episode_20260915_131500", **record}) + "\n")
    with h5py.File(root / "Blackmagic" / "episode_hyperdeck_20260915_131500.h5", "w") as f:
        for key, value in clip.items():
            f.attrs[key] = value
    rows = inventory(root)
    assert len(rows) == 1 and not any("internal error" in r for r in rows[0].reasons), (record, clip, rows[0].reasons)
