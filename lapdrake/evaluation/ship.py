"""Shipping the selected policy: an fp16 checkpoint and its card, checked before they are kept.

`ship_policy` (benchmarks/ship_policy.py) takes a trained checkpoint and the `selection_deployed.json`
that `lapdrake evaluate --selection` wrote for *that* checkpoint (its sha256 must match), and writes a
folder, by default `models/policy_selected/`, that `--policy selected` runs (lapdrake.resources):

    policy.pt   the checkpoint with its EMA weights in float16
    card.json   what the card says, machine-readable
    README.md   the card: corpus and scene, training, the four cells' figures, gates, the fp16 check

What is kept and what changes. The EMA *parameters* are stored as float16 (`load_policy` copies them
into the float32 modules it builds, so nothing downstream changes). Every buffer (the normaliser,
normalisation statistics, counters) and every non-weight entry (config YAML, step, history, data
report, phase clock, training time) is kept exactly. The raw weights (`model`) and the optimiser
state are dropped: a shipped policy runs its EMA weights and is not resumed (lapdrake train refuses it).
With the CPU default config that is 4.8 M parameters: 9.6 MB instead of the training file's ~77 MB.

Checked before the folder is put in place (it is written whole or not at all):

- the file is at most `max_mb` (50 MB, the size a wheel should carry) — else ShipRefused;
- the fp16 file loads with `load_policy`, and on `windows` observation windows of the checkpoint's
  own held-out episodes its actions, DDIM-sampled from the same seed, differ from the float32
  checkpoint's by at most `tolerance` in normalised action units — else ShipRefused. The max
  differences (normalised and per action channel in its own units) go into the card.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pathlib
import typing

import numpy as np

from lapdrake import resources
from lapdrake.json_values import finite_json

MAX_SHIPPED_MB = 50.0
# The largest difference the fp16 actions may have, in normalised action units: min/max normalisation
# maps each channel's range onto [-1, 1], so 0.02 is 1 % of every channel's range, and about half the
# validation MAE (mean, not max) of the best checkpoint so far (0.036: 14000 steps, 200 demonstrations).
# Measured on 32 windows x 5 DDIM seeds: max 0.0039-0.0047 (mean 1.6e-4) for the CPU default config,
# max 0.0057-0.0070 (mean 2e-4) for the tests' tiny config, both one training step in. Likely where
# the max comes from: DDIM's first x0 estimate divides the predicted noise by sqrt(alpha_bar) of the
# last training step, magnifying any change in it before clip_sample bounds it.
DEFAULT_TOLERANCE = 0.02
DEFAULT_WINDOWS = 8
CELL_NAMES = ("instant", "latency_faithful", "blind_image", "open_loop_replay")
POLICY_FILE, CARD_JSON, CARD_MD = resources.SELECTED_POLICY_FILE, "card.json", "README.md"
DROPPED = ("model", "optimizer")


class ShipError(ValueError):
    """An input that cannot be shipped: one line naming the file and key (exit 2)."""


class ShipRefused(ShipError):
    """What was written failed its check (too large, or fp16 actions off): nothing is kept (exit 2)."""


@dataclasses.dataclass
class ShipResult:
    out_dir: pathlib.Path
    checkpoint: pathlib.Path
    card: dict


# -- inputs ------------------------------------------------------------------------------------------

def _read_json(path, what: str) -> dict:
    from lapdrake.corpus import checks
    from lapdrake.corpus.episode import CorpusError

    path = pathlib.Path(path)
    try:  # the readers' bounded JSON: a regular file, its size and nesting capped, named when it fails
        data = checks.read_json(path, f"{path} ({what})")
    except CorpusError as e:
        raise ShipError(str(e)) from None
    if not isinstance(data, dict):
        raise ShipError(f"{path}: not a {what} (a JSON object expected)")
    return data


def read_selection(path, checkpoint_sha16: str) -> dict:
    """selection_deployed.json (lapdrake.evaluation.selection), checked: the four cells with n, counts,
    peak RCM and episodes, and the checkpoint it evaluated is the one being shipped."""
    selection = _read_json(path, "selection_deployed.json")
    facts = selection.get("checkpoint")
    evaluated = facts.get("sha256") if isinstance(facts, dict) else None
    if evaluated is None:
        raise ShipError(f"{path}: no checkpoint.sha256 (not written by lapdrake evaluate --selection)")
    if evaluated != checkpoint_sha16:
        raise ShipError(f"{path}: checkpoint.sha256 {evaluated} is another checkpoint's (this one's is "
                        f"{checkpoint_sha16}): ship the checkpoint the selection evaluated")
    cells = selection.get("cells")
    if not isinstance(cells, dict):
        raise ShipError(f"{path}: no `cells`")
    for name in CELL_NAMES:
        cell = cells.get(name)
        if not isinstance(cell, dict):
            raise ShipError(f"{path}: cells.{name} missing (a selection has the cells {', '.join(CELL_NAMES)})")
        for key in ("n", "counts", "max_rcm_error_mm", "episodes"):
            if key not in cell:
                raise ShipError(f"{path}: cells.{name}.{key} missing")
        if not (isinstance(cell["n"], int) and cell["n"] > 0):
            raise ShipError(f"{path}: cells.{name}.n must be a positive integer, not {cell['n']!r}")
        rcm = cell["max_rcm_error_mm"]
        if not (isinstance(cell["counts"], dict) and isinstance(rcm, dict)
                and all(isinstance(v, (int, float)) for v in rcm.values())):
            raise ShipError(f"{path}: cells.{name}: counts must be an object and max_rcm_error_mm an object "
                            "of numbers (arm -> mm)")
        for key in ("full_approach", "cut", "trocar_violation"):
            if not isinstance(cell["counts"].get(key), int):
                raise ShipError(f"{path}: cells.{name}.counts.{key} missing or not an integer")
    return selection


def read_gates(path) -> dict:
    """A `lapdrake gates --json` report: its verdict and gates."""
    gates = _read_json(path, "gates report (lapdrake gates --json)")
    if "gates" not in gates or "passed" not in gates:
        raise ShipError(f"{path}: not a gates report (no `gates` or `passed`)")
    return gates


def observation_windows(checkpoint: dict, config, pairs: typing.Optional[str], count: int) -> tuple[dict, str]:
    """`count` evenly spaced observation windows (a batch, raw) from `pairs` or else the checkpoint's
    own validation (then training) episodes; and where they came from."""
    from lapdrake.learning.dataset import WindowDataset, episode_paths, load_episodes_reporting

    if pairs is not None:
        if not pathlib.Path(pairs).is_dir():
            raise ShipError(f"--pairs {pairs}: no such folder")
        sources = [("--pairs " + str(pairs), episode_paths(pairs))]
    else:
        data = checkpoint.get("data") or {}
        sources = [(f"the checkpoint's {key} episodes", [pathlib.Path(p) for p in data.get(key, [])])
                   for key in ("val", "train")]
    for origin, paths in sources:
        episodes, _ = load_episodes_reporting(paths, config.data)
        dataset = WindowDataset(episodes, config.data) if episodes else None
        if dataset is not None and len(dataset):
            items = np.unique(np.linspace(0, len(dataset) - 1, min(count, len(dataset))).round().astype(int))
            return dataset.batch(items), f"{len(items)} windows of {origin}"
    raise ShipError("no observation windows to check the fp16 actions on: the checkpoint's training pairs "
                    "are not readable here; give --pairs DIR (the pairs it was trained on)")


# -- the checkpoint ----------------------------------------------------------------------------------

def half_precision_checkpoint(checkpoint: dict, parameter_names: typing.Collection[str], source: dict) -> dict:
    """The checkpoint as it ships: EMA parameters float16, every buffer and non-weight entry as it was,
    `model` and `optimizer` dropped; `shipped` says so and names the source file."""
    import torch

    ema = {name: (t.to(torch.float16) if name in parameter_names and t.is_floating_point() else t)
           for name, t in checkpoint["ema"].items()}
    shipped = {key: value for key, value in checkpoint.items() if key not in DROPPED}
    shipped["ema"] = ema
    shipped["shipped"] = {"weights_dtype": "float16", "dropped": [k for k in DROPPED if k in checkpoint],
                          **source}
    return shipped


def _sha256(path) -> str:
    from lapdrake.evaluation.evaluate import _file_digest
    return _file_digest(path)


def action_difference(reference, shipped, batch: dict, seed: int) -> dict:
    """Both policies' raw chunks on `batch`, each DDIM-sampled from `seed`: the largest absolute
    difference in normalised units and per action channel in its own units."""
    import torch

    chunks = []
    for policy in (reference, shipped):
        generator = torch.Generator().manual_seed(int(seed))
        chunks.append(policy.predict_actions(batch["images"], batch["obs"], batch["phase"], batch["timing"],
                                             generator))
    norm = reference.normalizer
    difference_n = (norm.normalize("actions", chunks[0]) - norm.normalize("actions", chunks[1])).abs()
    difference = (chunks[0] - chunks[1]).abs()
    from lapdrake.contract import ACTION_NAMES

    return {"max_normalised": float(difference_n.max()),
            "mean_normalised": float(difference_n.mean()),
            "max_per_channel": dict(zip(ACTION_NAMES, difference.amax(dim=(0, 1)).reshape(-1).tolist()))}


# -- the card ----------------------------------------------------------------------------------------

def cell_figures(cell: dict) -> dict:
    """One cell's card row: full approach, cut and violations with Wilson 95 % (lapdrake's statistics,
    recomputed from the counts), the peak RCM error per arm."""
    from lapdrake.evaluation import stats

    n, counts = int(cell["n"]), cell["counts"]
    rows = {}
    for key in ("full_approach", "cut", "trocar_violation"):
        k = int(counts[key])
        rows[key] = {"k": k, "n": n, "wilson95": list(stats.wilson_interval(k, n))}
    rcm = {arm: float(v) for arm, v in cell["max_rcm_error_mm"].items()}
    return {**rows, "peak_rcm_mm": {**rcm, "max": max(rcm.values()) if rcm else float("nan")},
            "rcm_within_target": cell.get("rcm_within_target"),
            "governor_abort": counts.get("governor_abort"), "simulator_error": counts.get("simulator_error"),
            "energy_with_jaw_open_s": cell.get("energy_with_jaw_open_s")}


def corpus_record(checkpoint: dict) -> dict:
    report = checkpoint.get("data_report") or {}
    data = checkpoint.get("data") or {}
    paths = [str(p) for p in data.get("train", []) + data.get("val", [])]
    folder = os.path.commonpath(paths) if paths else None
    if folder and paths and folder in paths:  # one episode: its folder, not itself
        folder = str(pathlib.Path(folder).parent)
    return {"episodes": report.get("episodes"), "train": len(report.get("train", [])),
            "validation": len(report.get("validation", [])), "skipped": len(report.get("skipped", [])),
            "pairs_folder": folder}


def training_record(checkpoint: dict, config) -> dict:
    history = checkpoint.get("history") or {}
    val_mae, loss = history.get("val_mae") or [], history.get("loss") or []
    return {"steps": int(checkpoint.get("step", 0)), "configured_steps": int(config.train.steps),
            "wall_s": checkpoint.get("train_wall_s"), "device": checkpoint.get("train_device"),
            "val_mae_normalised": float(val_mae[-1]) if val_mae else None,
            "final_loss": float(loss[-1]) if loss else None, "encoder": config.encoder.kind,
            "phase_durations_s": checkpoint.get("phase_durations_s")}


# Issue 21's targets for the selected policy (16 seeded 15 s episodes): a fraction of the episodes, k/16.
TARGET_FRACTIONS = {("latency_faithful", "full_approach"): 13, ("latency_faithful", "cut"): 12,
                    ("instant", "full_approach"): 14, ("instant", "cut"): 12}


def targets(cells: dict, fisher: dict, gates: typing.Optional[dict]) -> list[dict]:
    """Each of issue 21's targets with the figure it is read on and whether it is met. `cells` as
    make_card's (cell_figures), `fisher` as selection.fisher_rows."""
    from lapdrake.evaluation.stats import RCM_TARGET_MM

    rows = []
    for (cell, key), k16 in TARGET_FRACTIONS.items():
        c = cells[cell][key]
        rows.append({"target": f"{cell} {key.replace('_', ' ')} ≥ {k16}/16", "figure": f"{c['k']}/{c['n']}",
                     "met": c["n"] > 0 and c["k"] / c["n"] >= k16 / 16})
    lf = cells["latency_faithful"]
    violations = lf["trocar_violation"]["k"]
    rows.append({"target": "latency_faithful 0 trocar violations", "figure": str(violations), "met": violations == 0})
    peak = lf["peak_rcm_mm"]["max"]
    rows.append({"target": f"latency_faithful peak RCM ≤ {RCM_TARGET_MM} mm, both arms, every episode",
                 "figure": f"{peak:.2f} mm", "met": math.isfinite(peak) and peak <= RCM_TARGET_MM})
    open_s = lf["energy_with_jaw_open_s"]
    rows.append({"target": "latency_faithful no energy with the cutting jaw open", "figure": f"{open_s} s",
                 "met": open_s == 0})
    aborts = lf["governor_abort"]
    rows.append({"target": "latency_faithful no governor abort", "figure": str(aborts), "met": aborts == 0})
    for blind, row in fisher.items():
        for against, r in row.items():
            rows.append({"target": f"{blind} below {against.removeprefix('vs_')} on full approach, Fisher p ≤ 0.05",
                         "figure": f"{r['blind']} vs {r['policy']}, p = {r['p']:.3g}", "met": r["blind_below_at_0.05"]})
    if gates is not None:
        verdict = gates.get("verdict", "ACCEPTED" if gates.get("passed") else "REJECTED")
        rows.append({"target": "gates ACCEPTED", "figure": verdict, "met": verdict == "ACCEPTED"})
    return rows


def make_card(checkpoint: dict, config, selection: dict, gates: typing.Optional[dict], scene: dict,
              files: dict, check: dict) -> dict:
    from lapdrake.evaluation.selection import fisher_rows

    cells = {name: cell_figures(selection["cells"][name]) for name in CELL_NAMES}
    fisher = fisher_rows({name: selection["cells"][name] for name in CELL_NAMES})
    protocol = selection.get("protocol") or {}
    return finite_json({
        "format": "lapdrake.policy_card/1",
        "files": files,
        "corpus": corpus_record(checkpoint),
        "scene": scene,
        "training": training_record(checkpoint, config),
        "selection": {"note": selection.get("note"), "episodes": protocol.get("episodes"),
                      "first_seed": protocol.get("first_seed"), "duration_s": protocol.get("duration_s"),
                      "cells": cells, "fisher_full_approach": fisher},
        "targets": targets(cells, fisher, gates),
        "gates": None if gates is None else {
            "verdict": gates.get("verdict", "ACCEPTED" if gates.get("passed") else "REJECTED"),
            "passed": bool(gates.get("passed")),
            "gates": [{k: g.get(k) for k in ("name", "value", "raw_value", "unit", "threshold", "status", "detail")}
                      for g in gates.get("gates", [])]},
        "fp16_check": check,
    })


def _interval(row: dict) -> str:
    lo, hi = row["wilson95"]
    return f"{row['k']}/{row['n']} [{100 * lo:.0f}–{100 * hi:.0f} %]"


def _number(value, fmt: str = "{:.3g}", none: str = "not recorded") -> str:
    return none if value is None else fmt.format(value)


def card_markdown(card: dict) -> str:
    """The card as README.md."""
    files, corpus, scene, training = card["files"], card["corpus"], card["scene"], card["training"]
    selection, check = card["selection"], card["fp16_check"]
    wall = training["wall_s"]
    lines = [
        "# The selected lapdrake policy",
        "",
        f"`{files['checkpoint']}` ({files['size_mb']:.1f} MB, EMA weights in float16; sha256 "
        f"`{files['sha256'][:16]}`), shipped from `{files['source']}` ({files['source_size_mb']:.1f} MB, sha256 "
        f"`{files['source_sha256'][:16]}`) by benchmarks/ship_policy.py. Run it with "
        "`lapdrake simulate --policy selected` or `lapdrake evaluate --policy selected`.",
        "",
        "## Corpus and scene",
        "",
        f"- {_number(corpus['episodes'], '{}')} demonstrations ({corpus['train']} training, {corpus['validation']} "
        f"validation, {corpus['skipped']} skipped), pairs in `{corpus['pairs_folder']}`",
        f"- scene: `{scene['scenario']}`" + (f" ({scene['origin']})" if scene.get("origin") else ""),
    ]
    for key, value in (scene.get("randomization") or {}).items():
        lines.append(f"  - `station.randomization.{key}`: {value}")
    lines += [
        "",
        "## Training",
        "",
        f"- training steps: {training['steps']} (config: {training['configured_steps']}), encoder "
        f"`{training['encoder']}`",
        "- training time: " + ("not recorded (trained before lapdrake kept it)" if wall is None
                               else f"{wall:.1f} s ({wall / 3600:.2f} h) on {training['device']}"),
        f"- validation MAE (normalised actions): {_number(training['val_mae_normalised'], '{:.4f}')}",
        f"- phase clock (s): {training['phase_durations_s']}",
        "",
        f"## The four cells ({selection['episodes']} seeds from {selection['first_seed']}, "
        f"{_number(selection['duration_s'], '{:g}')} s episodes, Wilson 95 %)",
        "",
        "| cell | full approach | cut | trocar violations | peak RCM left / right (mm) |",
        "|---|---|---|---|---|",
    ]
    for name, c in selection["cells"].items():
        rcm = c["peak_rcm_mm"]
        lines.append(f"| {name} | {_interval(c['full_approach'])} | {_interval(c['cut'])} | "
                     f"{_interval(c['trocar_violation'])} | {_number(rcm.get('left'), '{:.2f}')} / "
                     f"{_number(rcm.get('right'), '{:.2f}')} |")
    lines += ["", "Blind rows against the policy on full approach (Fisher exact, two-sided):", ""]
    for blind, row in selection["fisher_full_approach"].items():
        for against, r in row.items():
            verdict = "below at p ≤ 0.05" if r["blind_below_at_0.05"] else "NOT below at p ≤ 0.05"
            lines.append(f"- {blind} {r['blind']} {against.replace('_', ' ')} {r['policy']}: "
                         f"p = {r['p']:.3g}, {verdict}")
    if selection.get("note"):
        lines += ["", f"Selection: {selection['note']}"]
    lines += ["", "## Against issue 21's targets", "", "| target | figure | met |", "|---|---|---|"]
    lines += [f"| {t['target']} | {t['figure']} | {'yes' if t['met'] else '**no**'} |" for t in card["targets"]]
    gates = card["gates"]
    lines += ["", "## Gates", ""]
    if gates is None:
        lines.append("No gates report was given (benchmarks/ship_policy.py --gates GATES.json).")
    else:
        lines.append(f"**{gates['verdict']}**")
        lines.append("")
        for g in gates["gates"]:
            lines.append(f"- {g['name']}: {_number(g.get('value'), '{:.4g}', 'n/a')} {g.get('unit') or ''} "
                         f"({g['threshold']}): {g.get('status') or ''}".replace("  ", " "))
    lines += [
        "",
        "## float16 check",
        "",
        f"On {check['windows']}, DDIM seed {check['seed']}, the fp16 file's actions differ from the fp32 "
        f"checkpoint's by at most {check['max_normalised']:.2e} in normalised action units (mean "
        f"{check['mean_normalised']:.2e}; tolerance {check['tolerance']:g}); per channel, in its own units: "
        + ", ".join(f"`{name}` {d:.2e}" for name, d in check["max_per_channel"].items()) + ".",
        "",
    ]
    return "\n".join(lines)


# -- shipping ----------------------------------------------------------------------------------------

def scene_record(selection: dict, scenario: typing.Optional[str], selection_path="the selection") -> dict:
    """The scene the selection ran on: `--scenario` if given, else the selection's own record."""
    protocol = selection.get("protocol") or {}
    if scenario is not None:
        from lapdrake.scenario import load_scenario
        from lapdrake.evaluation.selection import _randomization
        recorded = protocol.get("scenario")
        return {"scenario": str(scenario), "randomization": _randomization(load_scenario(scenario)),
                "origin": "--scenario" + (f"; the selection records {recorded}" if recorded else "")}
    if protocol.get("scenario") is None:
        raise ShipError(f"{selection_path}: protocol.scenario missing (written before the selection recorded its "
                        "scene): give --scenario SCENE.yaml, the scene it ran on")
    return {"scenario": protocol["scenario"], "randomization": protocol.get("randomization"),
            "origin": "the selection's record"}


def ship_policy(checkpoint_path, selection_path, out_dir, gates_path=None, scenario=None, pairs=None,
                windows: int = DEFAULT_WINDOWS, seed: int = 0, max_mb: float = MAX_SHIPPED_MB,
                tolerance: float = DEFAULT_TOLERANCE) -> ShipResult:
    """Writes `out_dir` (policy.pt, card.json, README.md) whole, or raises and leaves it as it was."""
    import torch

    from lapdrake.atomic_files import replacing_folder
    from lapdrake.learning.policy import load_checkpoint, load_policy, policy_from_checkpoint

    checkpoint_path = pathlib.Path(checkpoint_path)
    checkpoint = load_checkpoint(checkpoint_path)  # a bad file is a ValueError naming it
    if "shipped" in checkpoint:
        raise ShipError(f"{checkpoint_path}: already a shipped checkpoint; ship the one it came from")
    source_sha = _sha256(checkpoint_path)
    selection = read_selection(selection_path, source_sha[:16])
    gates = read_gates(gates_path) if gates_path is not None else None
    scene = scene_record(selection, scenario, selection_path)
    try:
        reference = policy_from_checkpoint(checkpoint)
    except (RuntimeError, KeyError, TypeError) as e:
        raise ShipError(f"{checkpoint_path}: its EMA weights do not load: {str(e).splitlines()[0][:160]}") from None
    batch, origin = observation_windows(checkpoint, reference.config, pairs, windows)
    parameter_names = {name for name, _ in reference.named_parameters()}
    shipped = half_precision_checkpoint(checkpoint, parameter_names, {
        "source": str(checkpoint_path.resolve()), "source_sha256": source_sha})
    out_dir = pathlib.Path(out_dir)
    with replacing_folder(out_dir) as tmp:
        path = tmp / POLICY_FILE
        torch.save(shipped, path)
        size_mb = path.stat().st_size / 1e6
        if size_mb > max_mb:
            raise ShipRefused(f"{out_dir / POLICY_FILE}: {size_mb:.1f} MB exceeds the {max_mb:g} MB a "
                              "shipped policy may take; nothing written")
        difference = action_difference(reference, load_policy(path), batch, seed)
        check = {"windows": origin, "seed": int(seed), "tolerance": float(tolerance), **difference}
        if not difference["max_normalised"] <= tolerance:
            raise ShipRefused(f"{out_dir / POLICY_FILE}: the fp16 actions differ from the fp32 checkpoint's by "
                              f"{difference['max_normalised']:.3g} (normalised), beyond the tolerance "
                              f"{tolerance:g}; nothing written")
        files = {"checkpoint": f"{out_dir.name}/{POLICY_FILE}", "size_mb": size_mb, "sha256": _sha256(path),
                 "source": str(checkpoint_path), "source_size_mb": checkpoint_path.stat().st_size / 1e6,
                 "source_sha256": source_sha}
        card = make_card(checkpoint, reference.config, selection, gates, scene, files, check)
        (tmp / CARD_JSON).write_text(json.dumps(card, indent=2, allow_nan=False) + "\n")
        (tmp / CARD_MD).write_text(card_markdown(card))
    return ShipResult(out_dir=out_dir, checkpoint=out_dir / POLICY_FILE, card=card)
