"""The protocol's blind rows (lapdrake.evaluation.baselines): built by the same builder, on the same seeds.

blind_image: the policy is shown the episode's first frame at every step (stamps live, pixels held).
open_loop_replay: the mean demonstration of a pairs folder, per phase and fraction bin, is what the
driver publishes at each policy step, on the oracle phase clock, into the same ChunkExecutor.
"""


import json

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from lapdrake.builder import build_diagram
from lapdrake.contract import ACTION_NAMES, CHUNK_LENGTH, PHASES
from lapdrake.evaluation.baselines import configure_cell, mean_demonstration, write_mean_demonstration
from lapdrake.evaluation.evaluate import EvaluationError
from lapdrake.learning.dataset import episode_paths
from lapdrake.learning.synthetic import write_corpus
from lapdrake.scenario import load_scenario
from lapdrake.systems.control.mean_demonstration_replay import MeanDemonstrationTable


def test_blind_image_shows_the_policy_one_frame(tiny_checkpoint):
    scenario = configure_cell(load_scenario(), "blind_image", str(tiny_checkpoint))
    built = build_diagram(scenario, seed=0)
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    policy, station = built.systems["policy"], built.systems["station"]
    seen, live = [], []
    for k in range(1, 7):  # every policy step of the first 0.6 s
        simulator.AdvanceTo(0.1 * k)
        image = policy.GetInputPort("endoscope_image").Eval(policy.GetMyContextFromRoot(context))
        seen.append(image)
        live.append(station.GetOutputPort("endoscope_image").Eval(station.GetMyContextFromRoot(context)))
    first = seen[0]
    for image in seen:
        np.testing.assert_array_equal(image.rgb, first.rgb)  # the same pixels at every step
    # ... on the live stream's stamps (the policy's frame-picking rule still sees new frames arrive) ...
    assert [i.capture_time_s for i in seen] == [i.capture_time_s for i in live]
    assert np.all(np.diff([i.capture_time_s for i in seen]) > 0)
    # ... while the endoscope itself saw the instruments move.
    assert any(not np.array_equal(i.rgb, first.rgb) for i in live)


def test_mean_demonstration_is_the_mean_of_the_pairs(tmp_path):
    write_corpus(tmp_path / "pairs", num_episodes=3, num_frames=40)
    bins = 4
    table = mean_demonstration(tmp_path / "pairs", bins=bins)
    assert table.chunks.shape == (len(PHASES), bins, CHUNK_LENGTH, len(ACTION_NAMES))
    # By hand: every sample of phase 1 whose fraction falls in the second bin, averaged.
    picked = []
    for path in episode_paths(tmp_path / "pairs"):
        with np.load(path) as data:
            keep = (data["phase"] == 1) & (np.floor(data["phase_fraction"] * bins).clip(0, bins - 1) == 1)
            picked.append(np.asarray(data["actions"], float)[keep])
    picked = np.concatenate(picked)
    assert len(picked) == table.counts[1, 1] > 0
    np.testing.assert_allclose(table.chunk(1, 0.3), picked.mean(axis=0), rtol=1e-12, atol=1e-12)
    # Written and read back: the same table.
    path = write_mean_demonstration(tmp_path / "pairs", tmp_path / "mean.npz", bins=bins)
    np.testing.assert_array_equal(MeanDemonstrationTable.load(path).chunks, table.chunks)


def _marked_table(path, bins=10):
    """A table whose every (phase, bin) chunk is told apart by its jaw channels; tip deltas zero (the arms
    stay where they are, so the short episode below stays clear of the trocar bound)."""
    chunks = np.zeros((len(PHASES), bins, CHUNK_LENGTH, len(ACTION_NAMES)))
    for p in range(len(PHASES)):
        for b in range(bins):
            for name in ("left.jaw", "right.jaw"):
                chunks[p, b, :, ACTION_NAMES.index(name)] = 0.5 + 0.01 * (bins * p + b) + 0.001 * np.arange(CHUNK_LENGTH)
    MeanDemonstrationTable(chunks, np.ones((len(PHASES), bins), int)).save(path)
    return MeanDemonstrationTable.load(path)


def test_open_loop_replay_publishes_the_mean_chunks_on_the_oracle_clock(tiny_checkpoint, tmp_path):
    table = _marked_table(tmp_path / "mean.npz")
    scenario = configure_cell(load_scenario(), "open_loop_replay", str(tiny_checkpoint), str(tmp_path / "mean.npz"))
    built = build_diagram(scenario, seed=0)
    assert "stage_monitor" in built.systems and type(built.systems["policy"]).__name__ == "MeanDemonstrationReplay"
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    replay, executor = built.systems["policy"], built.systems["chunk_executor"]
    replay_context = replay.GetMyContextFromRoot(context)
    fractions = []
    for k in range(1, 6):
        t = 0.1 * k
        simulator.AdvanceTo(t)  # the step at t has not run yet: the phase it will read
        phase = replay.GetInputPort("phase").Eval(replay_context).copy()
        simulator.AdvanceTo(t + 0.02)
        chunk = replay.GetOutputPort("action_chunk").Eval(replay_context)
        assert chunk.valid and chunk.anchor_time_s == pytest.approx(t)
        np.testing.assert_array_equal(chunk.actions, table.chunk(phase[0], phase[1]))
        fractions.append(phase[1])
    assert np.all(np.diff(fractions) > 0)  # the oracle clock ran: the fraction of the phase grew
    # The executor runs the replay's chunks: its commanded jaw is the table's, step j0 of a chunk.
    jaw = executor.GetOutputPort("left_jaw_command").Eval(executor.GetMyContextFromRoot(context))[0]
    marks = table.chunks[..., ACTION_NAMES.index("left.jaw")]
    assert np.min(np.abs(marks - jaw)) < 1e-12


def test_cells_refuse_what_they_cannot_run(tiny_checkpoint):
    with pytest.raises(EvaluationError, match="--replay-pairs"):
        configure_cell(load_scenario(), "open_loop_replay", str(tiny_checkpoint))
    with pytest.raises(EvaluationError, match="--policy"):
        configure_cell(load_scenario(), "blind_image", "")
    with pytest.raises(EvaluationError, match="--cell"):
        configure_cell(load_scenario(), "deaf", str(tiny_checkpoint))
    lf = configure_cell(load_scenario(), "latency_faithful", str(tiny_checkpoint))
    assert lf.station.latency_faithful.enabled and not lf.control.baseline


def test_selection_writes_the_four_cells_on_the_same_seeds(tiny_checkpoint, tmp_path):
    from lapdrake.evaluation.selection import RESULT_NAME, run_selection

    write_corpus(tmp_path / "pairs", num_episodes=2, num_frames=24)
    run = run_selection(load_scenario(), str(tiny_checkpoint), str(tmp_path / "pairs"), tmp_path / "sel",
                        episodes=2, first_seed=3, duration_s=0.3, progress=False)
    result = json.loads((tmp_path / "sel" / RESULT_NAME).read_text())
    assert list(result["cells"]) == ["instant", "latency_faithful", "blind_image", "open_loop_replay"]
    for cell in result["cells"].values():
        assert [e["seed"] for e in cell["episodes"]] == [3, 4]  # the same seeds in every cell
        assert cell["n"] == 2 and set(cell["counts"]) >= {"full_approach", "trocar_violation", "cut"}
    fingerprints = {c["fingerprint"] for c in result["cells"].values()}
    assert len(fingerprints) == 4  # four configurations, not one run four times
    for blind in ("blind_image", "open_loop_replay"):
        for against in ("vs_instant", "vs_latency_faithful"):
            assert 0.0 <= result["fisher_full_approach"][blind][against]["p"] <= 1.0
    assert result["checkpoint"]["steps"] == 1 and result["protocol"]["replay_pairs"]
    assert result["protocol"]["scenario"] == "the scenario"  # run_selection's default scenario_name
    assert result["protocol"]["randomization"]["appendix_yaw_rad"] == load_scenario().station.randomization.appendix_yaw_rad
    # What benchmarks/ship_policy.py reads: the card of this very selection.
    from lapdrake.evaluation.ship import CELL_NAMES, ship_policy
    card = ship_policy(tiny_checkpoint, tmp_path / "sel" / RESULT_NAME, tmp_path / "shipped").card
    assert list(card["selection"]["cells"]) == list(CELL_NAMES)
    assert card["selection"]["cells"]["instant"]["full_approach"]["n"] == 2
    assert card["scene"]["scenario"] == "the scenario"
    # Resumed: nothing runs again.
    again = run_selection(load_scenario(), str(tiny_checkpoint), str(tmp_path / "pairs"), tmp_path / "sel",
                          episodes=2, first_seed=3, duration_s=0.3, progress=False)
    assert again.result["cells"]["instant"]["episodes"] == result["cells"]["instant"]["episodes"]


def test_a_blind_row_against_a_cell_with_no_finished_episode_is_no_verdict_not_an_error():
    # Every task of a cell can fail (a worker with other sources refuses its tasks): the selection must
    # still be written, the comparison saying it has nothing to compare.
    from lapdrake.evaluation.selection import fisher_rows, format_selection
    done = {"n": 16, "counts": {"full_approach": 4}, "max_rcm_error_mm": {"left": 0.3, "right": 0.2}}
    empty = {"n": 0, "counts": {"full_approach": 0}, "max_rcm_error_mm": {"left": 0.0, "right": 0.0}}
    rows = fisher_rows({"instant": done, "latency_faithful": done, "blind_image": empty, "open_loop_replay": done})
    r = rows["blind_image"]["vs_latency_faithful"]
    assert r["blind"] == "0/0" and np.isnan(r["p"]) and r["blind_below_at_0.05"] is False
    assert rows["open_loop_replay"]["vs_instant"]["p"] == 1.0
    assert any("nan" in line for line in format_selection({"cells": {}, "fisher_full_approach": rows}))
