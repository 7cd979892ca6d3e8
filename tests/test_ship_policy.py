"""Shipping the selected policy (benchmarks/ship_policy.py, lapdrake.evaluation.ship) and `--policy selected`."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest
import torch

from lapdrake import cli, resources
from lapdrake.contract import ACTION_NAMES
from lapdrake.evaluation import selection as sel
from lapdrake.evaluation import ship
from lapdrake.learning.policy import load_checkpoint, load_policy

ROOT = Path(__file__).resolve().parent.parent


def _ship_script():
    spec = importlib.util.spec_from_file_location("ship_policy", ROOT / "benchmarks" / "ship_policy.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def _episode(seed: int, full: bool, cut: bool, violation: bool = False, rcm_mm: float = 0.4) -> dict:
    """An episode record as `lapdrake simulate` writes it (the fields the protocol's statistics read)."""
    stages = {"grasp": True, "lift": full, "at_site": full, "jaw_on_tissue": full, "cut": cut}
    return {"seed": seed, "stages": stages, "stage_times_s": {k: (1.0 if v else None) for k, v in stages.items()},
            "trocar_violation": violation, "max_rcm_error_mm": {"left": rcm_mm, "right": rcm_mm / 2},
            "energy": {"granted_s": 1.0, "granted_with_jaw_open_s": 0.0, "denials": {}},
            "governor": {"left": {"mode": "OK"}, "right": {"mode": "OK"}}, "ended_by": "duration"}


def write_selection(path: Path, checkpoint: Path) -> dict:
    """A selection_deployed.json in the real format, built by lapdrake.evaluation.selection's own
    functions from synthetic episodes: the policy 14/16 instant and 13/16 latency-faithful, blind 2/16
    and 0/16."""
    from lapdrake.scenario import load_scenario

    full = {"instant": 14, "latency_faithful": 13, "blind_image": 2, "open_loop_replay": 0}
    cuts = {"instant": 13, "latency_faithful": 12, "blind_image": 1, "open_loop_replay": 0}
    cells = {}
    for name in ship.CELL_NAMES:
        episodes = [_episode(s, s < full[name], s < cuts[name], violation=(name == "blind_image" and s == 15),
                             rcm_mm=0.3 + 0.01 * s) for s in range(16)]
        cells[name] = sel.cell_record({"episodes": episodes,
                                       "protocol": {"fingerprint": name, "seeds_missing": []}})
    result = {"note": "synthetic selection for the ship_policy test",
              "checkpoint": sel.checkpoint_facts(str(checkpoint)),
              "protocol": {"episodes": 16, "first_seed": 0, "duration_s": 15.0, "scenario": "diagrams/sim.yaml",
                           "randomization": sel._randomization(load_scenario())},
              "cells": cells, "fisher_full_approach": sel.fisher_rows(cells)}
    path.write_text(json.dumps(result))
    return result


@pytest.fixture(scope="module")
def shipped(tiny_checkpoint, tmp_path_factory):
    root = tmp_path_factory.mktemp("ship")
    write_selection(root / "selection_deployed.json", tiny_checkpoint)
    gates = {"passed": True, "verdict": "ACCEPTED", "episodes": ["a"], "anchors": 10,
             "gates": [{"name": "jaw timing |error|", "value": 40.0, "raw_value": 45.0, "unit": "ms",
                        "threshold": "<= 100 ms", "status": "pass", "detail": ""}]}
    (root / "gates.json").write_text(json.dumps(gates))
    status = _ship_script()([str(tiny_checkpoint), "--selection", str(root / "selection_deployed.json"),
                             "--gates", str(root / "gates.json"), "--out", str(root / "policy_selected")])
    return root, status


def test_ship_writes_a_smaller_fp16_checkpoint_that_loads(shipped, tiny_checkpoint):
    root, status = shipped
    assert status == 0
    path = root / "policy_selected" / ship.POLICY_FILE
    assert path.stat().st_size < tiny_checkpoint.stat().st_size
    original, half = load_checkpoint(tiny_checkpoint), load_checkpoint(path)
    policy = load_policy(path)
    parameters = {name for name, _ in policy.named_parameters()}
    for name, tensor in half["ema"].items():
        if name in parameters:
            assert tensor.dtype == torch.float16, name
        else:  # buffers (the normaliser among them) exactly as trained
            assert torch.equal(tensor, original["ema"][name]), name
    assert any(name.startswith("normalizer.") for name in half["ema"])
    for key in ("config_yaml", "step", "history", "data_report", "phase_durations_s", "train_wall_s"):
        assert half[key] == original[key], key
    assert "model" not in half and "optimizer" not in half


def test_fp16_actions_within_the_reported_tolerance(shipped):
    root, _ = shipped
    card = json.loads((root / "policy_selected" / ship.CARD_JSON).read_text())
    check = card["fp16_check"]
    assert check["tolerance"] == ship.DEFAULT_TOLERANCE
    assert 0.0 <= check["max_normalised"] <= check["tolerance"]
    assert "windows" in check["windows"] and list(check["max_per_channel"]) == list(ACTION_NAMES)
    assert f"{check['max_normalised']:.2e}" in (root / "policy_selected" / ship.CARD_MD).read_text()


def test_card_lists_the_four_cells_with_wilson_and_fisher(shipped):
    from lapdrake.evaluation import stats

    root, _ = shipped
    card = json.loads((root / "policy_selected" / ship.CARD_JSON).read_text())
    cells = card["selection"]["cells"]
    assert list(cells) == list(ship.CELL_NAMES)
    assert cells["latency_faithful"]["full_approach"]["k"] == 13
    assert cells["latency_faithful"]["full_approach"]["wilson95"] == pytest.approx(stats.wilson_interval(13, 16))
    assert cells["blind_image"]["trocar_violation"]["k"] == 1
    assert cells["instant"]["peak_rcm_mm"]["max"] == pytest.approx(0.45)
    fisher = card["selection"]["fisher_full_approach"]["open_loop_replay"]["vs_latency_faithful"]
    assert fisher["p"] == pytest.approx(stats.fisher_p(0, 16, 13, 16)) and fisher["blind_below_at_0.05"]
    assert card["gates"]["verdict"] == "ACCEPTED"
    met = {t["target"]: t["met"] for t in card["targets"]}
    assert met["latency_faithful full approach ≥ 13/16"] and met["instant full approach ≥ 14/16"]
    assert met["latency_faithful peak RCM ≤ 0.8 mm, both arms, every episode"]
    assert met["gates ACCEPTED"] and all(met.values())
    assert card["training"]["steps"] == 1 and card["training"]["wall_s"] > 0
    assert card["corpus"]["episodes"] == 2
    assert card["scene"]["scenario"] == "diagrams/sim.yaml"
    assert card["scene"]["randomization"]["appendix_yaw_rad"] == pytest.approx(0.12)
    readme = (root / "policy_selected" / ship.CARD_MD).read_text()
    for name in ship.CELL_NAMES:
        assert f"| {name} |" in readme
    assert "13/16 [" in readme and "ACCEPTED" in readme and "appendix_yaw_rad" in readme
    assert "## Against issue 21's targets" in readme and "**no**" not in readme


def test_card_says_which_targets_are_missed(tiny_checkpoint, tmp_path):
    selection = write_selection(tmp_path / "sel.json", tiny_checkpoint)
    lf = selection["cells"]["latency_faithful"]
    lf["counts"]["full_approach"], lf["max_rcm_error_mm"]["left"] = 12, 1.2
    (tmp_path / "sel.json").write_text(json.dumps(selection))
    card = ship.ship_policy(tiny_checkpoint, tmp_path / "sel.json", tmp_path / "out").card
    missed = [t["target"] for t in card["targets"] if not t["met"]]
    assert missed == ["latency_faithful full approach ≥ 13/16",
                      "latency_faithful peak RCM ≤ 0.8 mm, both arms, every episode"]
    assert "| latency_faithful full approach ≥ 13/16 | 12/16 | **no** |" in (tmp_path / "out" / ship.CARD_MD).read_text()


def test_policy_selected_resolves_to_the_shipped_checkpoint(shipped, monkeypatch, tmp_path):
    root, _ = shipped
    monkeypatch.setenv(resources.SELECTED_POLICY_ENV, str(root / "policy_selected"))
    assert resources.selected_policy() == root / "policy_selected" / ship.POLICY_FILE
    # Through a subcommand's own argument: gates reads the checkpoint it resolves to (exit 1: a
    # 1-step policy is REJECTED, but it ran on the shipped file).
    from lapdrake.learning.synthetic import write_corpus
    write_corpus(tmp_path / "data", num_episodes=2, num_frames=24)
    status = cli.main(["gates", "--ckpt", "selected", "--data", str(tmp_path / "data"),
                       "--json", str(tmp_path / "gates.json")])
    assert status in (0, 1)
    assert json.loads((tmp_path / "gates.json").read_text())["anchors"] > 0


def test_policy_selected_without_one_exits_2_naming_the_commands(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv(resources.SELECTED_POLICY_ENV, str(tmp_path / "none_here"))
    for argv in (["simulate", "--policy", "selected", "--duration", "0.1"],
                 ["evaluate", "--policy", "selected", "--out", str(tmp_path / "ev")],
                 ["hardware", "--policy", "selected", "--dry-run"]):
        assert cli.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1
        assert "no selected policy ships" in err and "benchmarks/e2e_policy.sh" in err
        assert "benchmarks/ship_policy.py" in err
    assert not (tmp_path / "ev").exists()


@pytest.mark.parametrize("flag, value, message", [
    ("--max-mb", "0.001", "exceeds the 0.001 MB"),          # the size bound
    ("--tolerance", "1e-9", "beyond the tolerance 1e-09"),  # the fp16 actions' bound
])
def test_ship_refuses_what_exceeds_its_bounds_and_leaves_nothing(tiny_checkpoint, tmp_path, capsys, flag, value,
                                                                  message):
    write_selection(tmp_path / "sel.json", tiny_checkpoint)
    out = tmp_path / "policy_selected"
    assert _ship_script()([str(tiny_checkpoint), "--selection", str(tmp_path / "sel.json"), "--out", str(out),
                           flag, value]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err
    assert not out.exists() and not list(tmp_path.glob(".policy_selected*"))
    assert ship.MAX_SHIPPED_MB == 50.0  # the bound on a shipped checkpoint


def test_ship_refuses_a_selection_of_another_checkpoint(tiny_checkpoint, tmp_path, capsys):
    selection = write_selection(tmp_path / "sel.json", tiny_checkpoint)
    selection["checkpoint"]["sha256"] = "0" * 16
    (tmp_path / "sel.json").write_text(json.dumps(selection))
    assert _ship_script()([str(tiny_checkpoint), "--selection", str(tmp_path / "sel.json"),
                           "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "sel.json" in err and "checkpoint.sha256" in err
    del selection["cells"]["blind_image"]
    selection["checkpoint"] = sel.checkpoint_facts(str(tiny_checkpoint))
    (tmp_path / "sel.json").write_text(json.dumps(selection))
    assert _ship_script()([str(tiny_checkpoint), "--selection", str(tmp_path / "sel.json"),
                           "--out", str(tmp_path / "out")]) == 2
    assert "cells.blind_image missing" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_shipped_checkpoint_does_not_resume_training(shipped, tmp_path):
    from lapdrake.learning.synthetic import write_corpus
    from lapdrake.learning.train import train_policy

    root, _ = shipped
    write_corpus(tmp_path / "data", num_episodes=2, num_frames=24)
    copy = tmp_path / "ckpt.pt"
    copy.write_bytes((root / "policy_selected" / ship.POLICY_FILE).read_bytes())
    with pytest.raises(ValueError, match="shipped checkpoint"):
        train_policy(tmp_path / "data", None, copy, steps=2, resume=True, progress=False, log=lambda *_: None)
