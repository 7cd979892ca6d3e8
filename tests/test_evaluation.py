"""`lapdrake evaluate`: the protocol's statistics, per-episode files, resume, and the same results on Ray."""

import json

import pytest
from pydrake.systems.analysis import Simulator

from lapdrake.cli import main as cli_main
from lapdrake.evaluation import stats
from lapdrake.tasks import Cluster, TaskFailed, run_tasks
from lapdrake.evaluation.evaluate import configure, episode_path, evaluate
from lapdrake.evaluation.timeline import plot_timeline
from lapdrake.scenario import load_scenario
from lapdrake.simulation import SCORED_STAGES

# Tiny episodes: the protocol's machinery, not its outcome (a 15 s episode takes minutes here).
DURATION_S = 0.5
SEEDS = (3, 4)
# Wall-clock fields are the only ones that may differ between two runs of the same seed.
WALL_CLOCK_FIELDS = ("wall_s", "realtime_factor")


def _episode(seed, reached=(), violation=False, sim_s=15.0):
    return {"seed": seed, "stages": {s: s in reached for s in SCORED_STAGES},
            "stage_times_s": {s: (1.0 + i if s in reached else None) for i, s in enumerate(SCORED_STAGES)},
            "trocar_violation": violation, "sim_s": sim_s}


def _simulated(episode):
    return {k: v for k, v in episode.items() if k not in WALL_CLOCK_FIELDS}


def test_wilson_intervals_reproduce_the_papers_table():
    # Table 2: 3/16 → 19 % [7–43], 13/16 → 81 % [57–93], 1/16 → 6 % [1–28], 0/16 → [0–19].
    for k, (lo, hi) in {3: (7, 43), 13: (57, 93), 1: (1, 28), 0: (0, 19), 11: (44, 86)}.items():
        got = stats.wilson_interval(k, 16)
        assert (round(100 * got[0]), round(100 * got[1])) == (lo, hi)
    assert stats.wilson_interval(0, 0) == (0.0, 1.0)


def test_fisher_reproduces_the_papers_p_values():
    # n_exec 3 vs 1, full approach 13/16 vs 5/16: p = 0.01; latency matching, lift 13/16 vs 3/16: p = 0.001.
    assert stats.fisher_p(13, 16, 5, 16) == pytest.approx(0.0113, abs=5e-4)
    assert stats.fisher_p(13, 16, 3, 16) == pytest.approx(0.0011, abs=5e-5)
    assert stats.fisher_p(4, 16, 4, 16) == pytest.approx(1.0)


def test_counts_score_progress_only_without_a_violation():
    full = ("grasp", "lift", "at_site", "jaw_on_tissue")
    episodes = [_episode(0, full), _episode(1, full, violation=True), _episode(2, ("grasp", "lift")),
                _episode(3, (*full, "cut"))]
    # Episode 2's right governor aborted (latched), episode 3's held: only an ABORT counts.
    episodes[2]["governor"] = {"left": {"mode": "OK"}, "right": {"mode": "ABORT", "reason": "RCM_ERROR"}}
    episodes[3]["governor"] = {"left": {"mode": "HOLD"}, "right": {"mode": "OK"}}
    episodes[2]["ended_by"] = "simulator error: A mesh field element was degenerate"
    c = stats.counts(episodes)
    assert c == {"grasp": 3, "lift": 3, "at_site": 2, "jaw_on_tissue": 2, "cut": 1,
                 "trocar_violation": 1, "full_approach": 2, "governor_abort": 1, "simulator_error": 1}
    s = stats.protocol_statistics(episodes)
    assert s["n"] == 4 and s["rates"]["full_approach"] == 0.5
    assert s["wilson95"]["full_approach"] == list(stats.wilson_interval(2, 4))


def test_timeline_draws_one_row_per_episode(tmp_path):
    episodes = [_episode(0, ("grasp", "lift", "at_site", "jaw_on_tissue", "cut")),
                _episode(1, ("grasp",), violation=True, sim_s=4.2), _episode(2)]
    path = plot_timeline(episodes, tmp_path / "t.png", duration_s=15.0)
    assert path.stat().st_size > 5000
    assert list(tmp_path.iterdir()) == [path]  # written under a temporary name, renamed


def _square(x):
    if x == 2:
        raise ValueError("two is refused")
    return x * x


def test_a_failing_task_does_not_stop_the_others():
    results = dict(run_tasks(_square, [(1,), (2,), (3,)], Cluster(workers=1)))
    assert results[0] == 1 and results[2] == 9
    assert isinstance(results[1], TaskFailed) and "two is refused" in results[1].message


@pytest.fixture(scope="module")
def in_process(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval1")
    result = evaluate(load_scenario(), out, episodes=len(SEEDS), first_seed=SEEDS[0], duration_s=DURATION_S,
                      cluster=Cluster(workers=1), progress=False)
    return out, result


def test_evaluate_writes_the_simulate_schema_and_the_protocol(in_process):
    from lapdrake.simulation import run_episode  # noqa: F401 - the schema's source
    out, result = in_process
    summary = json.loads((out / "summary.json").read_text())
    assert [e["seed"] for e in summary["episodes"]] == list(SEEDS)
    simulate_fields = {"seed", "stages", "stage_times_s", "trocar_violation", "max_rcm_error_mm", "grasp_depth_mm",
                       "cut_site_approach", "energy", "governor", "sim_s", "wall_s", "realtime_factor", "ended_by"}
    for e in summary["episodes"]:
        assert set(e) == simulate_fields
        assert {g["mode"] for g in e["governor"].values()} <= {"OK", "HOLD"}  # the scripted surgeon never aborts
        assert set(e["governor"]) == {"left", "right"}
        assert e["sim_s"] == pytest.approx(DURATION_S)
    assert summary["n"] == len(SEEDS)
    assert set(summary["counts"]) == {*SCORED_STAGES, "trocar_violation", "full_approach", "governor_abort",
                                      "simulator_error"}
    assert summary["counts"] == stats.counts(summary["episodes"])
    assert summary["wilson95"]["full_approach"] == list(stats.wilson_interval(summary["counts"]["full_approach"], 2))
    assert summary["protocol"]["driver"] == "scripted" and summary["protocol"]["duration_s"] == DURATION_S
    for seed in SEEDS:
        record = json.loads(episode_path(out, seed).read_text())
        assert record["seed"] == seed and record["fingerprint"] == summary["protocol"]["fingerprint"]
    assert (out / "timeline.png").exists()
    assert not list(out.rglob("*.tmp*"))
    assert result.ran == list(SEEDS) and result.kept == [] and result.failed == {}


def test_evaluate_resumes_without_running_a_written_episode(in_process, tmp_path, monkeypatch):
    import lapdrake.evaluation.evaluate as ev
    out, _ = in_process
    written = {seed: episode_path(out, seed).read_text() for seed in SEEDS}

    def refuse(*args):
        raise AssertionError("an episode on disk was run again")

    monkeypatch.setattr(ev, "episode_task", refuse)
    result = evaluate(load_scenario(), out, episodes=len(SEEDS), first_seed=SEEDS[0], duration_s=DURATION_S,
                      cluster=Cluster(workers=1), progress=False, plot=False)
    assert result.ran == [] and result.kept == list(SEEDS)
    assert {seed: episode_path(out, seed).read_text() for seed in SEEDS} == written


def test_evaluate_refuses_a_folder_of_another_configuration(in_process):
    out, _ = in_process
    with pytest.raises(ValueError, match="another configuration"):
        evaluate(load_scenario(), out, episodes=1, first_seed=SEEDS[0], duration_s=2 * DURATION_S,
                 cluster=Cluster(workers=1), progress=False)


def test_two_ray_workers_give_the_results_of_one_process(in_process, local_ray, tmp_path):
    out, _ = in_process
    result = evaluate(load_scenario(), tmp_path / "ray", episodes=len(SEEDS), first_seed=SEEDS[0],
                      duration_s=DURATION_S, cluster=Cluster(workers=2), progress=False)
    assert sorted(result.ran) == list(SEEDS) and result.failed == {}
    one = json.loads((out / "summary.json").read_text())
    two = result.summary
    assert [_simulated(e) for e in two["episodes"]] == [_simulated(e) for e in one["episodes"]]
    assert two["counts"] == one["counts"]
    assert two["run"]["in_process"] is False
    pids = {json.loads(episode_path(tmp_path / "ray", s).read_text())["task"]["pid"] for s in SEEDS}
    assert len(pids) >= 1 and all(pid != __import__("os").getpid() for pid in pids)


@pytest.mark.parametrize("argv, message", [
    (["--workers", "0"], "--workers 0 must be at least 1"),
    (["--episodes", "0"], "argument --episodes: 0 must be >= 1"),
    (["--duration", "-1"], "argument --duration: -1 must be > 0"),
    (["--duration", "nan"], "argument --duration: nan is not a finite number"),
    (["--policy", "/nonexistent/ckpt.pt"], "no such checkpoint"),
    (["--phase", "tcn"], "--phase applies to a policy"),
    (["--ray-address", "127.0.0.1:1"], "no Ray cluster answers at 127.0.0.1:1"),
    (["--ray-address", "nonsense"], "is not HOST:PORT"),
])
def test_evaluate_cli_refuses_bad_arguments_in_one_line(tmp_path, capsys, argv, message):
    assert cli_main(["evaluate", "--out", str(tmp_path / "o"), "--no-progress", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1


def test_configure_drives_with_the_policy_and_phase(tiny_checkpoint, tmp_path):
    ckpt = tiny_checkpoint
    s = configure(load_scenario(), str(ckpt), "manual")
    assert s.control.driver == "policy" and s.control.phase_source == "manual"
    assert s.control.policy_checkpoint == str(ckpt.resolve())
    with pytest.raises(ValueError, match="expected one of"):
        configure(load_scenario(), str(ckpt), "keyboard")
    bad = tmp_path / "ckpt.pt"
    bad.write_bytes(b"x")   # read before any episode runs, not in each episode's task
    with pytest.raises(ValueError, match="not a readable lapdrake policy checkpoint"):
        configure(load_scenario(), str(bad), "manual")
    base = load_scenario()
    assert configure(base, str(ckpt), latency_faithful=True).station.latency_faithful.enabled
    assert not base.station.latency_faithful.enabled   # a copy
    assert configure(base).station.latency_faithful.enabled is False


def test_evaluate_refuses_latency_faithful_off_a_sim_station(capsys):
    from lapdrake.resources import diagram_file
    assert cli_main(["evaluate", "--out", "/tmp/never", "--latency-faithful",
                     "--scenario", str(diagram_file("hardware.yaml"))]) == 2
    assert "--latency-faithful: the scenario's station is not a SimStation" in capsys.readouterr().err


def test_a_task_no_node_can_place_fails_instead_of_waiting_forever(local_ray):
    from lapdrake.tasks import Resources
    gpus = local_ray.cluster_resources().get("GPU", 0)
    # A lapdrake function: Ray workers import a task's function by module, and tests/ is not a package.
    task = stats.wilson_interval
    results = dict(run_tasks(task, [(0, 0)], Cluster(workers=2), Resources(num_cpus=1, num_gpus=gpus + 1)))
    assert isinstance(results[0], TaskFailed) and "GPU" in results[0].message
    assert dict(run_tasks(task, [(0, 0)], Cluster(workers=2))) == {0: (0.0, 1.0)}


def test_a_worker_whose_sources_differ_from_the_drivers_refuses_its_task(local_ray, monkeypatch):
    from lapdrake import tasks as engine
    worker_digest = engine.code_digest()
    assert len(worker_digest) == 16 and engine.code_digest() == worker_digest  # once per process
    # The driver as it was before a source file changed (the workers hash the files as they are now).
    monkeypatch.setattr(engine, "code_digest", lambda: "0123456789abcdef")
    results = dict(run_tasks(stats.wilson_interval, [(0, 0)], Cluster(workers=2)))
    assert isinstance(results[0], TaskFailed)
    assert results[0].message.startswith("CodeMismatch: this worker's lapdrake sources")
    assert f"(digest {worker_digest}) are not the driver's (0123456789abcdef)" in results[0].message
    monkeypatch.undo()
    assert dict(run_tasks(stats.wilson_interval, [(0, 0)], Cluster(workers=2))) == {0: (0.0, 1.0)}


class _StoppingSimulator(Simulator):
    """Drake's Simulator, stopped at 0.2 s by the error Drake raised when an appendix FEM element inverted
    in a study's episode (no cheap scene reproduces the inversion itself)."""

    def AdvanceTo(self, boundary_time):
        if boundary_time > 0.2:
            super().AdvanceTo(0.2)
            raise RuntimeError("A mesh field element was degenerate; cannot compute gradient.\n(detail)")
        return super().AdvanceTo(boundary_time)


def test_a_simulator_error_ends_the_episode_scored_as_far_as_it_got(monkeypatch, tmp_path):
    import lapdrake.simulation as simulation
    from lapdrake.evaluation.evaluate import format_summary
    from lapdrake.evaluation.sweep import markdown_table

    monkeypatch.setattr(simulation, "Simulator", _StoppingSimulator)
    scenario = load_scenario()
    scenario.station.camera.enabled = False
    episode = simulation.run_episode(scenario, seed=0, duration_s=DURATION_S)
    assert episode["ended_by"] == "simulator error: A mesh field element was degenerate; cannot compute gradient."
    assert episode["sim_s"] == pytest.approx(0.2)
    assert episode["stages"]["grasp"] is False and episode["max_rcm_error_mm"]["left"] >= 0.0
    summary = stats.protocol_statistics([episode, _episode(1, ("grasp",))])
    assert summary["counts"]["simulator_error"] == 1
    assert any(line.split()[0] == "simulator_error" and "1/2" in line for line in format_summary(summary))
    # A study row scores only the episodes that did not stop inside the simulator: 1 of 1, one error.
    row = {"factor": "", "label": "ref", "reference": True, "val_mae": 0.05,
           **stats.scored_statistics([episode, _episode(1, ("grasp",))])}
    assert row["n"] == 1 and row["episodes_run"] == 2 and row["counts"]["simulator_error"] == 1
    assert "| **ref** (reference) | 1 | 1 |" in markdown_table([row])
