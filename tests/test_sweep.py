"""`lapdrake sweep`: study files, cells from a reference and factors, Table 2's layout, kill and resume."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from lapdrake.evaluation import stats
from lapdrake.evaluation.sweep import (SweepError, csv_table, latex_table, load_study, markdown_table,
                                       resolve_cells, sweep, table_rows)

STUDY = """
study:
  name: tiny
  protocol: {{episodes: 2, duration_s: {duration}, first_seed: 0}}
  reference:
    label: "n_exec = 3"
    corpus: data
    policy_config: policy.yaml
    train_steps: 3
    n_exec: 3
    phase: oracle
  factors:
  - name: Replanning
    cells:
    - {{label: "n_exec = 1", n_exec: 1}}
"""


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory):
    from lapdrake.learning.config import config_to_yaml
    from lapdrake.learning.synthetic import tiny_config, write_corpus
    root = tmp_path_factory.mktemp("study")
    write_corpus(root / "data", num_episodes=3, num_frames=40)
    (root / "policy.yaml").write_text(config_to_yaml(tiny_config()))
    (root / "study.yaml").write_text(STUDY.format(duration=0.5))
    return root


def _row(label, k_violation, k_full, factor="F", reference=False, n=16):
    counts = {s: 0 for s in stats.SCORED_STAGES}
    counts.update(trocar_violation=k_violation, full_approach=k_full, lift=k_full)
    return {"factor": "" if reference else factor, "label": label, "slug": label, "reference": reference,
            "n": n, "counts": counts,
            "wilson95": {k: list(stats.wilson_interval(v, n)) for k, v in counts.items()},
            "val_mae": 0.148, "checkpoint": "c.pt", "fingerprint": "f", "episodes_missing": [], "wall_s": 1.0}


def test_study_cells_are_the_reference_with_what_they_set(study_dir):
    study = load_study(study_dir / "study.yaml")
    cells = resolve_cells(study)
    assert [c.label for c in cells] == ["n_exec = 3", "n_exec = 1"]
    assert cells[0].is_reference and not cells[1].is_reference
    assert cells[1].config.n_exec == 1 and cells[1].config.train_steps == 3
    assert cells[1].config.corpus == str(study_dir / "data")   # relative to the study file


def test_a_cell_sets_the_executor_and_the_controller_limit_of_its_scenario(study_dir, tmp_path, tiny_checkpoint):
    from lapdrake.evaluation.sweep import cell_scenario
    from lapdrake.scenario import ScenarioError, load_scenario
    text = STUDY.format(duration=0.5) + "  - name: Controller limit\n    cells:\n" \
        "    - {label: slow, max_tip_speed_m_s: 0.05}\n    - {label: absurd, max_tip_speed_m_s: 9.0}\n" \
        "    - {label: faithful, latency_faithful: true}\n" \
        "    - {label: smooth, max_tip_accel_m_s2: 1.0, max_roll_accel_rad_s2: 20.0, instrument_clearance_m: 0.01,\n" \
        "       max_joint_accel_rad_s2: 5.0}\n" \
        "    - {label: backwards, max_tip_accel_m_s2: -1.0}\n"
    (study_dir / "limits.yaml").write_text(text)
    reference, n_exec_1, slow, absurd, faithful, smooth, backwards = resolve_cells(
        load_study(study_dir / "limits.yaml"))
    base = load_scenario()
    checkpoint = tiny_checkpoint
    s = cell_scenario(base, n_exec_1, str(checkpoint), tmp_path)
    assert s.control.executor.n_exec == 1 and s.control.rcm_ik.max_tip_speed_m_s == base.control.rcm_ik.max_tip_speed_m_s
    s = cell_scenario(base, slow, str(checkpoint), tmp_path)
    assert s.control.rcm_ik.max_tip_speed_m_s == 0.05 and s.control.executor.n_exec == 3
    with pytest.raises(ScenarioError, match="max_tip_speed_m_s"):
        cell_scenario(base, absurd, str(checkpoint), tmp_path)
    s = cell_scenario(base, faithful, str(checkpoint), tmp_path)
    assert s.station.latency_faithful.enabled and not base.station.latency_faithful.enabled
    assert s.station.latency_faithful.arm_delay_ms == base.station.latency_faithful.arm_delay_ms
    s = cell_scenario(base, smooth, str(checkpoint), tmp_path)
    ik = s.control.rcm_ik
    assert (ik.max_tip_accel_m_s2, ik.max_roll_accel_rad_s2, ik.instrument_clearance_m) == (1.0, 20.0, 0.01)
    assert ik.max_joint_accel_rad_s2 == 5.0 and base.control.rcm_ik.max_joint_accel_rad_s2 == 10.0
    assert ik.period_s == base.control.rcm_ik.period_s
    with pytest.raises(ScenarioError, match="max_tip_accel_m_s2"):
        cell_scenario(base, backwards, str(checkpoint), tmp_path)


def test_study_file_refuses_an_unknown_key_naming_it(tmp_path):
    (tmp_path / "s.yaml").write_text("study:\n  reference: {label: a, n_exce: 1}\n")
    with pytest.raises(SweepError, match="n_exce"):
        load_study(tmp_path / "s.yaml")


def test_a_cell_with_nothing_to_train_on_is_refused(tmp_path):
    (tmp_path / "s.yaml").write_text("study:\n  reference: {label: a}\n")
    with pytest.raises(SweepError, match="give a checkpoint"):
        resolve_cells(load_study(tmp_path / "s.yaml"))


def test_tables_have_table2_layout_and_fisher_p_against_the_reference():
    # The paper's replanning rows: n_exec 3 (reference) 3/16 violations, 13/16 full approach;
    # n_exec 1: 11/16 and 5/16, p = 0.01 for both.
    rows = [_row("n_exec = 3", 3, 13, reference=True), _row("n_exec = 1", 11, 5, factor="Replanning")]
    rows[0]["grasp_depth_mm"] = 10.8  # the paper's; the second row reports none
    entries = table_rows(rows)
    assert entries[0] == {"header": "Replanning"}
    assert entries[1]["row"]["reference"] and entries[1]["p_violation"] is None
    assert entries[2]["p_violation"] == pytest.approx(0.0113, abs=5e-4)
    assert entries[2]["p_full_approach"] == pytest.approx(0.0113, abs=5e-4)
    # The n_exec 3 reference: 12 of 16 episodes above the 5 mm governor abort; now a column.
    rows[0]["counts"]["governor_abort"] = 12
    rows[0]["peak_rcm_mm"] = {"max": 7.25, "p95": 6.5}
    entries = table_rows(rows)
    assert entries[2]["p_governor_abort"] == pytest.approx(stats.fisher_p(0, 16, 12, 16))
    md = markdown_table(rows, "replanning")
    assert ("| **n_exec = 3** (reference) | 16 | 0 | 19% [7–43] | 81% | 81% [57–93] | 75% [51–90] | 7.25 / 6.50 "
            "| 10.8 | 0.148 |  |  |  |") in md
    assert "| n_exec = 1 | 16 | 0 | 69% [44–86] | 31% | 31% [14–56] | 0% [0–19] | — / — | — | 0.148 | 0.011 | 0.011 | 1.6e-05 |" in md
    assert "Cut" not in md  # rows without the closed-loop extras: Table 2 alone
    from lapdrake.evaluation.stats import closed_loop_extras
    episodes = [{"max_rcm_error_mm": {"left": 0.3, "right": 0.7},
                 "energy": {"granted_s": 1.5, "granted_with_jaw_open_s": 0.0}},
                {"max_rcm_error_mm": {"left": 1.9, "right": 0.5},
                 "energy": {"granted_s": 0.5, "granted_with_jaw_open_s": 0.02}}]
    extras = closed_loop_extras(episodes)
    assert extras == {"max_rcm_error_mm": {"left": 1.9, "right": 0.7}, "rcm_within_target": 1,
                      "energy_granted_s": 1.0, "energy_with_jaw_open_s": 0.02}
    rows[0].update(extras)
    rows[0]["counts"].update(cut=12)
    assert "| n_exec = 3 | 75% | 1/16 | 1.90 / 0.70 | 0.02 |" in markdown_table(rows, "replanning")
    tex = latex_table(rows)
    assert (r"\textbf{n\_exec = 3} & 16 & 0 & 19\% [7--43] & 81\% & 81\% [57--93] & 75\% [51--90] & 7.25 / 6.50 "
            r"& 10.8 & 0.148") in tex
    assert r"\multicolumn{13}{@{}l}{\textit{Replanning}}" in tex
    lines = csv_table(rows).splitlines()
    assert len(lines) == 3 and lines[0].startswith("factor,label,reference,baseline,n,episodes_run,simulator_error")
    header = lines[0].split(",")
    ref = dict(zip(header, lines[1].split(",")))
    assert (ref["governor_abort"], ref["peak_rcm_max_mm"], ref["peak_rcm_p95_mm"]) == ("12", "7.25", "6.5")
    assert float(ref["governor_abort_ci_low"]) == pytest.approx(stats.wilson_interval(12, 16)[0])
    assert dict(zip(header, lines[2].split(",")))["p_governor_abort"].startswith("1.6")


def _episode(seed, full=True, violation=False, error=False, abort=False, rcm=(0.3, 0.4)):
    stages = {s: full for s in stats.SCORED_STAGES}
    return {"seed": seed, "stages": stages, "trocar_violation": violation,
            "ended_by": "simulator error: degenerate element" if error else "duration",
            "governor": {"left": {"mode": "ABORT" if abort else "OK"}, "right": {"mode": "OK"}},
            "max_rcm_error_mm": {"left": rcm[0], "right": rcm[1]},
            "energy": {"granted_s": 1.0, "granted_with_jaw_open_s": 0.0}}


def test_an_episode_stopped_inside_the_simulator_is_its_own_column_never_a_failure(tmp_path):
    """The issue's seed-15 episode: 13 of the 15 scored episodes, not 13/16; Wilson and Fisher on 15."""
    from lapdrake.evaluation.sweep import CellConfig, Cell, cell_row
    episodes = [_episode(s) for s in range(13)] + [_episode(13, full=False, abort=True, rcm=(6.0, 0.2)),
                                                   _episode(14, full=False, violation=True, rcm=(0.1, 2.0)),
                                                   _episode(15, full=False, error=True, rcm=(9.0, 9.0))]
    summary = {"episodes": episodes, "protocol": {"fingerprint": "f", "seeds_missing": []}}
    row = cell_row(Cell("Latency matching", "Without", "without", CellConfig(label="Without")), summary,
                   0.138, "c.pt", 1.0)
    assert row["n"] == 15 and row["episodes_run"] == 16
    assert row["counts"]["full_approach"] == 13 and row["counts"]["simulator_error"] == 1
    assert row["counts"]["trocar_violation"] == 1 and row["counts"]["governor_abort"] == 1
    assert row["wilson95"]["full_approach"] == pytest.approx(list(stats.wilson_interval(13, 15)))
    peaks = [0.4] * 13 + [6.0, 2.0]                          # the stopped episode's 9 mm is not scored
    assert row["peak_rcm_mm"]["max"] == 6.0
    assert row["peak_rcm_mm"]["p95"] == pytest.approx(float(np.percentile(peaks, 95)))
    ref = _row("With", 3, 13, reference=True)
    entries = table_rows([ref, row])
    assert entries[2]["p_full_approach"] == pytest.approx(stats.fisher_p(13, 15, 13, 16))
    md = markdown_table([ref, row])
    assert "| Without | 15 | 1 | 7% [1–30] | 87% | 87% [62–96] | 7% [1–30] | 6.00 /" in md
    line = next(l for l in csv_table([ref, row]).splitlines() if l.startswith("Latency"))
    fields = dict(zip(csv_table([ref, row]).splitlines()[0].split(","), line.split(",")))
    assert (fields["n"], fields["episodes_run"], fields["simulator_error"]) == ("15", "16", "1")


def _cell_files(out, slug):
    return {p: p.stat().st_mtime_ns for p in (out / "cells" / slug).rglob("*") if p.is_file()}


def test_a_killed_sweep_resumes_without_recomputing_a_finished_cell(study_dir, tmp_path):
    out = tmp_path / "out"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "lapdrake.cli", "sweep", str(study_dir / "study.yaml"),
                             "--out", str(out), "--workers", "1", "--no-progress"],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    first = out / "cells" / "n_exec_3" / "cell.json"
    second = out / "cells" / "replanning_n_exec_1" / "cell.json"
    deadline = time.monotonic() + 240
    try:
        while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
        assert first.exists(), proc.stderr.read().decode() if proc.poll() is not None else "timed out"
        proc.send_signal(signal.SIGKILL)   # mid-way: the second cell is still running
    finally:
        proc.kill()
        proc.wait()
    assert not second.exists(), "the sweep finished before it could be killed; nothing was resumed"
    finished = _cell_files(out, "n_exec_3")
    train = next((out / "checkpoints").glob("*/train.json"))
    trained = train.stat().st_mtime_ns

    result = sweep(load_study(study_dir / "study.yaml"), out, progress=False, log=lambda _: None)
    assert result.kept == ["n_exec = 3"] and result.ran == ["n_exec = 1"] and result.failed == {}
    assert _cell_files(out, "n_exec_3") == finished          # not one file of the finished cell rewritten
    assert train.stat().st_mtime_ns == trained               # the shared checkpoint not trained again
    assert second.exists()
    assert [r["label"] for r in result.rows] == ["n_exec = 3", "n_exec = 1"]
    assert all(r["n"] == 2 for r in result.rows)
    md = (out / "table.md").read_text()
    assert "n_exec = 1" in md and "(reference)" in md
    assert (out / "table.csv").exists() and (out / "table.tex").exists()
    assert json.loads(second.read_text())["checkpoint"] == json.loads(first.read_text())["checkpoint"]


def test_cells_that_differ_only_at_run_time_share_a_training(study_dir, tmp_path):
    from lapdrake.evaluation.sweep import CellConfig, train_spec
    study = load_study(study_dir / "study.yaml")
    ref, n1 = resolve_cells(study)
    assert train_spec(ref, tmp_path).key == train_spec(n1, tmp_path).key      # n_exec: same checkpoint
    demos = dataclasses_replace(ref, demos=str(study_dir), corpus=None)
    on = train_spec(demos, tmp_path)
    off = train_spec(dataclasses_replace(ref, demos=str(study_dir), corpus=None, latency_matching=False), tmp_path)
    assert on.key != off.key and on.latency_matching and not off.latency_matching
    more = dataclasses_replace(ref, train_steps=5)
    assert train_spec(more, tmp_path).key != train_spec(ref, tmp_path).key
    assert isinstance(ref.config, CellConfig)


def dataclasses_replace(cell, **fields):
    import dataclasses
    return dataclasses.replace(cell, config=dataclasses.replace(cell.config, **fields))


def test_latency_matching_off_changes_the_training_pairs_and_keeps_the_deployed_compensator(
        study_dir, tmp_path, tiny_checkpoint):
    """The paper's ablation: only the pairs differ; the run-time variant is its own named factor."""
    from lapdrake.evaluation.sweep import cell_scenario, train_spec
    from lapdrake.latency import load_latency_table
    from lapdrake.scenario import load_scenario
    ckpt = tiny_checkpoint
    ref, n1 = resolve_cells(load_study(study_dir / "study.yaml"))
    on = cell_scenario(load_scenario(), ref, str(ckpt), tmp_path)
    assert on.control.latency_table == "" and on.control.executor.n_exec == 3
    assert cell_scenario(load_scenario(), n1, str(ckpt), tmp_path).control.executor.n_exec == 1
    unmatched = dataclasses_replace(ref, demos=str(study_dir), corpus=None, latency_matching=False)
    off = cell_scenario(load_scenario(), unmatched, str(ckpt), tmp_path)
    assert off.control.latency_table == on.control.latency_table == ""   # the deployed compensator
    assert not train_spec(unmatched, tmp_path).latency_matching            # the pairs are what differ
    runtime = dataclasses_replace(ref, runtime_latency_matching=False)
    assert train_spec(runtime, tmp_path).key == train_spec(ref, tmp_path).key   # same checkpoint
    table = load_latency_table(cell_scenario(load_scenario(), runtime, str(ckpt), tmp_path).control.latency_table)
    for channel in ("imu", "tof", "hall"):
        assert table.shift_s(channel) == 0.0
    assert table.depth_gain != 1.0   # the depth calibration is kept: only the timing is unmatched


@pytest.mark.slow
def test_a_latency_matching_study_exports_trains_and_evaluates_from_demonstrations(tmp_path):
    """The ex-vivo ablation's path end to end, tiny: demos → pairs with and without latency matching →
    two trainings → evaluation with the ex-vivo logger → the table."""
    from lapdrake.demos import generate_demos
    from lapdrake.learning.config import config_to_yaml
    from lapdrake.learning.synthetic import tiny_config
    from lapdrake.scenario import load_scenario
    generate_demos(load_scenario(), tmp_path / "demos", 2, "exvivo", 0, duration_s=3.0, progress=False)
    (tmp_path / "policy.yaml").write_text(config_to_yaml(tiny_config()))
    (tmp_path / "study.yaml").write_text("""
study:
  name: latency_matching_tiny
  logger_generation: exvivo
  protocol: {episodes: 1, duration_s: 0.5, first_seed: 0}
  reference: {label: With, demos: demos, policy_config: policy.yaml, train_steps: 2, latency_matching: true}
  factors:
  - name: Latency matching
    cells:
    - {label: Without, latency_matching: false}
""")
    result = sweep(load_study(tmp_path / "study.yaml"), tmp_path / "out", progress=False, log=lambda _: None)
    assert result.failed == {} and [r["label"] for r in result.rows] == ["With", "Without"]
    with_, without = result.rows
    assert with_["checkpoint"] != without["checkpoint"]       # two trainings, on differently aligned pairs
    pairs = sorted((tmp_path / "out" / "checkpoints").glob("*/pairs/**/*.npz"))
    assert len(pairs) == 4, sorted(p.relative_to(tmp_path) for p in (tmp_path / "out").rglob("*"))
    assert "Without" in (tmp_path / "out" / "table.md").read_text()


def test_mae_against_violations_is_a_rank_correlation_across_rows():
    from lapdrake.evaluation.sweep import mae_violation_correlation
    rows = [_row("a", 3, 13, reference=True), _row("b", 9, 6), _row("c", 11, 5), _row("d", 14, 2)]
    for row, mae in zip(rows, (0.148, 0.143, 0.142, 0.138)):   # Table 2's unfrozen-blocks rows, roughly
        row["val_mae"] = mae
    corr = mae_violation_correlation(rows)
    assert corr["rows"] == 4 and corr["rho"] == pytest.approx(-1.0)
    assert "Spearman ρ = -1.00" in markdown_table(rows)
    assert mae_violation_correlation(rows[:2]) is None


def test_a_study_reports_both_loops_and_the_blind_rows_on_the_same_seeds(study_dir, tmp_path, tiny_checkpoint):
    text = (f"study:\n  name: loops\n  loops: [instant, latency_faithful]\n"
            f"  protocol: {{episodes: 1, duration_s: 0.3, first_seed: 2}}\n"
            f"  reference: {{label: policy, checkpoint: {tiny_checkpoint}}}\n"
            f"  factors:\n  - name: Blind rows\n    cells:\n    - {{label: image held, baseline: blind_image}}\n"
            f"    - {{label: mean replay, baseline: open_loop_replay, replay_pairs: data}}\n")
    (study_dir / "loops.yaml").write_text(text)
    study = load_study(study_dir / "loops.yaml")
    result = sweep(study, tmp_path / "out", progress=False, log=lambda *_: None)
    assert not result.failed and [r["label"] for r in result.rows] == ["policy", "image held", "mean replay"]
    for row in result.rows:
        assert list(row["loops"]) == ["instant", "latency_faithful"]
        assert row["loops"]["instant"]["fingerprint"] != row["loops"]["latency_faithful"]["fingerprint"]
        for loop in ("instant", "latency_faithful"):
            folder = tmp_path / "out" / "cells" / row["slug"] / ("" if loop == "instant" else "loop_latency_faithful")
            assert json.loads((folder / "episodes" / "seed_0002.json").read_text())["seed"] == 2
    replay = json.loads((tmp_path / "out" / "cells" / result.rows[2]["slug"] / "evaluation.json").read_text())
    assert replay["baseline"] == "open_loop_replay" and replay["replay_trajectory"].endswith("mean_demonstration.npz")
    md = (tmp_path / "out" / "table.md").read_text()
    assert "Full approach, latency_faithful" in md and "p (latency_faithful vs instant)" in md
    assert "latency_faithful_full_approach" in csv_table(result.rows).splitlines()[0]
    (study_dir / "both.yaml").write_text(text.replace("baseline: blind_image", "baseline: blind_image, latency_faithful: true"))
    with pytest.raises(SweepError, match="loops"):
        resolve_cells(load_study(study_dir / "both.yaml"))


def test_intermediate_checkpoints_of_one_training_are_rows_without_retraining(study_dir, tmp_path):
    """`checkpoint_steps`: one run of the reference's 4 steps keeps its step-2 checkpoint; both are rows,
    with their own validation MAE; the study JSON holds every episode and the MAE scatter is drawn."""
    import torch
    (study_dir / "steps.yaml").write_text(
        "study:\n  name: steps\n  protocol: {episodes: 1, duration_s: 0.3, first_seed: 0}\n"
        "  reference: {label: final, corpus: data, policy_config: policy.yaml, train_steps: 4}\n"
        "  factors:\n  - name: Training steps\n    checkpoint_steps: [2]\n")
    study = load_study(study_dir / "steps.yaml")
    ref, two = resolve_cells(study)
    assert two.label == "2 steps" and two.config.checkpoint_step == 2 and two.config.train_steps == 4
    out = tmp_path / "out"
    result = sweep(study, out, progress=False, log=lambda *_: None)
    assert not result.failed
    trainings = list((out / "checkpoints").glob("*/train.json"))
    assert len(trainings) == 1                                   # one run for both rows
    facts = json.loads(trainings[0].read_text())
    final, early = result.rows
    assert early["checkpoint"] == facts["snapshots"]["2"]["checkpoint"] != final["checkpoint"]
    assert torch.load(early["checkpoint"], weights_only=False)["step"] == 2
    assert torch.load(final["checkpoint"], weights_only=False)["step"] == 4
    assert early["val_mae"] == facts["snapshots"]["2"]["val_mae"] and np.isfinite(early["val_mae"])
    record = json.loads((out / "study.json").read_text())
    assert [len(r["episodes"]) for r in record["rows"]] == [1, 1]
    assert record["rows"][1]["episodes"][0]["seed"] == 0 and "mae_correlation" in record
    assert (out / "mae_scatter.png").stat().st_size > 0
    from lapdrake.evaluation.study_plan import plan_study
    plan = plan_study(study, out)                     # what is done is not planned again; its costs are measured
    assert plan["episodes_to_run"] == 0 and plan["trainings_to_run"] == 0 and plan["wall_s"]["unlimited"] == 0
    assert plan["costs"]["source"].startswith("measured") and plan["trainings"][0]["snapshots"] == [2]
    (study_dir / "late.yaml").write_text((study_dir / "steps.yaml").read_text().replace("[2]", "[3]"))
    with pytest.raises(SweepError, match="kept no checkpoint at step 3"):   # not silently the final one
        sweep(load_study(study_dir / "late.yaml"), out, progress=False, log=lambda *_: None)
    (study_dir / "past.yaml").write_text((study_dir / "steps.yaml").read_text().replace("[2]", "[9]"))
    with pytest.raises(SweepError, match="checkpoint_step 9"):
        resolve_cells(load_study(study_dir / "past.yaml"))


def test_mae_correlations_have_an_interval_and_cover_governor_aborts():
    from lapdrake.evaluation.sweep import mae_correlations, spearman_with_ci
    from scipy.stats import spearmanr
    rows = [_row("a", 3, 13, reference=True), _row("b", 9, 6), _row("c", 11, 5), _row("d", 14, 2),
            _row("e", 5, 9), _row("blind", 16, 0)]
    for row, mae, aborts in zip(rows, (0.148, 0.143, 0.142, 0.138, 0.146, 0.2), (12, 3, 4, 0, 2, 16)):
        row["val_mae"] = mae
        row["counts"]["governor_abort"] = aborts
    rows[-1]["baseline"] = "blind_image"             # not the checkpoint's actions: left out
    corr = mae_correlations(rows)["loops"]["row"]
    v, g = corr["trocar_violation"], corr["governor_abort"]
    assert v["rows"] == 5 and v["rho"] == pytest.approx(-1.0)
    expected = spearmanr([0.148, 0.143, 0.142, 0.138, 0.146], [12, 3, 4, 0, 2])
    assert g["rho"] == pytest.approx(expected.statistic) and g["p"] == pytest.approx(expected.pvalue)
    lo, hi = g["ci95"]
    assert -1 <= lo < g["rho"] < hi <= 1
    # Fisher z with the 1.06/(n-3) variance: wider with fewer rows.
    wide = spearman_with_ci([1, 2, 3, 4], [1, 3, 2, 4])
    narrow = spearman_with_ci(list(range(40)), [i + (3 if i % 2 else -3) for i in range(40)])
    assert wide["ci95"][1] - wide["ci95"][0] > narrow["ci95"][1] - narrow["ci95"][0]
    assert spearman_with_ci([1, 2, 3], [1, 2, 3])["ci95"] is None     # ρ defined, its interval is not
    md = markdown_table(rows)
    assert "against governor-abort rate across rows: Spearman ρ = " in md and "95% CI [" in md


@pytest.mark.slow
def test_a_tcn_trained_in_the_simulators_own_domain_is_a_phase_row(study_dir, tmp_path, tiny_checkpoint):
    """`phase_train: sim`: scripted episodes of the study's scenario → pairs → train-phase with the
    cell's policy encoder frozen → the cell runs that TCN; a second sweep reuses it."""
    from lapdrake.learning.phase_tcn import load_phase_predictor
    (study_dir / "phase_sim.yaml").write_text(
        f"study:\n  name: phase_sim\n  protocol: {{episodes: 1, duration_s: 0.3, first_seed: 0}}\n"
        f"  phase_sim: {{episodes: 2, first_seed: 1000, duration_s: 3.0, steps: 2}}\n"
        f"  reference: {{label: Oracle phase, checkpoint: {tiny_checkpoint}, phase: oracle}}\n"
        f"  factors:\n  - name: Phase input\n    cells:\n    - {{label: TCN (simulator), phase_train: sim}}\n")
    study = load_study(study_dir / "phase_sim.yaml")
    out = tmp_path / "out"
    result = sweep(study, out, progress=False, log=lambda *_: None)
    assert not result.failed, result.failed
    facts = json.loads(next((out / "phase_tcn").glob("*/phase.json")).read_text())
    assert facts["demos"] == 2 and facts["source"] == "sim" and facts["encoder_checkpoint"] == str(tiny_checkpoint)
    load_phase_predictor(facts["phase_checkpoint"])                 # a real TCN checkpoint
    evaluation = json.loads((out / "cells" / result.rows[1]["slug"] / "evaluation.json").read_text())
    assert evaluation["phase_source"] == "tcn" and evaluation["phase_checkpoint"] == facts["phase_checkpoint"]
    oracle = json.loads((out / "cells" / result.rows[0]["slug"] / "evaluation.json").read_text())
    assert oracle["phase_source"] == "oracle"
    (study_dir / "phase_bad.yaml").write_text((study_dir / "phase_sim.yaml").read_text().replace(
        "phase_train: sim", "phase_train: sim, phase: manual"))
    with pytest.raises(SweepError, match="contradicts"):
        resolve_cells(load_study(study_dir / "phase_bad.yaml"))


def test_a_tcn_trained_on_the_cells_own_demonstration_video_is_a_phase_row(study_dir, tmp_path):
    """`phase_train: demos`: the TCN on the pairs the policy trained on, its encoder frozen."""
    (study_dir / "phase_demos.yaml").write_text(
        "study:\n  name: phase_demos\n  protocol: {episodes: 1, duration_s: 0.3, first_seed: 0}\n"
        "  phase_sim: {steps: 2}\n"
        "  reference: {label: Oracle, corpus: data, policy_config: policy.yaml, train_steps: 2, phase: oracle}\n"
        "  factors:\n  - name: Phase input\n    cells:\n    - {label: TCN (demo video), phase_train: demos}\n")
    result = sweep(load_study(study_dir / "phase_demos.yaml"), tmp_path / "out", progress=False, log=lambda *_: None)
    assert not result.failed, result.failed
    facts = json.loads(next((tmp_path / "out" / "phase_tcn").glob("*/phase.json")).read_text())
    assert facts["source"] == "demos" and facts["pairs"] == str(study_dir / "data") and facts["demos"] == 3
    assert facts["encoder_checkpoint"] == result.rows[1]["checkpoint"] == result.rows[0]["checkpoint"]
    evaluation = json.loads((tmp_path / "out" / "cells" / result.rows[1]["slug"] / "evaluation.json").read_text())
    assert evaluation["phase_source"] == "tcn" and evaluation["phase_checkpoint"] == facts["phase_checkpoint"]
    (study_dir / "phase_reuse.yaml").write_text(
        "study:\n  reference: {label: a, checkpoint: policy.yaml, phase_train: demos}\n")
    with pytest.raises(SweepError, match="reuses a checkpoint"):
        resolve_cells(load_study(study_dir / "phase_reuse.yaml"))


def test_a_plan_lists_the_work_and_projects_its_wall_time_without_running(study_dir, tmp_path):
    from lapdrake.evaluation.study_plan import Task, TaskCosts, plan_study, schedule_wall_s
    costs = TaskCosts(episode_s_per_sim_s=10.0, train_step_s=2.0, phase_step_s=1.0)
    plan = plan_study(load_study(study_dir / "study.yaml"), tmp_path / "none", costs)
    assert [c["label"] for c in plan["cells"]] == ["n_exec = 3", "n_exec = 1"]
    assert len(plan["trainings"]) == 1 and plan["trainings"][0]["cells"] == ["n_exec = 3", "n_exec = 1"]
    assert plan["episodes"] == plan["episodes_to_run"] == 4 and not any((tmp_path / "none").glob("*"))
    # One 3-step training (6 s), then four 0.5 s episodes (5 s each).
    assert plan["wall_s"]["1"] == pytest.approx(26.0) and plan["wall_s"]["2"] == pytest.approx(16.0)
    assert plan["wall_s"]["unlimited"] == pytest.approx(11.0)
    # A task holding two workers holds back the next on two, not on three.
    tasks = [Task("a", 10.0, cpus=2), Task("b", 5.0)]
    assert schedule_wall_s(tasks, 2) == 15.0 and schedule_wall_s(tasks, 3) == 10.0
    assert schedule_wall_s([Task("a", 3.0), Task("b", 4.0, after=("a",))], None) == 7.0


def test_the_table2_study_loads_and_plans_every_row_in_both_loops():
    from pathlib import Path
    from lapdrake.evaluation.study_plan import format_plan, plan_study
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "studies" / "table2.yaml"
    study = load_study(path)
    plan = plan_study(study)
    labels = {(c["factor"], c["label"]) for c in plan["cells"]}
    for row in [("", "DP, DINOv3, last block unfrozen"), ("Model", "DP, ResNet-18"), ("Model", "DP, DINOv3 frozen"),
                ("Phase input", "TCN (demo video)"), ("Phase input", "TCN (simulator)"),
                ("Unfrozen DINOv3 blocks", "Last 4 blocks"), ("Latency matching", "Without"),
                ("Replanning", "n_exec = 1"), ("Training steps", "3000 steps"), ("Blind rows", "First frame held")]:
        assert row in labels
    assert study.loops == ["instant", "latency_faithful"] and study.protocol.episodes == 16
    assert plan["episodes"] == 16 * 2 * len(plan["cells"])
    # 0 and 1..4 unfrozen blocks, ResNet-18 and the unmatched pairs: 7 trainings, the shared ones once.
    assert len(plan["trainings"]) == 7 and len(plan["phase_sims"]) == 2
    reference = next(t for t in plan["trainings"] if "Replanning" not in t and "n_exec = 1" in t["cells"])
    assert reference["snapshots"] == [1000, 2000, 3000, 4000, 5000]
    assert plan["wall_s"]["unlimited"] < plan["wall_s"]["16"] < plan["wall_s"]["2"]
    assert "projected wall time" in format_plan(plan)


def test_plan_on_the_command_line_runs_nothing(study_dir, tmp_path):
    from lapdrake.cli import main
    assert main(["sweep", str(study_dir / "study.yaml"), "--plan"]) == 0
    assert main(["sweep", str(study_dir / "study.yaml")]) == 2          # a run needs --out


def test_a_training_resumed_past_a_step_it_did_not_keep_is_refused_not_silently_final(study_dir, tmp_path):
    import dataclasses
    from lapdrake.evaluation.sweep import TrainSpec, train_task
    from lapdrake.learning.config import config_to_yaml
    from lapdrake.learning.synthetic import tiny_config
    from lapdrake.learning.train import train_policy
    config = tiny_config()
    config = dataclasses.replace(config, train=dataclasses.replace(config.train, steps=4))
    train_policy(study_dir / "data", config, tmp_path / "ckpt.pt", stop_at_step=3, progress=False, log=lambda *_: None)
    spec = TrainSpec(key="k", out_dir=str(tmp_path), config_yaml=config_to_yaml(config),
                     corpus=str(study_dir / "data"), snapshot_steps=(2,))
    with pytest.raises(SweepError, match=r"resumed past step\(s\) 2"):
        train_task(spec)


def test_cut_site_approach_summarises_the_episodes_that_have_the_record():
    from lapdrake.evaluation.stats import cut_site_approach
    episodes = [{"cut_site_approach": {"closest_mm": 4.0, "closest_at_s": 9.1, "at_bite_mm": 5.0}},
                {"cut_site_approach": {"closest_mm": 30.0, "closest_at_s": 14.9, "at_bite_mm": None}},
                {"cut_site_approach": {"closest_mm": 12.0, "closest_at_s": 11.0, "at_bite_mm": 17.0}},
                {"stages": {}}]  # written before the record: left out, not counted as a miss
    summary = cut_site_approach(episodes)
    assert summary["episodes"] == 3 and summary["bites"] == 2
    assert summary["closest_mm_median"] == pytest.approx(12.0)
    assert summary["at_bite_mm_median"] == pytest.approx(11.0)
    empty = cut_site_approach([{"stages": {}}])
    assert empty["episodes"] == 0 and np.isnan(empty["closest_mm_median"])
