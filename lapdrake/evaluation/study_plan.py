"""`lapdrake sweep STUDY --plan`: what a study would run, and its wall time, without running anything.

The plan lists the study's cells, the trainings they share (with the intermediate checkpoints each
keeps), the simulator-domain TCNs (`phase_train: sim`) and the episodes, leaving out what an output
folder already holds (a `train.json`, a `phase.json`, an episode file), and the inputs the study names
that are not on this machine. Its wall time is a simulated schedule of those tasks on W identical
one-CPU workers (Ray placing each task as its dependencies finish, first come first served: a
training before the episodes of its cells, a simulator-domain TCN after its policy's training), from
per-task costs:

- an episode: `episode_s_per_sim_s` core seconds per simulated second (default 50 s for a 15 s episode:
  the median task of `benchmarks/results/evaluate_scaling_16x15.json`, 50.7 s, and the 16 × 3 policy
  episodes of `study_ablations_6k`, 2430 s on one worker), plus, for an encoder slower than the
  default small CNN, the extra inference time of its `duration / (policy_period · n_exec)` calls
  (`benchmarks/results/policy_latency_cpu_1thread.json`, steady p50: small CNN 91 ms, DINOv3 ViT-B/16
  433 ms; ResNet-18 is not measured and is costed as the small CNN);
- a training step: `train_step_s` (default 0.25 s: 6000 steps of the default config in ~25 min on
  one thread; a DINOv3 training is not measured on this CPU and is costed at that rate: say so);
- a simulator-domain TCN: its demonstrations (episodes as above, one after another in one task) and
  `phase_step_s` per TCN step (0.045 s: 1000 steps in 45 s).

When the output folder already holds finished tasks their own wall times replace the defaults
(`measured_costs`): the median episode task per simulated second and the median training wall time
per step.
"""

from __future__ import annotations

import dataclasses
import heapq
import json
import math
from pathlib import Path

from lapdrake.evaluation.sweep import (Cell, StudyConfig, SweepError, _policy_config, loop_dir, resolve_cells,
                                       train_spec)

PATH_FIELDS = ("checkpoint", "corpus", "demos", "policy_config", "phase_checkpoint", "replay_pairs")
# Steady-state p50 inference (s, one CPU thread) by encoder kind; policy_latency_cpu_1thread.json.
INFERENCE_S = {"small_cnn": 0.091, "resnet18": 0.091, "dinov3_vitb16": 0.433}
WORKERS = (1, 2, 16, 64, 256)


@dataclasses.dataclass
class TaskCosts:
    episode_s_per_sim_s: float = 50.0 / 15.0
    train_step_s: float = 25 * 60 / 6000
    phase_step_s: float = 0.045
    source: str = "defaults (measured on the 2-core machine; lapdrake.evaluation.study_plan)"


@dataclasses.dataclass
class Task:
    name: str
    cost_s: float
    after: tuple = ()
    cpus: int = 1      # the workers it holds while it runs (a training: resources.train_cpus)


def measured_costs(out_dir: Path | None, defaults: TaskCosts = TaskCosts()) -> TaskCosts:
    """The defaults, with what the finished tasks under `out_dir` measured in their place."""
    import statistics

    if not out_dir or not Path(out_dir).is_dir():
        return defaults
    per_sim_s, per_step = [], []
    for path in Path(out_dir).glob("cells/**/episodes/seed_*.json"):
        try:
            record = json.loads(path.read_text())
            per_sim_s.append(record["task"]["wall_s"] / record["episode"]["duration_s"])
        except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError):
            continue
    for path in Path(out_dir).glob("checkpoints/*/train.json"):
        try:
            facts = json.loads(path.read_text())
            per_step.append(facts["wall_s"] / facts["step"])
        except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError):
            continue
    if not per_sim_s and not per_step:
        return defaults
    return dataclasses.replace(
        defaults,
        episode_s_per_sim_s=statistics.median(per_sim_s) if per_sim_s else defaults.episode_s_per_sim_s,
        train_step_s=statistics.median(per_step) if per_step else defaults.train_step_s,
        source=f"measured in {out_dir}: {len(per_sim_s)} episode task(s), {len(per_step)} training(s); "
               "the rest defaults")


def schedule_wall_s(tasks: list[Task], workers: int | None) -> float:
    """The makespan of `tasks` on `workers` one-CPU workers (None: unlimited), each started as soon as
    its dependencies are done and its `cpus` workers (at most all of them) are free, in the order they
    became ready (ties: list order; a task that does not fit waits and holds back those after it, as
    Ray's queue of equal tasks does)."""
    by_name = {t.name: t for t in tasks}
    waiting = {t.name: {a for a in t.after if a in by_name} for t in tasks}
    order = {t.name: i for i, t in enumerate(tasks)}
    ready = [(0.0, order[t.name], t.name) for t in tasks if not waiting[t.name]]
    heapq.heapify(ready)
    running: list = []                       # (finish time, name)
    dependants: dict = {}
    for t in tasks:
        for a in waiting[t.name]:
            dependants.setdefault(a, []).append(t.name)
    now, end, busy = 0.0, 0.0, 0

    def need(name):
        return 0 if workers is None else min(workers, max(1, by_name[name].cpus))

    while ready or running:
        while ready and (workers is None or busy + need(ready[0][2]) <= workers):
            at, _, name = heapq.heappop(ready)
            busy += need(name)
            heapq.heappush(running, (max(now, at) + by_name[name].cost_s, name))
        finish, name = heapq.heappop(running)
        busy -= need(name)
        now = end = max(end, finish)
        for d in dependants.get(name, []):
            waiting[d].discard(name)
            if not waiting[d]:
                heapq.heappush(ready, (now, order[d], d))
    return end


def _missing_inputs(cells: list[Cell]) -> list[str]:
    out = []
    for cell in cells:
        for name in PATH_FIELDS:
            value = getattr(cell.config, name)
            if value and not Path(value).exists() and f"{name} {value}" not in out:
                out.append(f"{name} {value}")
    return out


def plan_study(study: StudyConfig, out_dir=None, costs: TaskCosts | None = None,
               workers=WORKERS) -> dict:
    """The study's cells, trainings, simulator-domain TCNs and episodes (what `out_dir` already holds
    left out), the inputs missing here, and the simulated wall time on each number of workers."""
    from lapdrake.learning.config import PolicyConfig

    out_dir = Path(out_dir).resolve() if out_dir else None
    costs = costs or measured_costs(out_dir)
    cells = resolve_cells(study, check_paths=False)
    missing = _missing_inputs(cells)
    p = study.protocol
    loops = list(study.loops) or [None]
    checkpoints = (out_dir or Path("/nonexistent")) / "checkpoints"
    tasks: list[Task] = []
    trainings: dict = {}
    phase_sims: dict = {}
    rows = []
    unmeasured = set()
    for cell in cells:
        c = cell.config
        try:
            config = _policy_config(c) if c.policy_config is None or Path(c.policy_config).exists() else None
        except (ValueError, RuntimeError, TypeError) as e:
            raise SweepError(f"cell {cell.label!r}: policy_config {c.policy_config}: {e}".splitlines()[0]) from None
        if config is None:  # missing here: costed as the default config with the cell's steps
            config = PolicyConfig()
            if c.train_steps is not None:
                config = dataclasses.replace(config, train=dataclasses.replace(config.train, steps=int(c.train_steps)))
        kind = c.encoder or config.encoder.kind
        after = ()
        training = None
        if not c.checkpoint:
            spec = train_spec(cell, checkpoints) if c.policy_config is None or Path(c.policy_config).exists() else None
            key = spec.key if spec else f"{cell.slug}-config-missing"
            done = out_dir is not None and (checkpoints / key / "train.json").exists()
            entry = trainings.setdefault(key, {"key": key, "steps": config.train.steps, "encoder": kind,
                                               "trainable_blocks": config.encoder.trainable_blocks,
                                               "snapshots": set(), "cells": [], "done": done,
                                               "source": c.demos or c.corpus,
                                               "latency_matching": c.latency_matching is not False})
            entry["cells"].append(cell.label)
            if c.demos:
                unmeasured.add("the export of demonstrations to pairs before a training (not costed)")
            if c.checkpoint_step is not None and c.checkpoint_step < config.train.steps:
                entry["snapshots"].add(int(c.checkpoint_step))
            weights = config.encoder.weights_path
            if weights and not Path(weights).exists() and not any(m.startswith(f"encoder.weights_path {weights} ")
                                                                  for m in missing):
                missing.append(f"encoder.weights_path {weights} (of {c.policy_config or 'the default config'}; "
                               "taken from the working directory)")
            if kind != "small_cnn":
                unmeasured.add(f"training of {kind} (costed at the small CNN's rate)")
            training = key
            if not done:
                after = (f"train:{key}",)
        if c.phase_train:
            pkey = f"on {'simulator episodes' if c.phase_train == 'sim' else 'the training pairs'} of " \
                   f"{training or c.checkpoint}" + (f" at step {c.checkpoint_step}" if c.checkpoint_step else "")
            if pkey not in phase_sims:
                ps = study.phase_sim
                episodes = ps.episodes if c.phase_train == "sim" else 0
                phase_sims[pkey] = {"of": pkey, "source": c.phase_train, "episodes": episodes, "cells": []}
                tasks.append(Task(f"phase:{pkey}", episodes * (ps.duration_s or 15.0) * costs.episode_s_per_sim_s
                                  + (ps.steps or 1000) * costs.phase_step_s, after))
            phase_sims[pkey]["cells"].append(cell.label)
            after = (f"phase:{pkey}",)
        n_exec = c.n_exec or 3
        calls = p.duration_s / (0.1 * n_exec)
        extra = calls * max(0.0, INFERENCE_S.get(kind, INFERENCE_S["small_cnn"]) - INFERENCE_S["small_cnn"])
        if kind == "resnet18":
            unmeasured.add("ResNet-18 inference (costed as the small CNN's)")
        todo = 0
        for loop in loops:
            folder = loop_dir(out_dir / "cells" / cell.slug, loop, list(study.loops)) if out_dir else None
            for seed in range(p.first_seed, p.first_seed + p.episodes):
                if folder is not None and (folder / "episodes" / f"seed_{seed:04d}.json").exists():
                    continue
                todo += 1
                tasks.append(Task(f"episode:{cell.slug}:{loop}:{seed}",
                                  p.duration_s * costs.episode_s_per_sim_s + extra, after))
        rows.append({"factor": cell.factor, "label": cell.label, "training": training,
                     "checkpoint": c.checkpoint, "checkpoint_step": c.checkpoint_step,
                     "phase": f"tcn trained here on {'simulator episodes' if c.phase_train == 'sim' else 'its demonstrations'}"
                              if c.phase_train else (c.phase or "oracle"),
                     "episodes": p.episodes * len(loops), "episodes_to_run": todo,
                     "done": out_dir is not None and (out_dir / "cells" / cell.slug / "cell.json").exists()})
    for key, entry in trainings.items():
        entry["snapshots"] = sorted(entry["snapshots"])
        if not entry["done"]:
            tasks.insert(0, Task(f"train:{key}", entry["steps"] * costs.train_step_s,
                                 cpus=max(1, math.ceil(study.resources.train_cpus))))
    walls = {str(w): schedule_wall_s(tasks, w) for w in workers}
    walls["unlimited"] = schedule_wall_s(tasks, None)
    return {"study": study.name, "loops": list(study.loops), "protocol": dataclasses.asdict(p),
            "cells": rows, "trainings": list(trainings.values()), "phase_sims": list(phase_sims.values()),
            "episodes": sum(r["episodes"] for r in rows), "episodes_to_run": sum(r["episodes_to_run"] for r in rows),
            "trainings_to_run": sum(1 for t in trainings.values() if not t["done"]),
            "core_s": sum(t.cost_s for t in tasks), "wall_s": walls, "costs": dataclasses.asdict(costs),
            "unmeasured": sorted(unmeasured), "missing_inputs": missing}


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def format_plan(plan: dict) -> str:
    lines = [f"study {plan['study']}: {len(plan['cells'])} cells, {plan['episodes']} episodes "
             f"({plan['protocol']['episodes']} per cell and loop, {plan['protocol']['duration_s']:g} s, seeds from "
             f"{plan['protocol']['first_seed']}; loops: {', '.join(plan['loops']) or 'each cell its own'}), "
             f"{len(plan['trainings'])} trainings, {len(plan['phase_sims'])} phase TCN training(s)"]
    lines.append("cells:")
    for r in plan["cells"]:
        source = f"checkpoint {r['checkpoint']}" if r["checkpoint"] else f"training {r['training']}"
        if r["checkpoint_step"] is not None:
            source += f" at step {r['checkpoint_step']}"
        state = " (done)" if r["done"] else f", {r['episodes_to_run']} to run" if r["episodes_to_run"] != r["episodes"] else ""
        lines.append(f"  {r['factor'] or 'reference'} / {r['label']}: {source}, phase {r['phase']}, "
                     f"{r['episodes']} episodes{state}")
    lines.append("trainings:")
    for t in plan["trainings"]:
        snaps = f", keeps steps {t['snapshots']}" if t["snapshots"] else ""
        lines.append(f"  {t['key']}: {t['steps']} steps, {t['encoder']} (trainable blocks {t['trainable_blocks']}), "
                     f"latency matching {'on' if t['latency_matching'] else 'off'}{snaps}"
                     f"{' (done)' if t['done'] else ''}; cells: {', '.join(t['cells'])}")
    for ps in plan["phase_sims"]:
        count = f" ({ps['episodes']} scripted episodes)" if ps["source"] == "sim" else ""
        lines.append(f"  phase TCN {ps['of']}{count}; cells: {', '.join(ps['cells'])}")
    lines.append(f"to run: {plan['trainings_to_run']} trainings, {plan['episodes_to_run']} episodes, "
                 f"{_hours(plan['core_s'])} of one core in all")
    c = plan["costs"]
    lines.append(f"costs: episode {c['episode_s_per_sim_s'] * 15:.0f} s per 15 s simulated, training "
                 f"{c['train_step_s']:.3f} s/step, TCN {c['phase_step_s']:.3f} s/step; {c['source']}")
    for item in plan["unmeasured"]:
        lines.append(f"not measured: {item}")
    lines.append("projected wall time (one-CPU workers, a training holding train_cpus of them, dependencies "
                 "kept): " + ", ".join(
        f"{w} worker{'s' if w != '1' else ''} {_hours(s)}" for w, s in plan["wall_s"].items()))
    for item in plan["missing_inputs"]:
        lines.append(f"missing here: {item}")
    return "\n".join(lines)

