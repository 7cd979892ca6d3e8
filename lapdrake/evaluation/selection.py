"""Selection in the deployed loop: one checkpoint's four protocol cells on the same seeds, one JSON.

`lapdrake evaluate --selection --policy CKPT --replay-pairs PAIRS --out DIR` runs, on the same seeds
(16 from --seed), the cells of lapdrake.evaluation.baselines:

    instant            the policy, instant inference and arm
    latency_faithful   the policy with the rig's latencies in simulated time (the selection column)
    blind_image        the policy shown the episode's first frame throughout
    open_loop_replay   the mean demonstration of PAIRS on the oracle phase clock

Each cell is an `evaluate.Evaluation` in `DIR/<cell>/` (one JSON per episode, resumable); their episodes
interleave in one TaskPool. `DIR/selection_deployed.json` is written in the format of the closed-loop
results under benchmarks/results/ (`note`, `cells`: each with n, counts, rates, Wilson 95 %, the
closed-loop extras and its per-episode records), plus `fisher_full_approach`: each blind row's Fisher
exact p (two-sided) on full approach against the policy in each loop, and whether it scored below it at
p ≤ 0.05 (`blind`: the protocol then tells sight from memory on this scene).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from lapdrake.evaluation import stats
from lapdrake.evaluation.baselines import BASELINES, CELLS, configure_cell, write_mean_demonstration
from lapdrake.tasks import Cluster, Resources, TaskFailed, TaskPool
from lapdrake.evaluation.evaluate import Evaluation, EvaluationError, write_json_atomic

POLICY_CELLS = ("instant", "latency_faithful")
SIGNIFICANCE = 0.05
RESULT_NAME = "selection_deployed.json"


@dataclasses.dataclass
class SelectionResult:
    result: dict            # what selection_deployed.json holds
    path: Path
    failed: dict            # cell -> {seed: one-line error}
    wall_s: float


def checkpoint_facts(path: str) -> dict:
    """What the checkpoint says of its training: steps, last validation MAE, its corpus's phase clock."""
    from lapdrake.evaluation.evaluate import _file_digest
    from lapdrake.learning.policy import load_checkpoint

    checkpoint = load_checkpoint(path)
    history = checkpoint.get("history", {}) or {}
    mae = history.get("val_mae") or []
    durations = checkpoint.get("phase_durations_s")
    return {"path": str(path), "sha256": _file_digest(path)[:16], "steps": int(checkpoint.get("step", 0)),
            "val_mae": float(mae[-1]) if mae else None,
            "phase_durations_s": None if durations is None else [float(d) for d in durations]}


def _randomization(scenario) -> dict | None:
    """The scene's `station.randomization` as a dict (None for a station without one)."""
    randomization = getattr(scenario.station, "randomization", None)
    return dataclasses.asdict(randomization) if dataclasses.is_dataclass(randomization) else None


def fisher_rows(cells: dict) -> dict:
    """Each blind row's full approach against each policy column: Fisher p, and whether it is blind."""
    out = {}
    for blind in BASELINES:
        if blind not in cells:
            continue
        b = cells[blind]
        row = {}
        for policy in POLICY_CELLS:
            if policy not in cells:
                continue
            a = cells[policy]
            k_b, k_a = b["counts"]["full_approach"], a["counts"]["full_approach"]
            if not (b["n"] and a["n"]):  # a cell none of whose episodes finished: nothing to compare
                p, below = float("nan"), False
            else:
                p = stats.fisher_p(k_b, b["n"], k_a, a["n"])
                below = bool(k_b / b["n"] < k_a / a["n"] and p <= SIGNIFICANCE)
            row[f"vs_{policy}"] = {"blind": f"{k_b}/{b['n']}", "policy": f"{k_a}/{a['n']}", "p": p,
                                   "blind_below_at_0.05": below}
        out[blind] = row
    return out


def cell_record(summary: dict) -> dict:
    """A cell as the closed-loop results hold it: statistics, extras, per-episode records."""
    episodes = summary["episodes"]
    return {**stats.scored_statistics(episodes), **stats.closed_loop_extras(episodes),
            "cut_site_approach_mm": stats.cut_site_approach(episodes),
            "fingerprint": summary["protocol"]["fingerprint"], "seeds_missing": summary["protocol"]["seeds_missing"],
            "episodes": episodes}


def run_selection(scenario, policy: str, replay_pairs: str, out_dir, episodes: int = 16, first_seed: int = 0,
                  duration_s: float = 15.0, cluster: Cluster = Cluster(), cells=CELLS, note: str = "",
                  progress: bool = True, scenario_name: str = "the scenario") -> SelectionResult:
    """Runs (or resumes) the selection's cells of `policy` into `out_dir` and writes selection_deployed.json
    (`note`: what produced it, the checkpoint's training figures are added; `scenario_name`: the scene's
    file, for the note)."""
    from tqdm import tqdm

    out_dir = Path(out_dir).resolve()
    unknown = [c for c in cells if c not in CELLS]
    if unknown:
        raise EvaluationError(f"unknown cells {unknown}: expected some of {', '.join(CELLS)}")
    replay = None
    if "open_loop_replay" in cells:
        if not replay_pairs or not Path(replay_pairs).exists():
            raise EvaluationError(f"--replay-pairs {replay_pairs}: no such folder (open_loop_replay replays its mean)")
        try:
            replay = write_mean_demonstration(replay_pairs, out_dir / "open_loop_replay" / "mean_demonstration.npz")
        except (OSError, KeyError, ValueError) as e:
            raise EvaluationError(f"--replay-pairs {replay_pairs}: {e}".splitlines()[0]) from None
    evaluations = {}
    for cell in cells:
        s = configure_cell(scenario, cell, policy, str(replay) if replay else None)
        evaluations[cell] = Evaluation.open(s, out_dir / cell, episodes, first_seed, duration_s)
    t0 = time.perf_counter()
    todo = {cell: ev.todo() for cell, ev in evaluations.items()}
    total = sum(len(ev.seeds) for ev in evaluations.values())
    with TaskPool(cluster) as pool, tqdm(total=total, initial=sum(len(ev.kept) for ev in evaluations.values()),
                                         unit="episode", disable=not progress, mininterval=0.5,
                                         desc="selection") as bar:
        # Round-robin over the cells, seed by seed: a stopped run has every cell about as far along.
        for i in range(max((len(t) for t in todo.values()), default=0)):
            for cell, seeds in todo.items():
                if i < len(seeds):
                    fn, args = evaluations[cell].task(seeds[i])
                    pool.submit((cell, seeds[i]), fn, args, Resources(num_cpus=1))
        while pool.pending():
            (cell, seed), result = pool.next()
            evaluations[cell].record(seed, result)
            if isinstance(result, TaskFailed):
                bar.write(f"{cell} seed {seed}: failed: {result.message}")
            bar.update(1)
    wall = time.perf_counter() - t0
    records = {cell: cell_record(ev.finish(cluster, wall)) for cell, ev in evaluations.items()}
    facts = checkpoint_facts(evaluations[cells[0]].scenario.control.policy_checkpoint)
    result = {
        "note": (f"{note + '. ' if note else ''}lapdrake evaluate --selection of {facts['path']} ({facts['steps']} "
                 f"training steps, val MAE {facts['val_mae']}, its corpus's phase clock {facts['phase_durations_s']} s) "
                 f"on {scenario_name}: {episodes} seeds from {first_seed}, {duration_s:g} s episodes, "
                 f"{cluster.workers or 'the cluster'} worker(s), {wall:.0f} s wall"),
        "checkpoint": facts,
        "protocol": {"episodes": episodes, "first_seed": first_seed, "duration_s": duration_s,
                     # The scene every cell ran on, for the model card (benchmarks/ship_policy.py).
                     "scenario": scenario_name, "randomization": _randomization(scenario),
                     "replay_pairs": str(Path(replay_pairs).resolve()) if replay else None,
                     "cells": {cell: ev.info for cell, ev in evaluations.items()},
                     "wall_s": wall, "workers": cluster.workers},
        "cells": records,
        "fisher_full_approach": fisher_rows(records),
    }
    path = out_dir / RESULT_NAME
    write_json_atomic(path, result)
    failed = {cell: dict(ev.failed) for cell, ev in evaluations.items() if ev.failed}
    return SelectionResult(result=result, path=path, failed=failed, wall_s=wall)


def format_selection(result: dict) -> list[str]:
    """The four cells side by side, and the blind rows' Fisher p, in lines of text."""
    cells = result["cells"]
    names = (*stats.SCORED_STAGES, "full_approach", "trocar_violation", "governor_abort")
    lines = ["  " + " " * 16 + "".join(f"{c:>18s}" for c in cells)]
    for name in names:
        lines.append(f"  {name:16s}" + "".join(f"{cells[c]['counts'][name]}/{cells[c]['n']}".rjust(18) for c in cells))
    lines.append(f"  {'peak RCM (mm)':16s}" + "".join(
        f"{max(cells[c]['max_rcm_error_mm'].values()):>18.2f}" for c in cells))
    for blind, row in result["fisher_full_approach"].items():
        for against, r in row.items():
            verdict = "below (blind)" if r["blind_below_at_0.05"] else "NOT below at p ≤ 0.05"
            lines.append(f"  {blind} {r['blind']} {against.replace('_', ' ')} {r['policy']}: Fisher p = {r['p']:.3g}, {verdict}")
    return lines
