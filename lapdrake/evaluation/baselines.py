"""The protocol's cells: the policy in the instant and the latency-faithful loop, and two blind rows.

A policy that scores on the protocol may do so from sight or from memory: in a scene that barely varies,
the phase clock alone can carry the task. Two baseline rows, on the same seeds as the policy's, tell
the two apart (issue 21):

- `blind_image`: the same policy, its endoscope frames frozen at the episode's first
  (lapdrake.systems.control.held_endoscope_frame: why the first and not a constant frame);
- `open_loop_replay`: no policy at all: the mean demonstration of a pairs folder, per phase and fraction
  of phase elapsed (`mean_demonstration`), replayed on the oracle phase clock through the same
  ChunkExecutor, IK and governor (lapdrake.systems.control.mean_demonstration_replay).

    cell               loop                    driver
    instant            instant                 the policy
    latency_faithful   FR3 85 + 205 ms, the    the policy
                       measured inference
    blind_image        instant                 the policy, image held at the first frame
    open_loop_replay   instant                 the mean demonstration on the oracle clock

`configure_cell(scenario, cell, policy, ...)` makes a cell's scenario; both blind rows keep the
policy's checkpoint in the scenario, so the oracle phase runs on the same clock (the checkpoint's
corpus phase durations, builder.oracle_phase_durations) and the fingerprint names what they are the
baseline of.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lapdrake.contract import ACTION_NAMES, CHUNK_LENGTH, PHASES

CELLS = ("instant", "latency_faithful", "blind_image", "open_loop_replay")
BASELINES = ("blind_image", "open_loop_replay")
# Fraction bins per phase: 20 bins of a ~3 s phase are 0.15 s each, about one and a half policy steps.
DEFAULT_BINS = 20


def mean_demonstration(pairs_dir, bins: int = DEFAULT_BINS):
    """The MeanDemonstrationTable of the exported episodes under `pairs_dir` (`lapdrake replay --export`):
    for each phase and fraction bin, the mean of the valid samples' action chunks there. A bin no sample
    fell in takes the nearest filled bin of its phase; a phase with no sample at all is a ValueError."""
    from lapdrake.learning.dataset import episode_paths
    from lapdrake.systems.control.mean_demonstration_replay import MeanDemonstrationTable

    if bins < 1:
        raise ValueError(f"bins {bins} must be at least 1")
    shape = (len(PHASES), bins)
    sums = np.zeros(shape + (CHUNK_LENGTH, len(ACTION_NAMES)))
    counts = np.zeros(shape, int)
    for path in episode_paths(pairs_dir):
        with np.load(path, allow_pickle=False) as data:
            names = tuple(str(n) for n in data["action_names"])
            if names != tuple(ACTION_NAMES):
                raise ValueError(f"{path}: action_names {names} differ from the contract's")
            actions = np.asarray(data["actions"], float).reshape(-1, CHUNK_LENGTH, len(ACTION_NAMES))
            phase = np.asarray(data["phase"]).astype(int).reshape(-1)
            fraction = np.asarray(data["phase_fraction"], float).reshape(-1)
            valid = np.asarray(data["valid"], bool).reshape(-1) if "valid" in data.files else np.ones(len(phase), bool)
        valid &= np.isfinite(actions).all((1, 2)) & np.isfinite(fraction) & (phase >= 0) & (phase < len(PHASES))
        b = np.clip(np.floor(fraction[valid] * bins).astype(int), 0, bins - 1)
        np.add.at(sums, (phase[valid], b), actions[valid])
        np.add.at(counts, (phase[valid], b), 1)
    chunks = np.zeros_like(sums)
    for p in range(len(PHASES)):
        filled = np.flatnonzero(counts[p])
        if not len(filled):
            raise ValueError(f"{pairs_dir}: no valid sample in phase {PHASES[p]!r}: no mean demonstration")
        for b in range(bins):
            src = b if counts[p, b] else filled[np.argmin(np.abs(filled - b))]
            chunks[p, b] = sums[p, src] / counts[p, src]
    return MeanDemonstrationTable(chunks, counts)


def write_mean_demonstration(pairs_dir, path, bins: int = DEFAULT_BINS) -> Path:
    """Writes the mean demonstration of `pairs_dir` to `path` (.npz) and returns the path."""
    from lapdrake.atomic_files import replacing

    table = mean_demonstration(pairs_dir, bins)
    with replacing(path) as tmp:
        with open(tmp, "wb") as f:
            table.save(f)
    return Path(path)


def configure_cell(scenario, cell: str, policy: str, replay_trajectory: str | None = None, phase: str | None = None):
    """A copy of `scenario` for the protocol's `cell` (CELLS) of the checkpoint `policy`;
    `replay_trajectory` (a mean demonstration .npz, `write_mean_demonstration`) for open_loop_replay."""
    from lapdrake.evaluation.evaluate import EvaluationError, configure

    if cell not in CELLS:
        raise EvaluationError(f"--cell {cell!r}: expected one of {', '.join(CELLS)}")
    if not policy:
        raise EvaluationError(f"--cell {cell}: needs --policy CKPT (the cells are a policy's; the blind rows "
                              "run on its oracle phase clock)")
    s = configure(scenario, policy, phase, latency_faithful=(cell == "latency_faithful"))
    overrides = {"control.baseline": cell if cell in BASELINES else ""}
    if cell == "open_loop_replay":
        if not replay_trajectory or not Path(replay_trajectory).is_file():
            raise EvaluationError("--cell open_loop_replay needs --replay-pairs DIR (the demonstrations whose "
                                  "mean it replays)")
        overrides["control.replay_trajectory"] = str(Path(replay_trajectory).resolve())
    return s.with_overrides(overrides)
