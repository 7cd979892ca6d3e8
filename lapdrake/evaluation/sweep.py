"""`lapdrake sweep`: a study of configurations, each trained (or reused) and scored by the protocol.

A study file (YAML, loaded into the dataclasses below with Drake's `yaml_load_typed`, so an unknown key
is refused naming it) names a *reference* configuration and the *factors* varied from it, as the
paper's Table 2 does. Every cell is the reference with the fields the cell sets:

    study:
      name: replanning
      scenario: ""                 # scenario YAML for the evaluations (default diagrams/sim.yaml)
      logger_generation: exvivo    # the simulated logger (default: the scenario's)
      protocol: {episodes: 16, duration_s: 15.0, first_seed: 0}
      resources: {train_cpus: 1.0, train_gpus: 0.0, eval_cpus: 1.0}
      reference:
        label: "n_exec = 3"
        corpus: corpus/pairs       # training pairs (lapdrake replay --export), or
        demos: ""                  # a demonstration corpus in a released layout, exported here
        policy_config: diagrams/policy_default.yaml
        n_exec: 3
        phase: oracle
        latency_matching: true
      factors:
      - name: Replanning
        cells:
        - {label: "n_exec = 1", n_exec: 1}
      loops: [instant, latency_faithful]   # optional: every cell in both loops

What a cell may set: how the checkpoint is made — `checkpoint` (reuse a file: nothing is trained),
`corpus` or `demos`, `policy_config`, `encoder` (encoder kind), `trainable_blocks`, `train_steps`,
`checkpoint_step` (an intermediate checkpoint of that training, kept by the same run: no retraining;
a factor's `checkpoint_steps: [2000, 4000]` adds one such cell per step), `latency_matching` (with
`demos`, the pairs are exported with the generation's latency table, or with every channel's latency
zeroed; only the training data change, the closed loop runs the deployed compensator in both cells, as
the paper's ablation did) — and how it is run: `runtime_latency_matching: false` (the run-time variant,
its own factor: the compensator with no channel shifted), `phase` (oracle, manual, tcn with
`phase_checkpoint`), `phase_train` (a TCN this study trains, the cell then runs phase tcn: `demos` on
the pairs the cell's policy was trained on, `sim` on scripted episodes of the study's scenario rendered
by its SimStation camera, `study.phase_sim`; both with the policy's encoder frozen), `n_exec`,
`max_tip_speed_m_s` (the RCM controller's tip-speed limit, `control.rcm_ik.max_tip_speed_m_s`; the
paper's FR3 controller: 50 mm/s), and the same controller's `max_tip_accel_m_s2`,
`max_roll_accel_rad_s2` and `instrument_clearance_m` (0 = off); and whether it is a blind row of its
checkpoint: `baseline: blind_image` (the policy shown the episode's first frame throughout) or
`baseline: open_loop_replay` with `replay_pairs` (the mean demonstration of that pairs folder on the
oracle phase clock; lapdrake.evaluation.baselines).

`loops: [instant, latency_faithful]` (study level) evaluates every cell in both loops on the same seeds:
the instant one and the one with the rig's latencies in simulated time (the FR3's 85 + 205 ms, the
measured inference time). The tables then carry both columns side by side, with Fisher's p of the full
approach between them; the row's Table 2 columns are its first loop's.

How it runs (one TaskPool, so a training cell and the episodes of another cell run side by side):

- cells that train the same checkpoint (same pairs, config and steps: e.g. `n_exec`, `phase` or
  `checkpoint_step` cells) share one training task, `DIR/checkpoints/<key>/ckpt.pt` (and
  `ckpt_step<N>.pt` for each step a cell names), asking for `train_cpus` / `train_gpus` (a GPU where
  the cluster has one). Training resumes from its checkpoint when it was stopped.
- a `phase_train` cell's TCN is one task after its policy's training (`DIR/phase_tcn/<key>/phase.pt`,
  `phase.json` beside it once done).
- as a checkpoint is ready, each of its cells' episodes is a task (`evaluate.Evaluation` in
  `DIR/cells/<cell>/`, one JSON per episode, resumable as `lapdrake evaluate` is).
- a finished cell writes `DIR/cells/<cell>/cell.json` (its row); a cell with that file is never
  recomputed, nor is a trained checkpoint (`train.json` beside it).
- `lapdrake sweep STUDY --plan` lists all this and projects the wall time without running anything
  (lapdrake.evaluation.study_plan).

A row is scored on the episodes that did not stop inside the simulator (`ended_by` "simulator error…"):
`n` counts those (13/15, not 13/16), the stopped ones are their own column, never a failure, and every
Wilson interval and Fisher p is on the scored episodes.

Output: `DIR/table.md`, `DIR/table.csv`, `DIR/table.tex` in Table 2's layout — n and the simulator
errors, trocar violations and full approach with Wilson 95 % intervals, lift, governor aborts (either
arm's SafetyGovernor latched ABORT) with its interval, peak RCM (per episode the larger of the two arms;
over the episodes the max and the 95th percentile), grasp depth, validation MAE, and Fisher's exact p of
the violations, the full approach and the governor aborts of each row against the reference (scipy).
Progress counts violation-free episodes, as in the paper. `DIR/study.json` holds the study, every row
with its episodes, and `mae_correlation`: Spearman's ρ of validation MAE against the violation rate and
against the governor-abort rate across the policy rows (blind rows left out), per loop, with its p and
a 95 % interval by Fisher's z (variance 1.06/(n − 3), Fieller et al. 1957); the Markdown table states
them and `DIR/mae_scatter.png` plots MAE against violation rate, one labelled point per row. Grasp depth
is the mean over a row's episodes of the StageMonitor's `grasp_depth_mm` of the cutting (right) jaw: how
deep tissue reached between its jaws, 0 in an episode where it never closed on tissue.
"""

# No `from __future__ import annotations`: yaml_load_typed reads the dataclasses' field types.
import csv
import dataclasses
import hashlib
import io
import json
import re
import time
import typing
from pathlib import Path

import numpy as np

from lapdrake.escaping import csv_cell, latex_text, markdown_cell
from lapdrake.evaluation import stats
from lapdrake.tasks import Cluster, Resources, TaskFailed, TaskPool
from lapdrake.evaluation.evaluate import Evaluation, EvaluationError, configure, write_json_atomic
from lapdrake.scenario import Scenario, ScenarioError
from lapdrake.atomic_files import write_text_atomically


class SweepError(ValueError):
    """A study file that cannot run (unknown key, missing corpus, duplicate labels, ...)."""


@dataclasses.dataclass
class CellConfig:
    """One configuration; in a factor's cell, unset fields (None) are the reference's."""

    label: str = ""
    checkpoint: typing.Optional[str] = None
    corpus: typing.Optional[str] = None
    demos: typing.Optional[str] = None
    policy_config: typing.Optional[str] = None
    encoder: typing.Optional[str] = None
    trainable_blocks: typing.Optional[int] = None
    train_steps: typing.Optional[int] = None
    # An intermediate checkpoint of this cell's training (the one run of `train_steps` also keeps it):
    # the row is that step's policy and validation MAE, at no training cost of its own.
    checkpoint_step: typing.Optional[int] = None
    # How the training pairs are made (with `demos`): the generation's latency table, or every channel
    # unshifted. The closed loop keeps the deployed compensator either way.
    latency_matching: typing.Optional[bool] = None
    # The run-time variant, a separate factor: false runs the compensator with no channel shifted.
    runtime_latency_matching: typing.Optional[bool] = None
    phase: typing.Optional[str] = None
    phase_checkpoint: typing.Optional[str] = None
    # "sim": the run-time TCN (phase tcn) trained in the simulator's own domain (the paper's third phase
    # row): scripted episodes of the study's scenario, rendered by its SimStation camera, exported as pairs,
    # then `train-phase` with this cell's policy encoder frozen (study.phase_sim; phase_sim_task).
    # "demos": the TCN trained on the demonstration video this cell's policy was trained on (its training
    # pairs), the encoder frozen likewise (the paper's second phase row).
    # "" / unset: `phase_checkpoint` as given (a TCN trained elsewhere), or no TCN.
    phase_train: typing.Optional[str] = None
    n_exec: typing.Optional[int] = None
    max_tip_speed_m_s: typing.Optional[float] = None
    max_tip_accel_m_s2: typing.Optional[float] = None       # control.rcm_ik's, 0 = off
    max_roll_accel_rad_s2: typing.Optional[float] = None
    max_joint_accel_rad_s2: typing.Optional[float] = None   # control.rcm_ik's, 0 = off; the FR3's 10
    instrument_clearance_m: typing.Optional[float] = None   # control.rcm_ik's, 0 = off
    latency_faithful: typing.Optional[bool] = None   # the SimStation's station.latency_faithful.enabled
    # A blind row (lapdrake.evaluation.baselines): "blind_image" (the policy shown the episode's first
    # frame) or "open_loop_replay" (the mean demonstration of `replay_pairs` on the oracle phase clock);
    # "" the policy itself.
    baseline: typing.Optional[str] = None
    replay_pairs: typing.Optional[str] = None


@dataclasses.dataclass
class FactorConfig:
    """A factor: its cells, and `checkpoint_steps` — one more cell per step, "<step> steps", the
    reference's training at that step (intermediate checkpoints of the one run: no retraining)."""

    name: str = ""
    cells: typing.List[CellConfig] = dataclasses.field(default_factory=list)
    checkpoint_steps: typing.List[int] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class ProtocolConfig:
    episodes: int = 16
    duration_s: float = 15.0
    first_seed: int = 0


@dataclasses.dataclass
class ResourcesConfig:
    """What one task asks Ray for: a training cell, an evaluation episode."""

    train_cpus: float = 1.0
    train_gpus: float = 0.0
    eval_cpus: float = 1.0


@dataclasses.dataclass
class PhaseSimConfig:
    """The simulator-domain TCN of `phase_train: sim` cells: `episodes` scripted demonstrations of the
    study's scenario (seeds from `first_seed`, apart from the evaluation's; `duration_s` 0: the
    scenario's), and the TCN's optimiser `steps` (0: PhaseConfig's) on their pairs."""

    episodes: int = 16
    first_seed: int = 1000
    duration_s: float = 0.0
    steps: int = 0


@dataclasses.dataclass
class StudyConfig:
    name: str = "study"
    scenario: str = ""
    logger_generation: str = ""      # "exvivo" | "invivo": the simulated logger (default: the scenario's)
    protocol: ProtocolConfig = dataclasses.field(default_factory=ProtocolConfig)
    resources: ResourcesConfig = dataclasses.field(default_factory=ResourcesConfig)
    phase_sim: PhaseSimConfig = dataclasses.field(default_factory=PhaseSimConfig)
    reference: CellConfig = dataclasses.field(default_factory=CellConfig)
    factors: typing.List[FactorConfig] = dataclasses.field(default_factory=list)
    # The loops every cell is evaluated in, on the same seeds: "instant" and/or "latency_faithful" (the
    # rig's latencies in simulated time). Empty: each cell's own `latency_faithful` (one column). With
    # both, the tables have both columns; the first is the row's own (its Table 2 columns and p values).
    loops: typing.List[str] = dataclasses.field(default_factory=list)


def load_study(path) -> StudyConfig:
    """The study of a YAML file (top-level key `study`); relative paths in it are taken from its folder."""
    import yaml
    from pydrake.common.yaml import yaml_load_typed

    from lapdrake.yaml_io import yaml_problem

    path = Path(path)
    if not path.is_file():
        raise SweepError(f"study file not found: {path}")
    try:
        raw = yaml.safe_load(path.read_text())
        if not isinstance(raw, dict) or not isinstance(raw.get("study"), dict):
            raise SweepError(f"{path}: expected a mapping with the top-level key `study` (a mapping)")
        study = yaml_load_typed(schema=StudyConfig, filename=str(path), child_name="study")
    except yaml.YAMLError as e:
        raise SweepError(f"{path}: {yaml_problem(e)}") from None
    except SweepError:
        raise
    except (RuntimeError, ValueError, TypeError, AssertionError, KeyError) as e:
        raise SweepError(f"{path}: {e}".splitlines()[0]) from None
    base = path.resolve().parent

    def rel(value):
        return str((base / value).resolve()) if value else value

    for cell in [study.reference, *(c for f in study.factors for c in f.cells)]:
        for name in ("checkpoint", "corpus", "demos", "policy_config", "phase_checkpoint", "replay_pairs"):
            setattr(cell, name, rel(getattr(cell, name)))
    study.scenario = rel(study.scenario)
    problem = study_problem(study)
    if problem:
        raise SweepError(f"{path}: {problem}")
    return study


def study_problem(study: StudyConfig) -> str | None:
    """What is out of range in a study's protocol and resources (None when nothing is)."""
    import math

    from lapdrake.arguments import MAX_DURATION_S

    p, r = study.protocol, study.resources
    checks = (("protocol.episodes", p.episodes, p.episodes >= 1, "≥ 1"),
              ("protocol.duration_s", p.duration_s, math.isfinite(p.duration_s) and 0 < p.duration_s <= MAX_DURATION_S,
               f"in (0, {MAX_DURATION_S:g}]"),
              ("protocol.first_seed", p.first_seed, p.first_seed >= 0, "≥ 0"),
              ("resources.train_cpus", r.train_cpus, math.isfinite(r.train_cpus) and r.train_cpus > 0, "> 0"),
              ("resources.eval_cpus", r.eval_cpus, math.isfinite(r.eval_cpus) and r.eval_cpus > 0, "> 0"),
              ("resources.train_gpus", r.train_gpus, math.isfinite(r.train_gpus) and r.train_gpus >= 0, "≥ 0"),
              ("phase_sim.episodes", study.phase_sim.episodes, study.phase_sim.episodes >= 2, "≥ 2 (one held out)"),
              ("phase_sim.first_seed", study.phase_sim.first_seed, study.phase_sim.first_seed >= 0, "≥ 0"),
              ("phase_sim.duration_s", study.phase_sim.duration_s,
               math.isfinite(study.phase_sim.duration_s) and 0 <= study.phase_sim.duration_s <= MAX_DURATION_S,
               f"in [0, {MAX_DURATION_S:g}] (0: the scenario's)"),
              ("phase_sim.steps", study.phase_sim.steps, study.phase_sim.steps >= 0, "≥ 0 (0: PhaseConfig's)"))
    for key, value, ok, expected in checks:
        if not ok:
            return f"study key `{key}` = {value!r} must be {expected}"
    if any(loop not in LOOPS for loop in study.loops) or len(set(study.loops)) != len(study.loops):
        return f"study key `loops` = {study.loops!r} must name each of {', '.join(LOOPS)} at most once"
    return None


LOOPS = ("instant", "latency_faithful")
PHASE_TRAIN = ("demos", "sim")   # where a study-trained TCN's episodes come from (CellConfig.phase_train)


def loop_dir(cell_dir: Path, loop: str, loops: list) -> Path:
    """Where a cell's evaluation in `loop` lives: the cell's folder for its first loop, a subfolder for
    the others."""
    return cell_dir if not loops or loop == loops[0] else cell_dir / f"loop_{loop}"


@dataclasses.dataclass(frozen=True)
class Cell:
    """A resolved configuration: the reference with a factor cell's fields."""

    factor: str          # "" for the reference
    label: str
    slug: str
    config: CellConfig

    @property
    def is_reference(self) -> bool:
        return self.factor == ""


def _slug(label: str) -> str:
    s = re.sub(r"[^A-Za-z0-9]+", "_", label).strip("_").lower()
    return s or "cell"


def resolve_cells(study: StudyConfig, check_paths: bool = True) -> list[Cell]:
    """The reference first, then every factor's cells, each the reference with what it sets.
    `check_paths` false (a plan): a named file or folder missing here is not an error."""
    ref = study.reference
    if not ref.label:
        raise SweepError("study.reference.label: the reference needs a label")
    cells = [Cell("", ref.label, _slug(ref.label), ref)]
    for factor in study.factors:
        if not factor.name:
            raise SweepError("study.factors: every factor needs a name")
        steps = [CellConfig(label=f"{int(k)} steps", checkpoint_step=int(k)) for k in factor.checkpoint_steps]
        for c in [*factor.cells, *steps]:
            if not c.label:
                raise SweepError(f"factor {factor.name!r}: every cell needs a label")
            merged = dataclasses.replace(ref, **{f.name: getattr(c, f.name) for f in dataclasses.fields(c)
                                                 if getattr(c, f.name) is not None})
            cells.append(Cell(factor.name, c.label, _slug(f"{factor.name} {c.label}"), merged))
    slugs = [c.slug for c in cells]
    dup = sorted({s for s in slugs if slugs.count(s) > 1})
    if dup:
        raise SweepError(f"cell labels must differ (after slugging): {', '.join(dup)}")
    for cell in cells:
        c = cell.config
        if not c.checkpoint and not (c.corpus or c.demos):
            raise SweepError(f"cell {cell.label!r}: give a checkpoint, or a corpus (pairs) or demos to train on")
        for name in ("checkpoint", "corpus", "demos", "policy_config", "phase_checkpoint", "replay_pairs"):
            value = getattr(c, name)
            if value and check_paths and not Path(value).exists():
                raise SweepError(f"cell {cell.label!r}: {name} {value}: not found")
        if c.phase_train and c.phase_train not in PHASE_TRAIN:
            raise SweepError(f"cell {cell.label!r}: phase_train {c.phase_train!r}: expected "
                             f"{' or '.join(PHASE_TRAIN)} (or unset)")
        if c.phase_train and c.phase not in (None, "tcn", "oracle"):
            raise SweepError(f"cell {cell.label!r}: phase_train runs the TCN; phase {c.phase!r} contradicts it")
        if c.phase_train and c.phase_checkpoint:
            raise SweepError(f"cell {cell.label!r}: phase_train trains the TCN; not with phase_checkpoint")
        if c.phase_train == "demos" and c.checkpoint:
            raise SweepError(f"cell {cell.label!r}: phase_train demos trains on the cell's training pairs; this "
                             "cell reuses a checkpoint (give phase_checkpoint, or corpus/demos to train on)")
        if c.phase and c.phase not in ("oracle", "manual", "tcn"):
            raise SweepError(f"cell {cell.label!r}: phase {c.phase!r}: expected oracle, manual or tcn")
        if c.baseline and c.baseline not in ("blind_image", "open_loop_replay"):
            raise SweepError(f"cell {cell.label!r}: baseline {c.baseline!r}: expected blind_image or open_loop_replay")
        if c.baseline == "open_loop_replay" and not c.replay_pairs:
            raise SweepError(f"cell {cell.label!r}: baseline open_loop_replay needs replay_pairs (a pairs folder)")
        if c.checkpoint_step is not None:
            if c.checkpoint:
                raise SweepError(f"cell {cell.label!r}: checkpoint_step is a step of a training; this cell "
                                 "reuses a checkpoint")
            total = _policy_config(c).train.steps if not c.policy_config or Path(c.policy_config).exists() \
                else c.train_steps or c.checkpoint_step
            if not 0 < c.checkpoint_step <= total:
                raise SweepError(f"cell {cell.label!r}: checkpoint_step {c.checkpoint_step} must be in "
                                 f"(0, {total}] (the training's steps)")
        if study.loops and c.latency_faithful is not None:
            raise SweepError(f"cell {cell.label!r}: latency_faithful is set by the study's `loops`; not both")
    return cells


# ---------------------------------------------------------------------------------------------- training

def _policy_config(c: CellConfig):
    from lapdrake.learning.config import PolicyConfig, load_config

    config = load_config(c.policy_config) if c.policy_config else PolicyConfig()
    encoder = config.encoder
    if c.encoder:
        encoder = dataclasses.replace(encoder, kind=c.encoder)
    if c.trainable_blocks is not None:
        encoder = dataclasses.replace(encoder, trainable_blocks=int(c.trainable_blocks))
    config = dataclasses.replace(config, encoder=encoder)
    if c.train_steps is not None:
        config = dataclasses.replace(config, train=dataclasses.replace(config.train, steps=int(c.train_steps)))
    return config


def _unmatched(table):
    """The table with every channel's latency zeroed (no latency matching); the depth calibration kept."""
    from lapdrake.latency import ChannelLatency

    return dataclasses.replace(table, attitude=ChannelLatency(), depth=ChannelLatency(), jaw=ChannelLatency(),
                               endoscope_ms=0.0)


@dataclasses.dataclass(frozen=True)
class TrainSpec:
    """What a training task needs: the pairs (or demos to export first), the config, where to write."""

    key: str
    out_dir: str
    config_yaml: str
    corpus: str = ""
    demos: str = ""
    latency_matching: bool = True
    snapshot_steps: tuple = ()   # intermediate checkpoints kept (train.snapshot_path), for checkpoint_step cells


def train_spec(cell: Cell, checkpoints_dir: Path) -> TrainSpec:
    from lapdrake.learning.config import config_to_yaml

    c = cell.config
    config_yaml = config_to_yaml(_policy_config(c))
    matching = True if c.latency_matching is None else bool(c.latency_matching)
    source = f"demos={c.demos};matching={matching}" if c.demos else f"corpus={c.corpus}"
    key = hashlib.sha256((source + "\n" + config_yaml).encode()).hexdigest()[:12]
    total = _policy_config(c).train.steps
    snapshots = (int(c.checkpoint_step),) if c.checkpoint_step is not None and c.checkpoint_step < total else ()
    return TrainSpec(key=key, out_dir=str(checkpoints_dir / key), config_yaml=config_yaml,
                     corpus=c.corpus or "", demos=c.demos or "", latency_matching=matching,
                     snapshot_steps=snapshots)


def merge_specs(a: TrainSpec, b: TrainSpec) -> TrainSpec:
    """One training for two cells of the same key: the union of their intermediate checkpoints."""
    return dataclasses.replace(a, snapshot_steps=tuple(sorted(set(a.snapshot_steps) | set(b.snapshot_steps))))


def trained_checkpoint(cell: Cell, facts: dict) -> tuple[str, float]:
    """The (checkpoint, validation MAE) a cell uses of a finished training's facts (train.json): the
    final checkpoint, or its `checkpoint_step`'s intermediate one."""
    step = cell.config.checkpoint_step
    if step is None or step == facts.get("step"):
        return facts["checkpoint"], facts["val_mae"]
    snapshot = (facts.get("snapshots") or {}).get(str(step))
    if snapshot is None:
        raise SweepError(f"cell {cell.label!r}: the finished training {Path(facts['checkpoint']).parent} kept no "
                         f"checkpoint at step {step} (remove its train.json to train again with it)")
    return snapshot["checkpoint"], snapshot["val_mae"]


def export_pairs(demos: str, out_dir: Path, latency_matching: bool) -> tuple[int, list]:
    """Training pairs of every episode of a demonstration corpus that passes the quality filters, with the
    generation's latency table or (latency_matching false) with no channel shifted: the batch of
    `lapdrake replay --export` (lapdrake.replay.replay_batch). Returns (written, skipped as (name, reason))."""
    from lapdrake.corpus.discover import episode_sources
    from lapdrake.replay import replay_batch

    report = replay_batch(episode_sources(demos), export=out_dir, progress=False,
                          table_of=None if latency_matching else _unmatched)
    return report.done, report.skipped


def train_task(spec: TrainSpec, num_threads: int = 1) -> dict:
    """Exports the pairs if needed and trains (resuming a stopped training); returns its facts."""
    from lapdrake.learning.config import PolicyConfig, config_from_yaml
    from lapdrake.learning.train import snapshot_path, train_policy

    t0 = time.perf_counter()
    out_dir = Path(spec.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    pairs = spec.corpus
    if spec.demos:
        pairs = str(out_dir / "pairs")
        written, skipped = export_pairs(spec.demos, Path(pairs), spec.latency_matching)
        if written == 0:
            raise SweepError(f"{spec.demos}: no episode exported ({len(skipped)} skipped)")
    config = config_from_yaml(spec.config_yaml, PolicyConfig)
    if config.train.num_threads == 0:
        config = dataclasses.replace(config, train=dataclasses.replace(config.train, num_threads=num_threads))
    result = train_policy(pairs, config, out_dir / "ckpt.pt", resume=True, progress=False, log=lambda _: None,
                          snapshot_steps=spec.snapshot_steps)
    lost = [k for k in spec.snapshot_steps if not snapshot_path(out_dir / "ckpt.pt", k).exists()]
    if lost:  # a training stopped before a cell asked for these steps resumed past them
        raise SweepError(f"{out_dir}: the training resumed past step(s) {', '.join(map(str, lost))} without "
                         "keeping them; remove its ckpt.pt to train again from step 0")
    snapshots = {str(k): {"checkpoint": str(snapshot_path(out_dir / "ckpt.pt", k)),
                          "val_mae": _checkpoint_val_mae(str(snapshot_path(out_dir / "ckpt.pt", k)))}
                 for k in spec.snapshot_steps}
    return {"checkpoint": str(out_dir / "ckpt.pt"), "val_mae": float(result.val_mae), "step": int(result.step),
            "snapshots": snapshots, "wall_s": time.perf_counter() - t0}


def _checkpoint_val_mae(path: str) -> float:
    """The last validation MAE a checkpoint recorded (NaN when it has none)."""
    from lapdrake.learning.policy import load_checkpoint

    try:
        history = load_checkpoint(path).get("history", {})
    except Exception:  # noqa: BLE001 - a checkpoint of another trainer: no MAE to report
        return float("nan")
    values = history.get("val_mae") or []
    return float(values[-1]) if values else float("nan")


@dataclasses.dataclass(frozen=True)
class PhaseSimSpec:
    """What a simulator-domain TCN task needs (phase_sim_task): the scenario its demonstrations are
    rendered in, the policy checkpoint whose encoder is frozen, the study's phase_sim, where to write."""

    key: str
    out_dir: str
    scenario: typing.Any
    encoder_checkpoint: str
    episodes: int
    first_seed: int
    duration_s: float
    steps: int
    pairs: str = ""   # phase_train demos: these training pairs, no demonstrations simulated


def phase_sim_spec(base: Scenario, cell: Cell, checkpoint: str, study: StudyConfig, out_dir: Path) -> PhaseSimSpec:
    """One TCN per (policy checkpoint, its episodes: the scenario and phase_sim, or the training pairs):
    cells that share them share it."""
    from lapdrake.evaluation.evaluate import describe

    ps = study.phase_sim
    duration = ps.duration_s or base.duration_s
    pairs = ""
    if cell.config.phase_train == "demos":   # the pairs the policy was trained on (train_task)
        pairs = cell.config.corpus if cell.config.corpus and not cell.config.demos else str(Path(checkpoint).parent / "pairs")
        source = json.dumps({"pairs": pairs, "checkpoint": str(checkpoint), "steps": ps.steps}, sort_keys=True)
    else:
        source = json.dumps({"scenario": describe(base, duration)["fingerprint"], "checkpoint": str(checkpoint),
                             **dataclasses.asdict(ps)}, sort_keys=True)
    key = hashlib.sha256(source.encode()).hexdigest()[:12]
    return PhaseSimSpec(key=key, out_dir=str(out_dir / "phase_tcn" / key), scenario=base,
                        encoder_checkpoint=str(checkpoint), episodes=ps.episodes, first_seed=ps.first_seed,
                        duration_s=duration, steps=ps.steps, pairs=pairs)


def phase_sim_task(spec: PhaseSimSpec) -> dict:
    """The simulator-domain TCN: `lapdrake demos` of the study's own scenario (its SimStation camera;
    resumed: an episode on disk is kept), `lapdrake replay --export` of them, then `lapdrake train-phase`
    on those pairs with the policy's encoder frozen. Returns its facts (phase.json)."""
    import shutil

    from lapdrake.demos import generate_demos
    from lapdrake.learning.dataset import episode_paths
    from lapdrake.learning.phase_tcn import train_phase

    t0 = time.perf_counter()
    out = Path(spec.out_dir)
    pairs = Path(spec.pairs) if spec.pairs else out / "pairs"
    if not spec.pairs:
        layout = "exvivo" if spec.scenario.rig.logger_generation == "exvivo" else "invivo"
        generate_demos(spec.scenario, out / "demos", spec.episodes, layout, spec.first_seed,
                       duration_s=spec.duration_s, progress=False, append=True)
        shutil.rmtree(pairs, ignore_errors=True)   # a stopped export is redone whole
        written, skipped = export_pairs(str(out / "demos"), pairs, latency_matching=True)
        if written < 2:
            raise SweepError(f"{out / 'demos'}: {written} episode(s) exported ({len(skipped)} skipped); the TCN "
                             "needs two (one held out)")
    written = len(episode_paths(pairs))
    result = train_phase(pairs, None, out / "phase.pt", encoder_checkpoint=spec.encoder_checkpoint,
                         steps=spec.steps or None, progress=False, log=lambda _: None)
    return {"phase_checkpoint": str(out / "phase.pt"), "source": "demos" if spec.pairs else "sim",
            "pairs": str(pairs), "demos": written, "val_accuracy": result.val_accuracy,
            "val_timing_mae": result.val_timing_mae, "encoder_checkpoint": spec.encoder_checkpoint,
            "wall_s": time.perf_counter() - t0}


# -------------------------------------------------------------------------------------------- evaluation

def _latency_table_file(out_dir: Path, scenario: Scenario) -> str:
    """A latency table file for the run-time compensator with no channel shifted (runtime_latency_matching: false)."""
    from lapdrake.latency import default_latency_table, load_latency_table, save_latency_table

    c = scenario.control
    table = load_latency_table(c.latency_table) if c.latency_table else \
        default_latency_table(scenario.rig.logger_generation)
    path = out_dir / f"latency_unmatched_{scenario.rig.logger_generation}.yaml"
    if not path.exists():
        save_latency_table(_unmatched(table), path)
    return str(path)


def run_settings(c: CellConfig) -> dict:
    """The scenario overrides (dotted keys) of a cell's run-time executor and controller settings."""
    overrides = {}
    if c.n_exec is not None:
        overrides["control.executor.n_exec"] = int(c.n_exec)
    for key in ("max_tip_speed_m_s", "max_tip_accel_m_s2", "max_roll_accel_rad_s2", "max_joint_accel_rad_s2",
                "instrument_clearance_m"):
        if getattr(c, key) is not None:
            overrides[f"control.rcm_ik.{key}"] = float(getattr(c, key))
    return overrides


def with_run_settings(s: Scenario, c: CellConfig) -> Scenario:
    """A copy of `s` with the cell's run-time executor and controller settings, checked by the scenario's
    own ranges: a cell cannot set what a scenario file cannot."""
    return s.with_overrides(run_settings(c))


def cell_scenario(base: Scenario, cell: Cell, checkpoint: str, out_dir: Path, loop: str | None = None,
                  phase_checkpoint: str | None = None) -> Scenario:
    """The scenario of `cell` with `checkpoint`, in `loop` (LOOPS; None: the cell's own latency_faithful).

    `latency_matching` never reaches here: it changes only how the training pairs were made, and the
    closed loop runs the deployed compensator in both cells (the paper's ablation). The run-time variant
    is its own factor, `runtime_latency_matching: false`: the compensator with no channel shifted.
    `phase_checkpoint` (a TCN this study trained, `phase_train: sim`) replaces the cell's own."""
    c = cell.config
    faithful = c.latency_faithful if loop is None else loop == "latency_faithful"
    phase = "tcn" if c.phase_train else c.phase
    s = configure(base, checkpoint, phase, phase_checkpoint or c.phase_checkpoint, faithful)
    overrides = run_settings(c)
    if c.baseline:
        overrides["control.baseline"] = c.baseline
        if c.baseline == "open_loop_replay":
            from lapdrake.evaluation.baselines import write_mean_demonstration
            path = out_dir / "cells" / cell.slug / "mean_demonstration.npz"
            if not path.exists():
                write_mean_demonstration(c.replay_pairs, path)
            overrides["control.replay_trajectory"] = str(path)
    if c.runtime_latency_matching is False:
        overrides["control.latency_table"] = _latency_table_file(out_dir, s)
    return s.with_overrides(overrides)


def grasp_depth_mm(episodes: list) -> float:
    """Mean cutting-jaw grasp depth over episodes (mm); NaN when no episode reports one."""
    depths = [e["grasp_depth_mm"]["right"] for e in episodes if "grasp_depth_mm" in e]
    return float(np.mean(depths)) if depths else float("nan")


def loop_record(summary: dict) -> dict:
    """One loop's column of a cell: its counts and intervals over the scored episodes
    (stats.scored_statistics), the simulator errors apart, and the closed-loop extras."""
    scored = [e for e in summary["episodes"] if not stats.is_simulator_error(e)]
    st = stats.scored_statistics(summary["episodes"])
    return {"n": st["n"], "episodes_run": st["episodes_run"], "counts": st["counts"], "wilson95": st["wilson95"],
            **stats.closed_loop_extras(scored), "peak_rcm_mm": stats.peak_rcm_mm(scored),
            "fingerprint": summary["protocol"]["fingerprint"]}


def cell_row(cell: Cell, summary: dict, val_mae: float, checkpoint: str, wall_s: float) -> dict:
    """A cell's row: its first loop's record (scored episodes; loop_record) with what the cell is."""
    scored = [e for e in summary["episodes"] if not stats.is_simulator_error(e)]
    record = loop_record(summary)
    return {"factor": cell.factor, "label": cell.label, "slug": cell.slug, "reference": cell.is_reference,
            "baseline": cell.config.baseline or "", **record, "val_mae": val_mae,
            "grasp_depth_mm": grasp_depth_mm(scored),
            "checkpoint": checkpoint, "episodes_missing": summary["protocol"]["seeds_missing"], "wall_s": wall_s}


@dataclasses.dataclass
class SweepResult:
    rows: list           # one per cell, the reference first
    kept: list           # cells already finished, not recomputed
    ran: list            # cells finished by this call
    failed: dict         # cell label -> one-line error
    tables: dict         # "md" | "csv" | "tex" -> path
    wall_s: float


def sweep(study: StudyConfig, out_dir, cluster: Cluster = Cluster(), progress: bool = True,
          log=print) -> SweepResult:
    """Runs (or resumes) every cell of `study` into `out_dir` and writes the tables."""
    from tqdm import tqdm

    from lapdrake.scenario import load_scenario

    problem = study_problem(study)
    if problem:
        raise SweepError(problem)
    out_dir = Path(out_dir).resolve()  # tasks may run in another working directory, or on another node
    out_dir.mkdir(parents=True, exist_ok=True)
    cells = resolve_cells(study)
    p = study.protocol
    base = load_scenario(study.scenario or None)
    if study.logger_generation:
        if study.logger_generation not in ("exvivo", "invivo"):
            raise SweepError(f"study.logger_generation {study.logger_generation!r}: expected exvivo or invivo")
        base = base.with_overrides({"rig.logger_generation": study.logger_generation})
    loops = list(study.loops)
    for cell in cells:  # before any training: a bad run-time setting would otherwise surface an hour later
        try:
            for faithful in ([loop == "latency_faithful" for loop in loops] or [cell.config.latency_faithful]):
                with_run_settings(configure(base, latency_faithful=faithful), cell.config)
        except (ScenarioError, EvaluationError) as e:
            raise SweepError(f"cell {cell.label!r}: {e}") from None
    r = study.resources
    train_res = Resources(num_cpus=r.train_cpus, num_gpus=r.train_gpus)
    eval_res = Resources(num_cpus=r.eval_cpus)
    checkpoints_dir = out_dir / "checkpoints"

    rows, kept, ran, failed = {}, [], [], {}
    waiting: dict = {}               # training key -> cells waiting for its checkpoint
    specs: dict = {}
    ready: list = []                 # (cell, checkpoint, val_mae)
    for cell in cells:
        marker = out_dir / "cells" / cell.slug / "cell.json"
        if marker.exists():
            rows[cell.slug] = json.loads(marker.read_text())
            kept.append(cell.label)
            continue
        if cell.config.checkpoint:
            ready.append((cell, cell.config.checkpoint, _checkpoint_val_mae(cell.config.checkpoint)))
            continue
        spec = train_spec(cell, checkpoints_dir)
        done = Path(spec.out_dir) / "train.json"
        if done.exists():
            ready.append((cell, *trained_checkpoint(cell, json.loads(done.read_text()))))
        else:
            specs[spec.key] = merge_specs(specs[spec.key], spec) if spec.key in specs else spec
            waiting.setdefault(spec.key, []).append(cell)
    for label in kept:
        log(f"cell {label!r}: finished earlier; kept")

    t0 = time.perf_counter()
    evaluations: dict = {}           # slug -> (cell, Evaluation, checkpoint, val_mae, started)
    phase_specs: dict = {}           # study-trained TCN key -> PhaseSimSpec (phase_train)
    phase_waiting: dict = {}         # its key -> (cell, checkpoint, val_mae) waiting for it
    in_flight: dict = {}             # slug -> episode tasks in flight
    total = len(specs) + sum(p.episodes for c in cells if c.slug not in rows) * len(loops or [None])
    with TaskPool(cluster) as pool, tqdm(total=total, unit="task", disable=not progress, mininterval=0.5,
                                         desc=f"sweep {study.name}") as bar:
        def finish_cell(slug):
            cell, evs, checkpoint, val_mae, started = evaluations.pop(slug)
            summaries = {loop: ev.finish(cluster, time.perf_counter() - started) for loop, ev in evs.items()}
            problems = [f"{loop + ' ' if loops else ''}seed {s}: {m}" for loop, ev in evs.items()
                        for s, m in sorted(ev.failed.items())]
            if problems:
                failed[cell.label] = "; ".join(problems)
                return
            row = cell_row(cell, next(iter(summaries.values())), val_mae, checkpoint, time.perf_counter() - started)
            if loops:
                row["loops"] = {loop: loop_record(summary) for loop, summary in summaries.items()}
            write_json_atomic(out_dir / "cells" / cell.slug / "cell.json", row)
            rows[slug] = row
            ran.append(cell.label)
            bar.write(f"cell {cell.label!r}: {stats_line(row)}")

        def start_cell(cell, checkpoint, val_mae):
            """Evaluates the cell, or first trains its simulator-domain TCN (phase_train: sim)."""
            if cell.config.phase_train not in PHASE_TRAIN:
                return start_evaluation(cell, checkpoint, val_mae, None)
            spec = phase_sim_spec(base, cell, checkpoint, study, out_dir)
            done = Path(spec.out_dir) / "phase.json"
            if done.exists():
                return start_evaluation(cell, checkpoint, val_mae, json.loads(done.read_text())["phase_checkpoint"])
            if spec.key not in phase_waiting:
                phase_specs[spec.key] = spec
                bar.total += 1
                pool.submit(("phase", spec.key, None), phase_sim_task, (spec,), eval_res)
            phase_waiting.setdefault(spec.key, []).append((cell, checkpoint, val_mae))

        def start_evaluation(cell, checkpoint, val_mae, phase_checkpoint):
            evs = {}
            try:
                for loop in loops or [None]:
                    scenario = cell_scenario(base, cell, checkpoint, out_dir, loop, phase_checkpoint)
                    evs[loop] = Evaluation.open(scenario, loop_dir(out_dir / "cells" / cell.slug, loop, loops),
                                                p.episodes, p.first_seed, p.duration_s)
            except (EvaluationError, ValueError) as e:
                failed[cell.label] = str(e)
                bar.update(p.episodes * len(loops or [None]))
                return
            evaluations[cell.slug] = (cell, evs, checkpoint, val_mae, time.perf_counter())
            in_flight[cell.slug] = 0
            for loop, ev in evs.items():
                bar.update(len(ev.kept))
                todo = ev.todo()
                in_flight[cell.slug] += len(todo)
                for seed in todo:
                    fn, args = ev.task(seed)
                    pool.submit(("episode", cell.slug, (loop, seed)), fn, args, eval_res)
            if not in_flight[cell.slug]:
                finish_cell(cell.slug)

        for key, spec in specs.items():
            pool.submit(("train", key, None), train_task, (spec, max(1, int(r.train_cpus))), train_res)
        for cell, checkpoint, val_mae in ready:
            start_cell(cell, checkpoint, val_mae)
        while pool.pending():
            (kind, key, seed), result = pool.next()
            bar.update(1)
            if kind == "phase":
                if isinstance(result, TaskFailed):
                    for cell, *_ in phase_waiting.pop(key):
                        failed[cell.label] = f"phase TCN training failed: {result.message}"
                        bar.update(p.episodes * len(loops or [None]))
                    continue
                write_json_atomic(Path(phase_specs[key].out_dir) / "phase.json", result)
                for cell, checkpoint, val_mae in phase_waiting.pop(key):
                    start_evaluation(cell, checkpoint, val_mae, result["phase_checkpoint"])
            elif kind == "train":
                if isinstance(result, TaskFailed):
                    for cell in waiting.pop(key):
                        failed[cell.label] = f"training failed: {result.message}"
                        bar.update(p.episodes)
                    continue
                write_json_atomic(Path(specs[key].out_dir) / "train.json", result)
                for cell in waiting.pop(key):
                    start_cell(cell, *trained_checkpoint(cell, result))
            else:
                cell, evs = evaluations[key][:2]
                loop, seed = seed
                evs[loop].record(seed, result)
                if isinstance(result, TaskFailed):
                    bar.write(f"cell {cell.label!r}{' ' + loop if loop else ''} seed {seed}: failed: {result.message}")
                in_flight[key] -= 1
                if in_flight[key] == 0:
                    finish_cell(key)
    wall = time.perf_counter() - t0
    ordered = [rows[c.slug] for c in cells if c.slug in rows]
    tables = write_tables(ordered, out_dir, study)
    return SweepResult(rows=ordered, kept=kept, ran=ran, failed=failed, tables=tables, wall_s=wall)


# ------------------------------------------------------------------------------------------------ tables

# The counts every table carries with a Wilson interval and Fisher's p against the reference row.
TESTED = ("trocar_violation", "full_approach", "governor_abort")


def _pct(k, n):
    return f"{100 * k / n:.0f}%" if n else "—"


def _k(row, name) -> int:
    return int(row["counts"].get(name, 0))  # rows written before a count existed have none of it


def _ci(row, name):
    lo, hi = stats.wilson_interval(_k(row, name), row["n"])
    return f"[{100 * lo:.0f}–{100 * hi:.0f}]"


def _p(row, ref, name):
    if row is ref or ref is None or not row["n"] or not ref["n"]:
        return None
    return stats.fisher_p(_k(row, name), row["n"], _k(ref, name), ref["n"])


def _errors(row) -> int:
    return _k(row, "simulator_error")


def _run(row) -> int:
    return int(row.get("episodes_run", row["n"]))  # a row written before: its n was every episode


def _peak(row) -> dict:
    """The row's peak RCM (max and 95th percentile over episodes of the larger arm; stats.peak_rcm_mm);
    a row written before the percentile existed has its max alone."""
    if "peak_rcm_mm" in row:
        return row["peak_rcm_mm"]
    arms = row.get("max_rcm_error_mm") or {}
    return {"max": max(arms.values()) if arms else float("nan"), "p95": float("nan")}


def _mm(value, dash="—") -> str:
    return dash if value is None or not np.isfinite(value) else f"{value:.2f}"


def _mae(row) -> str:
    v = row.get("val_mae")
    return "—" if v is None or not np.isfinite(v) else f"{v:.3f}"


def stats_line(row) -> str:
    n, c = row["n"], row["counts"]
    errors = f", {_errors(row)} stopped by a simulator error" if _errors(row) else ""
    return (f"violations {c['trocar_violation']}/{n}, lift {c['lift']}/{n}, full approach "
            f"{c['full_approach']}/{n}, governor aborts {_k(row, 'governor_abort')}/{n}, peak RCM "
            f"{_mm(_peak(row)['max'])} mm, val MAE {_mae(row)}{errors}")


def table_rows(rows: list) -> list[dict]:
    """Table 2's rows: per factor an italic header, the reference, then the factor's cells; each with the
    Fisher p of its violations, full approach, lift and governor aborts against the reference (on the
    scored episodes of both)."""
    ref = next((r for r in rows if r["reference"]), None)
    out = []
    factors = list(dict.fromkeys(r["factor"] for r in rows if not r["reference"]))
    groups = [(f, [r for r in rows if r["factor"] == f]) for f in factors] if factors else [("", [])]
    for factor, members in groups:
        out.append({"header": factor})
        for row in ([ref] if ref else []) + members:
            out.append({"row": row, "p_violation": _p(row, ref, "trocar_violation"),
                        "p_full_approach": _p(row, ref, "full_approach"), "p_lift": _p(row, ref, "lift"),
                        "p_governor_abort": _p(row, ref, "governor_abort")})
    return out


# ------------------------------------------------------------------------ offline error vs closed loop

CORRELATED = ("trocar_violation", "governor_abort")


def _loop_view(row: dict, loop: str | None) -> dict | None:
    """The row's record in `loop` (None: the row's own columns)."""
    if loop is None:
        return row
    return (row.get("loops") or {}).get(loop)


def spearman_with_ci(x, y, confidence: float = stats.CONFIDENCE) -> dict | None:
    """Spearman's ρ of x and y with scipy's p (two-sided) and a Fisher-z confidence interval with
    Fieller, Hartley & Pearson's (1957) standard error for Spearman's ρ, sqrt(1.06 / (n − 3)) — the
    interval needs n ≥ 4 (None below). None when ρ is undefined (under 3 points, or x or y constant)."""
    import math

    from scipy.stats import norm, spearmanr

    n = len(x)
    if n < 3 or len(set(x)) < 2 or len(set(y)) < 2:
        return None
    result = spearmanr(x, y)
    rho, p = float(result.statistic), float(result.pvalue)
    ci = None
    if n >= 4:
        z = math.atanh(max(-0.999999, min(0.999999, rho)))
        half = norm.ppf(0.5 + confidence / 2) * math.sqrt(1.06 / (n - 3))
        ci = [math.tanh(z - half), math.tanh(z + half)]
    return {"rho": rho, "p": p, "ci95": ci, "rows": n}


def mae_correlations(rows: list) -> dict:
    """The offline-vs-closed-loop result: across the policy rows (blind rows left out: their actions are
    not the checkpoint's), Spearman's ρ of validation MAE against the violation rate and against the
    governor-abort rate, per loop (the row's own columns as "row", each of the study's loops by name),
    each with its p and a 95 % interval (spearman_with_ci); an entry is None where ρ is undefined."""
    import math

    loops = next((list(r["loops"]) for r in rows if r.get("loops")), [])
    out = {"method": "Spearman rank correlation across rows; 95 % CI by Fisher z with the 1.06/(n-3) variance "
                     "of Fieller et al. (1957); p two-sided (scipy.stats.spearmanr); blind rows excluded",
           "loops": {}}
    for loop in [None, *loops]:
        entry = {}
        for name in CORRELATED:
            points = [(r["val_mae"], _k(v, name) / v["n"]) for r in rows
                      if not r.get("baseline") and r.get("val_mae") is not None and math.isfinite(r["val_mae"])
                      for v in [_loop_view(r, loop)] if v and v["n"]]
            entry[name] = spearman_with_ci([m for m, _ in points], [k for _, k in points])
        out["loops"][loop or "row"] = entry
    return out


def mae_violation_correlation(rows: list) -> dict | None:
    """Spearman's ρ of offline validation MAE with the closed-loop violation rate across the rows' own
    columns (the paper's anti-correlation: lower MAE, more violations); None when undefined."""
    return mae_correlations(rows)["loops"]["row"]["trocar_violation"]


def _fmt_p(p):
    return "" if p is None else (f"{p:.2g}" if p >= 0.001 else f"{p:.1e}")


def _fmt_corr(c) -> str:
    ci = f", 95% CI [{c['ci95'][0]:.2f}, {c['ci95'][1]:.2f}]" if c["ci95"] else ""
    return f"ρ = {c['rho']:.2f}{ci}, p = {_fmt_p(c['p'])}, {c['rows']} rows"


def write_mae_scatter(rows: list, path: Path) -> Path | None:
    """MAE against violation rate, one labelled point per policy row (per loop a marker); None (and no
    file) when no row has a finite MAE."""
    import math

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from lapdrake.atomic_files import replacing

    loops = next((list(r["loops"]) for r in rows if r.get("loops")), [None])
    policy = [r for r in rows if not r.get("baseline") and r.get("val_mae") is not None
              and math.isfinite(r["val_mae"]) and r["n"]]
    if not policy:
        return None
    fig, ax = plt.subplots(figsize=(7, 5), dpi=100)
    for i, loop in enumerate(loops):
        points = [(r, v) for r in policy for v in [_loop_view(r, loop)] if v and v["n"]]
        xs = [r["val_mae"] for r, _ in points]
        ys = [100 * _k(v, "trocar_violation") / v["n"] for _, v in points]
        ax.scatter(xs, ys, marker="os^"[i % 3], color=f"C{i}", label=loop or "rows")
        for (r, _), x, y in zip(points, xs, ys):
            ax.annotate(r["label"], (x, y), textcoords="offset points", xytext=(4, 3), fontsize=7)
    corr = mae_correlations(rows)["loops"]
    title = "\n".join(f"{loop}: Spearman {_fmt_corr(c['trocar_violation'])}" for loop, c in corr.items()
                      if c["trocar_violation"] and (loop != "row" or loops == [None]))
    ax.set_xlabel("validation action MAE (normalised)")
    ax.set_ylabel("trocar violations (% of scored episodes)")
    ax.set_title(title or "Spearman ρ undefined (too few rows or no variation)", fontsize=8)
    if loops != [None]:
        ax.legend()
    fig.tight_layout()
    with replacing(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------------------- Markdown

def _depth(row: dict) -> str:
    d = row.get("grasp_depth_mm", float("nan"))
    return "—" if d is None or not np.isfinite(d) else f"{d:.1f}"


MD_HEAD = ("| Configs | n | Sim. errors | Trocar violation ↓ [95% CI] | Lift ↑ | Full approach ↑ [95% CI] "
           "| Governor aborts ↓ [95% CI] | Peak RCM max / p95 (mm) ↓ | Grasp depth (mm) ↑ | MAE ↓ "
           "| p (violation) | p (full approach) | p (governor abort) |")


def markdown_table(rows: list, study_name: str = "") -> str:
    head = MD_HEAD + "\n|" + "---|" * 13 + "\n"
    lines = []
    for entry in table_rows(rows):
        if "header" in entry:
            if entry["header"]:
                lines.append(f"| *{markdown_cell(entry['header'])}* |" + " |" * 12)
            continue
        r, n, c = entry["row"], entry["row"]["n"], entry["row"]["counts"]
        label = f"**{markdown_cell(r['label'])}** (reference)" if r["reference"] else markdown_cell(r["label"])
        peak = _peak(r)
        lines.append(f"| {label} | {n} | {_errors(r)} | {_pct(c['trocar_violation'], n)} {_ci(r, 'trocar_violation')} "
                     f"| {_pct(c['lift'], n)} | {_pct(c['full_approach'], n)} {_ci(r, 'full_approach')} "
                     f"| {_pct(_k(r, 'governor_abort'), n)} {_ci(r, 'governor_abort')} "
                     f"| {_mm(peak['max'])} / {_mm(peak['p95'])} "
                     f"| {_depth(r)} | {_mae(r)} | {_fmt_p(entry['p_violation'])} "
                     f"| {_fmt_p(entry['p_full_approach'])} | {_fmt_p(entry['p_governor_abort'])} |")
    title = f"{study_name}: " if study_name else ""
    n_eps = max((_run(r) for r in rows), default=0)
    extras = [r for r in rows if "max_rcm_error_mm" in r]
    if extras:  # rows written before these fields have none
        lines += ["", f"| Configs | Cut ↑ | Peak RCM ≤ {stats.RCM_TARGET_MM} mm ↑ | Peak RCM left / right (mm) ↓ "
                  "| Energy, jaw open (s) ↓ |", "|---|---|---|---|---|"]
        for r in extras:
            n, c = r["n"], r["counts"]
            lines.append(f"| {markdown_cell(r['label'])} | {_pct(c['cut'], n)} | {r['rcm_within_target']}/{n} "
                         f"| {_mm(r['max_rcm_error_mm']['left'])} / {_mm(r['max_rcm_error_mm']['right'])} "
                         f"| {_mm(r['energy_with_jaw_open_s'])} |")
    lines += loops_table(rows)
    note = (f"\n{title}{n_eps} episodes per configuration; n counts the scored ones (an episode that stopped "
            "inside the simulator is its own column, never a failure). Lift and full approach count "
            "violation-free episodes; governor aborts: either arm's SafetyGovernor latched ABORT; peak RCM: "
            "per episode the larger of the two arms, then the max and 95th percentile over episodes. Wilson "
            "95 % intervals; Fisher's exact p (two-sided) against the reference, on scored episodes.\n")
    corr = mae_correlations(rows)["loops"]
    for loop, entry in corr.items():
        if loop == "row" and len(corr) > 1:
            continue  # the first loop's, said under its name
        for name, c in entry.items():
            if c:
                what = "violation" if name == "trocar_violation" else "governor-abort"
                where = "" if loop == "row" else f" ({loop})"
                note += f"Validation MAE against {what} rate across rows{where}: Spearman {_fmt_corr(c)}.\n"
    return head + "\n".join(lines) + "\n" + note


def loops_table(rows: list) -> list:
    """Markdown lines of each row in every loop of the study (`loops`), side by side on the same seeds,
    with Fisher's p of the full approach in the second loop against the first; [] without loops."""
    looped = [r for r in rows if r.get("loops")]
    if not looped:
        return []
    names = list(looped[0]["loops"])
    head = "| Configs | " + " | ".join(f"n, {n} | Full approach, {n} ↑ [95% CI] | Cut, {n} ↑ | Violations, {n} ↓ "
                                     f"| Governor aborts, {n} ↓ | Peak RCM max / p95, {n} (mm) ↓" for n in names)
    cols = 1 + 6 * len(names)
    if len(names) == 2:
        head += f" | p ({names[1]} vs {names[0]})"
        cols += 1
    out = ["", head + " |", "|" + "---|" * cols]
    for r in looped:
        cells = []
        for name in names:
            loop = r["loops"][name]
            n, c = loop["n"], loop["counts"]
            peak = _peak(loop)
            errors = f" (+{_errors(loop)} sim. error)" if _errors(loop) else ""
            cells.append(f"{n}{errors} | {_pct(c['full_approach'], n)} {_ci(loop, 'full_approach')} "
                         f"| {_pct(c['cut'], n)} | {c['trocar_violation']}/{n} | {_k(loop, 'governor_abort')}/{n} "
                         f"| {_mm(peak['max'])} / {_mm(peak['p95'])}")
        line = f"| {markdown_cell(r['label'])} | " + " | ".join(cells)
        if len(names) == 2:
            a, b = (r["loops"][name] for name in names)
            line += " | " + _fmt_p(_p(b, a, "full_approach"))
        out.append(line + " |")
    return out


# --------------------------------------------------------------------------------------------------- CSV

CSV_FIELDS = ("factor", "label", "reference", "baseline", "n", "episodes_run", "simulator_error",
              "trocar_violation", "violation_rate", "violation_ci_low", "violation_ci_high", "lift", "lift_rate",
              "at_site", "jaw_on_tissue", "cut", "full_approach", "full_approach_rate", "full_approach_ci_low",
              "full_approach_ci_high", "governor_abort", "governor_abort_rate", "governor_abort_ci_low",
              "governor_abort_ci_high", "peak_rcm_max_mm", "peak_rcm_p95_mm", "grasp_depth_mm", "val_mae",
              "p_violation", "p_full_approach", "p_lift", "p_governor_abort", "checkpoint", "wall_s")
LOOP_CSV = ("n", "simulator_error", "full_approach", "cut", "trocar_violation", "governor_abort",
            "peak_rcm_max_mm", "peak_rcm_p95_mm")


def _loop_csv(loop: dict, key: str):
    if key == "n":
        return loop["n"]
    if key.startswith("peak_rcm_"):
        return _peak(loop)["max" if key == "peak_rcm_max_mm" else "p95"]
    return _k(loop, key)


def csv_table(rows: list) -> str:
    buf = io.StringIO()
    names = next((list(r["loops"]) for r in rows if r.get("loops")), [])
    loop_fields = tuple(f"{n}_{k}" for n in names for k in LOOP_CSV)
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS + loop_fields, lineterminator="\n")
    w.writeheader()

    def blank(p):
        return "" if p is None else p

    for entry in table_rows(rows):
        if "header" in entry:
            continue
        r, n, c = entry["row"], entry["row"]["n"], entry["row"]["counts"]
        ci = {name: stats.wilson_interval(_k(r, name), n) for name in TESTED}
        rate = (lambda k: k / n) if n else (lambda k: "")
        w.writerow({key: csv_cell(value) for key, value in {  # a label never reaches a spreadsheet as a formula
            "factor": r["factor"], "label": r["label"], "reference": r["reference"],
            "baseline": r.get("baseline", ""), "n": n, "episodes_run": _run(r), "simulator_error": _errors(r),
            "trocar_violation": c["trocar_violation"], "violation_rate": rate(c["trocar_violation"]),
            "violation_ci_low": ci["trocar_violation"][0], "violation_ci_high": ci["trocar_violation"][1],
            "lift": c["lift"], "lift_rate": rate(c["lift"]), "at_site": c["at_site"],
            "jaw_on_tissue": c["jaw_on_tissue"], "cut": c["cut"], "full_approach": c["full_approach"],
            "full_approach_rate": rate(c["full_approach"]),
            "full_approach_ci_low": ci["full_approach"][0], "full_approach_ci_high": ci["full_approach"][1],
            "governor_abort": _k(r, "governor_abort"), "governor_abort_rate": rate(_k(r, "governor_abort")),
            "governor_abort_ci_low": ci["governor_abort"][0], "governor_abort_ci_high": ci["governor_abort"][1],
            "peak_rcm_max_mm": _peak(r)["max"], "peak_rcm_p95_mm": _peak(r)["p95"],
            "grasp_depth_mm": r.get("grasp_depth_mm", ""), "val_mae": r["val_mae"],
            "p_violation": blank(entry["p_violation"]), "p_full_approach": blank(entry["p_full_approach"]),
            "p_lift": blank(entry["p_lift"]), "p_governor_abort": blank(entry["p_governor_abort"]),
            "checkpoint": r["checkpoint"], "wall_s": f"{r['wall_s']:.1f}",
            **{f"{name}_{k}": _loop_csv(loop, k) for name, loop in (r.get("loops") or {}).items() for k in LOOP_CSV},
        }.items()})
    return buf.getvalue()


# ------------------------------------------------------------------------------------------------- LaTeX

def _tex(text: str) -> str:
    """Every LaTeX special of a quoted label or header as text (a label `\\input{x}` prints, never runs)."""
    return latex_text(text)


def latex_table(rows: list, study_name: str = "") -> str:
    """A booktabs tabular in Table 2's layout with the safety columns (the reference row bold);
    `\\usepackage{booktabs}`."""
    cols = 13
    lines = [r"\begin{tabular}{@{}l r r l r l l c r r r r r@{}}", r"\toprule",
             r" & & & & \multicolumn{2}{c}{Progress, violation-free episodes} & Governor & Peak RCM (mm) & Grasp & "
             r"& \multicolumn{3}{c}{Fisher $p$ vs.\ reference} \\",
             r"\cmidrule(lr){5-6}\cmidrule(lr){11-13}",
             r"Configs & $n$ & Sim.\ errors & Trocar violation $\downarrow$ [95\% CI] & Lift $\uparrow$ & "
             r"Full approach $\uparrow$ [95\% CI] & aborts $\downarrow$ [95\% CI] & max / p95 $\downarrow$ & "
             r"depth (mm) $\uparrow$ & MAE $\downarrow$ & violation & full approach & abort \\", r"\midrule"]
    first = True

    def ci(r, name):
        return _ci(r, name).replace("–", "--")

    for entry in table_rows(rows):
        if "header" in entry:
            if entry["header"]:
                if not first:
                    lines.append(r"\midrule")
                lines.append(rf"\multicolumn{{{cols}}}{{@{{}}l}}{{\textit{{" + _tex(entry["header"]) + r"}} \\")
            first = False
            continue
        r, n, c = entry["row"], entry["row"]["n"], entry["row"]["counts"]
        label = r"\textbf{" + _tex(r["label"]) + "}" if r["reference"] else _tex(r["label"])
        peak = _peak(r)
        lines.append(f"{label} & {n} & {_errors(r)} & {_tex(_pct(c['trocar_violation'], n))} {ci(r, 'trocar_violation')} & "
                     f"{_tex(_pct(c['lift'], n))} & {_tex(_pct(c['full_approach'], n))} {ci(r, 'full_approach')} & "
                     f"{_tex(_pct(_k(r, 'governor_abort'), n))} {ci(r, 'governor_abort')} & "
                     f"{_mm(peak['max'], '---')} / {_mm(peak['p95'], '---')} & "
                     f"{_tex(_depth(r)).replace('—', '---')} & {_mae(r).replace('—', '---')} & "
                     f"{_fmt_p(entry['p_violation'])} & {_fmt_p(entry['p_full_approach'])} & "
                     f"{_fmt_p(entry['p_governor_abort'])} \\\\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    n_eps = max((_run(r) for r in rows), default=0)
    caption = (f"% {_tex(' '.join(str(study_name).split()))}: {n_eps} episodes per configuration, $n$ the scored "
               "ones; peak RCM per episode the larger arm; generated by lapdrake sweep\n")
    return caption + "\n".join(lines) + "\n"


# ------------------------------------------------------------------------------------------- the outputs

def study_record(rows: list, out_dir: Path, study: StudyConfig) -> dict:
    """The study JSON: the study as run, every row with its episodes (read from each loop's
    summary.json), and the offline-vs-closed-loop correlations."""
    loops = list(study.loops)
    out_rows = []
    for r in rows:
        row = dict(r)
        cell_dir = out_dir / "cells" / r["slug"]
        for loop in loops or [None]:
            summary = loop_dir(cell_dir, loop, loops) / "summary.json"
            episodes = json.loads(summary.read_text())["episodes"] if summary.exists() else []
            if loop is None or loop == (loops[0] if loops else None):
                row["episodes"] = episodes
            if loop is not None and row.get("loops"):
                row["loops"] = {**row["loops"], loop: {**row["loops"][loop], "episodes": episodes}}
        out_rows.append(row)
    return {"study": dataclasses.asdict(study), "rows": out_rows, "mae_correlation": mae_correlations(rows)}


def write_tables(rows: list, out_dir: Path, study: StudyConfig) -> dict:
    """table.md, table.csv, table.tex, study.json and (with a finite MAE) mae_scatter.png in `out_dir`."""
    out = {}
    if not rows:
        return out
    for ext, text in (("md", markdown_table(rows, study.name)), ("csv", csv_table(rows)),
                      ("tex", latex_table(rows, study.name))):
        out[ext] = write_text_atomically(out_dir / f"table.{ext}", text)
    write_json_atomic(out_dir / "study.json", study_record(rows, out_dir, study))
    out["json"] = out_dir / "study.json"
    scatter = write_mae_scatter(rows, out_dir / "mae_scatter.png")
    if scatter:
        out["png"] = scatter
    return out
