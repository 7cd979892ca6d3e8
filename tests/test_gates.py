"""Event-level acceptance gates: an oracle passes, each kind of failure fails its own gate."""

import json

import numpy as np
import pytest
import torch

from lapdrake.cli import main
from lapdrake.evaluation.executed_stream import executed_stream
from lapdrake.learning.config import DataConfig
from lapdrake.learning.dataset import WindowDataset, episode_paths, load_episodes
from lapdrake.learning.gates import GateParams, closing_events, evaluate_gates, match_events
from lapdrake.learning.synthetic import tiny_config, write_corpus
from lapdrake.learning.train import train_policy

torch.set_num_threads(1)
DATA = DataConfig(image_height=48, image_width=80)


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("gates_corpus")
    write_corpus(root, num_episodes=3, num_frames=60, height=48, width=80)
    return root


@pytest.fixture(scope="module")
def held_out(corpus):
    episodes = load_episodes(episode_paths(corpus)[-2:], DATA)
    return episodes, WindowDataset(episodes, DATA)


def gates_of(held_out, predict, execute=executed_stream):
    report = evaluate_gates(*held_out, predict, GateParams(anchor_period_s=0.1), execute=execute)
    return report, {g.name: g for g in report.gates}


def test_closing_events_need_an_open_jaw_first():
    t = np.arange(8) * 0.1
    assert closing_events(t, np.array([0.0, 0.0, 0.9, 0.9, 0.1, 0.1, 0.9, 0.05]), 0.3, 0.5) == \
        pytest.approx([0.4, 0.7])
    assert match_events([1.0, 2.0], [2.05, 5.0], window_s=0.8) == [(2.0, 2.05)]


def test_oracle_policy_passes_every_gate(held_out):
    report, gates = gates_of(held_out, lambda batch: batch["actions"])
    assert report.passed, report.table()
    assert gates["jaw closing events detected"].value == 1.0
    # The raw channel is the demonstration's; executed, the commitment (n_exec periods from j0) moves a
    # few anchors at each end of a pedal press.
    for name in ("energy false-fire", "energy missed-fire"):
        assert "(raw step 0: 0.000)" in gates[name].detail
    assert gates["energy false-fire"].value <= 0.05 and gates["energy missed-fire"].value <= 0.3
    assert gates["closed-loop gain left"].value == pytest.approx(1.0)
    assert "ACCEPTED" in report.table()


def test_policy_that_does_not_move_fails_the_gain_gate(held_out):
    def frozen(batch):
        actions = batch["actions"].copy()
        actions[:, :, [0, 1, 2, 5, 6, 7]] = 0.0
        return actions

    report, gates = gates_of(held_out, frozen)
    assert not report.passed
    assert not gates["closed-loop gain left"].passed and gates["closed-loop gain left"].value == 0.0
    assert gates["jaw closing events detected"].passed and gates["energy false-fire"].passed


def test_early_jaw_fails_timing_but_is_detected(held_out):
    def early(batch):
        actions = batch["actions"].copy()
        actions[:, :, [4, 9]] = np.concatenate([actions[:, 3:, [4, 9]], actions[:, -1:, [4, 9]].repeat(3, 1)], 1)
        return actions  # jaw 0.3 s (three anchors) ahead of the surgeon

    report, gates = gates_of(held_out, early)
    assert gates["jaw closing events detected"].passed
    timing = gates["jaw timing |error| (ms)"]
    assert not timing.passed and timing.status == "fail"
    assert timing.value == pytest.approx(300.0, abs=1e-3) and timing.raw_value == pytest.approx(300.0, abs=1e-3)


def test_missing_jaw_closure_and_stuck_energy_fail(held_out):
    def bad(batch):
        actions = batch["actions"].copy()
        actions[:, :, 4] = 0.9  # left jaw never closes
        actions[:, :, 9] = 0.0  # cutting jaw always closed ...
        actions[:, :, 10] = 1.0  # ... and energy always on
        return actions

    report, gates = gates_of(held_out, bad)
    assert not gates["jaw closing events detected"].passed
    assert not gates["energy false-fire"].passed and gates["energy missed-fire"].passed


def test_energy_gates_read_what_the_executor_executes(held_out):
    rng = np.random.default_rng(0)

    def flickering_step_0(batch):  # step 0 of the energy channel is a coin flip; the rest is the surgeon's
        actions = batch["actions"].copy()
        actions[:, 0, 10] = rng.integers(0, 2, len(actions))
        return actions

    _, gates = gates_of(held_out, flickering_step_0)
    raw_missed = float(gates["energy missed-fire"].detail.split("raw step 0: ")[1][:5])
    assert raw_missed > 0.3 and gates["energy missed-fire"].passed  # committed steps 1-3 are executed
    assert gates["energy false-fire"].passed
    _, raw = gates_of(held_out, flickering_step_0, execute=None)  # gating the raw channel instead
    assert raw["energy missed-fire"].value > 0.3 and not raw["energy missed-fire"].passed

    def energy_with_the_cutting_jaw_open(batch):
        actions = batch["actions"].copy()
        actions[:, :, 9] = 0.9  # cutting jaw open throughout
        actions[:, :, 10] = 1.0  # and energy asked for throughout
        return actions

    _, gates = gates_of(held_out, energy_with_the_cutting_jaw_open)
    assert gates["energy false-fire"].value == 0.0  # never executed with the jaw open ...
    assert "(raw step 0: 1.000)" in gates["energy false-fire"].detail  # ... though always asked for
    assert not gates["energy missed-fire"].passed


def test_cli_prints_table_writes_json_and_fails_an_untrained_policy(corpus, tmp_path, capsys):
    ckpt = tmp_path / "ckpt.pt"
    config = tiny_config()
    train_policy(corpus, config, ckpt, steps=1, progress=False, log=lambda *_: None)
    out = tmp_path / "gates.json"
    code = main(["gates", "--ckpt", str(ckpt), "--data", str(corpus), "--json", str(out)])
    printed = capsys.readouterr().out
    assert code == 1 and "REJECTED" in printed and "closed-loop gain right" in printed
    report = json.loads(out.read_text())
    assert report["passed"] is False and report["episodes"] == ["episode_0002"]
    assert {g["name"] for g in report["gates"]} >= {"energy false-fire", "energy missed-fire"}


def test_a_gate_cleared_by_less_than_its_resolution_is_at_the_limit_not_passed():
    from lapdrake.learning.gates import AT_LIMIT, FAIL, PASS, gate_status
    # The jaw timing once "passed" at 0.10000014 s against 0.1 s: at 100 ms resolution it is at the limit.
    assert gate_status(100.00014, 100.0, 100.0) == AT_LIMIT
    assert gate_status(100.0, 100.0, 100.0) == AT_LIMIT
    assert gate_status(0.0, 100.0, 100.0) == PASS
    assert gate_status(200.0, 100.0, 100.0) == FAIL
    assert gate_status(0.05, 0.05, 0.01) == AT_LIMIT and gate_status(0.04, 0.05, 0.01) == PASS  # rates
    assert gate_status(0.79, 0.8, 0.0, upper=False) == FAIL and gate_status(0.8, 0.8, 0.0, upper=False) == PASS


def test_jaw_one_step_late_is_at_the_limit_and_not_accepted(held_out):
    def late(batch):
        actions = batch["actions"].copy()
        actions[:, 1:, [4, 9]] = actions[:, :-1, [4, 9]].copy()
        return actions  # every chunk's jaw one 100 ms step behind the surgeon

    report, gates = gates_of(held_out, late)
    timing = gates["jaw timing |error| (ms)"]
    assert timing.value == pytest.approx(100.0, abs=1e-3) and timing.status == "at the limit"
    assert not timing.passed and not report.passed and report.verdict == "AT LIMIT"
    assert "at the limit (not passed): jaw timing |error| (ms)" in report.table()


def test_jaw_gates_read_the_executed_stream_with_the_raw_reading_beside(held_out):
    def wrong_step_0(batch):  # step 0 of both jaws is held open; the committed steps are the surgeon's
        actions = batch["actions"].copy()
        actions[:, 0, [4, 9]] = 1.0
        return actions

    report, gates = gates_of(held_out, wrong_step_0)
    detected, timing = gates["jaw closing events detected"], gates["jaw timing |error| (ms)"]
    assert detected.passed and detected.value == 1.0 and detected.raw_value < 1.0
    assert timing.passed and timing.value == pytest.approx(0.0, abs=1e-3)
    assert "raw step 0" in detected.detail and detected.reading == "executed"
    record = report.to_dict()["gates"]
    assert {"value", "raw_value", "status", "unit", "resolution", "reading"} <= set(record[0])
    assert next(g for g in record if g["name"] == "jaw timing |error| (ms)")["unit"] == "ms"
    _, raw = gates_of(held_out, wrong_step_0, execute=None)
    assert not raw["jaw closing events detected"].passed and raw["jaw closing events detected"].reading == "raw step 0"
