"""Training loop of the diffusion policy: seeded, resumable, checkpoints that run alone.

`train_policy` is what `lapdrake train` calls. Its checkpoint (a `torch.save` dict, written atomically)
holds the config YAML, the raw and EMA weights (normaliser included), optimiser, LR schedule, step, the
torch / numpy RNG states, the loss history, `phase_durations_s` (the median phase durations of its
training episodes, the clock the simulator's oracle phase then runs on) and `train_wall_s` with
`train_device` (the wall time spent training, summed over resumes: what the model card reports), so
`--resume` continues the same run bit for bit on CPU (batches are drawn from a numpy generator whose
state is saved; augmentation and noise use torch's global RNG, also saved). A loss-curve PNG is written
beside it.

LR: linear warm-up over `warmup_steps`, then cosine from `lr` to 0.1 `lr` at `steps`. On CUDA the forward
pass runs under bf16 autocast when `train.amp`.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import random
import time
import typing

import numpy as np
import torch

from lapdrake.learning.config import PolicyConfig, config_from_yaml, config_to_yaml
from lapdrake.learning.dataset import (Normalizer, WindowDataset, episode_paths, load_episodes_reporting,
                                       split_train_val)
from lapdrake.learning.diffusion import Ema
from lapdrake.learning.policy import CHECKPOINT_FORMAT, DiffusionPolicy, load_checkpoint
from lapdrake.atomic_files import replacing
from lapdrake.phases import corpus_phase_durations, phase_durations_from_channels


@dataclasses.dataclass
class TrainResult:
    checkpoint: pathlib.Path
    loss_curve: pathlib.Path
    step: int
    final_loss: float
    val_mae: float
    seconds: float
    train_episodes: int
    val_episodes: int


def loss_curve_path(checkpoint: str | os.PathLike) -> pathlib.Path:
    checkpoint = pathlib.Path(checkpoint)
    return checkpoint.with_name(checkpoint.stem + ".loss.png")


def snapshot_path(checkpoint: str | os.PathLike, step: int) -> pathlib.Path:
    """Where `train_policy(..., snapshot_steps=[step])` keeps the checkpoint of that step of the run."""
    checkpoint = pathlib.Path(checkpoint)
    return checkpoint.with_name(f"{checkpoint.stem}_step{int(step):06d}{checkpoint.suffix}")


def lr_factor(step: int, warmup_steps: int, total_steps: int) -> float:
    if step < warmup_steps:
        return (step + 1) / warmup_steps
    progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
    return 0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * progress))


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


@torch.no_grad()
def validation_mae(policy: DiffusionPolicy, dataset: WindowDataset, max_windows: int, seed: int = 0,
                   batch_size: int = 32) -> dict:
    """Action MAE on up to `max_windows` evenly spaced held-out windows, DDIM-sampled with a fixed seed.

    `mae` is in normalised action units (the [-1, 1] range of min/max normalisation); `mae_per_dim`
    in the actions' own units (m, rad, aperture, energy).
    """
    policy.eval()
    items = np.unique(np.linspace(0, len(dataset) - 1, min(max_windows, len(dataset))).round().astype(int))
    generator = torch.Generator().manual_seed(seed)
    errors_n, errors = [], []
    norm = policy.normalizer
    for start in range(0, len(items), batch_size):
        batch = dataset.batch(items[start:start + batch_size])
        predicted = policy.predict_actions(batch["images"], batch["obs"], batch["phase"], batch["timing"],
                                           generator)
        truth = batch["actions"].float().to(predicted.device)
        errors.append((predicted - truth).abs().cpu())
        errors_n.append((norm.normalize("actions", predicted) - norm.normalize("actions", truth)).abs().cpu())
    errors_n, errors = torch.cat(errors_n), torch.cat(errors)
    return {"mae": float(errors_n.mean()), "mae_per_dim": errors.mean((0, 1)).tolist()}


def write_loss_curve(path: pathlib.Path, history: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4), dpi=100)
    steps, losses = np.asarray(history["step"]), np.asarray(history["loss"])
    if len(losses):
        ax.plot(steps, losses, color="0.75", lw=0.8, label="loss")
        window = max(1, len(losses) // 50)
        smooth = np.convolve(losses, np.ones(window) / window, mode="valid")
        ax.plot(steps[window - 1:], smooth, color="C0", label=f"loss ({window}-step mean)")
        ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("DDPM epsilon MSE")
    if history["val_step"]:
        twin = ax.twinx()
        twin.plot(history["val_step"], history["val_mae"], "o-", color="C3", label="val action MAE")
        twin.set_ylabel("validation action MAE (normalised)")
        twin.legend(loc="upper center")
    ax.legend(loc="upper right")
    ax.set_title(path.stem.replace(".loss", ""))
    fig.tight_layout()
    with replacing(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)


def _save(path: pathlib.Path, payload: dict) -> None:
    with replacing(path) as tmp:
        torch.save(payload, tmp)


def train_policy(data_dir: str | os.PathLike, config: typing.Optional[PolicyConfig], out_path: str | os.PathLike,
                 steps: typing.Optional[int] = None, resume: bool = False, progress: bool = True,
                 device: typing.Optional[str] = None, stop_at_step: typing.Optional[int] = None,
                 snapshot_steps: typing.Sequence[int] = (),
                 log: typing.Callable[[str], None] = print) -> TrainResult:
    """Trains (or, with `resume`, continues) a policy on the episodes under `data_dir`.

    steps: total optimiser steps (overrides `config.train.steps`); the LR schedule spans them.
    stop_at_step: stop (and checkpoint) early at this step, as an interruption would; for tests.
    snapshot_steps: steps (below the total) at which a complete checkpoint of this run is also kept, at
      `snapshot_path(out_path, step)`, validated at that step (its history's last `val_mae` is that
      step's): the intermediate checkpoints of one run, usable as policies, without retraining.
    """
    out_path = pathlib.Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    checkpoint = None
    if resume and out_path.exists():
        checkpoint = load_checkpoint(out_path)
        saved = config_from_yaml(checkpoint["config_yaml"], PolicyConfig)
        if config is not None and config_to_yaml(dataclasses.replace(config, train=saved.train)) != \
                config_to_yaml(saved):
            log("resume: the given config differs from the checkpoint's; continuing with the checkpoint's")
        config = saved
    config = config or PolicyConfig()
    if steps is not None:
        config = dataclasses.replace(config, train=dataclasses.replace(config.train, steps=int(steps)))
    tc = config.train
    if tc.num_threads > 0:
        torch.set_num_threads(tc.num_threads)
    device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
    seed_everything(tc.seed)

    paths = episode_paths(data_dir)
    train_paths, val_paths = split_train_val(paths, config.data.val_fraction)
    # One bad episode is a verdict (skipped, named, kept in the checkpoint's data report), not the end.
    train_episodes, skipped = load_episodes_reporting(train_paths, config.data)
    val_episodes, val_skipped = load_episodes_reporting(val_paths, config.data)
    skipped += [s for s in val_skipped if s not in skipped]
    for path, reason in skipped:
        log(f"skipped {path}: {reason}")
    if not train_episodes:
        first = f" (first: {skipped[0][0]}: {skipped[0][1]})" if skipped else ""
        raise ValueError(f"{data_dir}: no readable training episode with a valid row{first}")
    if not val_episodes:
        log("no readable validation episode: validating on the training episodes")
        val_episodes = train_episodes
    data_report = {"episodes": len(paths), "train": [e.name for e in train_episodes],
                   "validation": [e.name for e in val_episodes], "skipped": [list(s) for s in skipped]}
    train_set, val_set = WindowDataset(train_episodes, config.data), WindowDataset(val_episodes, config.data)
    if len(train_set) == 0:
        raise ValueError(f"{data_dir}: no valid training windows")
    # The phase clock this policy is shown; the simulator's oracle phase runs on it (builder).
    phase_durations = corpus_phase_durations(
        phase_durations_from_channels(e.t, e.phase, e.timing[:, 0]) for e in train_episodes)

    policy = DiffusionPolicy(config, Normalizer.fit(train_episodes, config.data.normalizer),
                             load_weights=checkpoint is None).to(device)
    encoder_params = [p for p in policy.encoder.parameters() if p.requires_grad]
    encoder_ids = {id(p) for p in encoder_params}
    other_params = [p for p in policy.parameters() if p.requires_grad and id(p) not in encoder_ids]
    optimizer = torch.optim.AdamW([{"params": other_params, "lr": tc.lr},
                                   {"params": encoder_params, "lr": tc.lr * tc.encoder_lr_scale}],
                                  lr=tc.lr, weight_decay=tc.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda s: lr_factor(s, tc.warmup_steps, tc.steps))
    ema = Ema(policy, tc.ema_power, tc.ema_max_decay)
    batch_rng = np.random.default_rng(tc.seed)
    history = {"step": [], "loss": [], "val_step": [], "val_mae": []}
    step = 0
    prior_wall_s = 0.0
    if checkpoint is not None:
        if "model" not in checkpoint or "optimizer" not in checkpoint:
            raise ValueError(f"{out_path}: a shipped checkpoint (EMA weights only, no optimiser state: "
                             "benchmarks/ship_policy.py) does not resume; resume the checkpoint it was shipped from")
        prior_wall_s = float(checkpoint.get("train_wall_s") or 0.0)
        policy.load_state_dict(checkpoint["model"])
        ema.load_state_dict({"model": checkpoint["ema"], "step": checkpoint["ema_step"]})
        optimizer.load_state_dict(checkpoint["optimizer"])
        scheduler.load_state_dict(checkpoint["scheduler"])
        batch_rng.bit_generator.state = checkpoint["rng"]["numpy_batches"]
        torch.set_rng_state(checkpoint["rng"]["torch"])
        if device.type == "cuda" and checkpoint["rng"].get("cuda") is not None:
            torch.cuda.set_rng_state(checkpoint["rng"]["cuda"])
        history = checkpoint["history"]
        step = int(checkpoint["step"])
        log(f"resumed {out_path} at step {step}")

    total = tc.steps
    stop = min(total, stop_at_step) if stop_at_step is not None else total
    curve = loss_curve_path(out_path)
    use_amp = device.type == "cuda" and tc.amp
    last_mae = history["val_mae"][-1] if history["val_mae"] else float("nan")

    snapshots = {int(k) for k in snapshot_steps}

    def save(path=out_path):
        _save(path, {
            "format": CHECKPOINT_FORMAT, "config_yaml": config_to_yaml(config),
            "model": policy.state_dict(), "ema": ema.model.state_dict(), "ema_step": ema.step,
            "optimizer": optimizer.state_dict(), "scheduler": scheduler.state_dict(), "step": step,
            "data_report": data_report,
            "rng": {"numpy_batches": batch_rng.bit_generator.state, "torch": torch.get_rng_state(),
                    "cuda": torch.cuda.get_rng_state() if device.type == "cuda" else None},
            "history": history,
            "phase_durations_s": None if phase_durations is None else [float(d) for d in phase_durations],
            "data": {"train": [str(p) for p in train_paths], "val": [str(p) for p in val_paths]},
            "train_wall_s": prior_wall_s + (time.perf_counter() - t_start), "train_device": str(device),
        })
        if path == out_path:
            write_loss_curve(curve, history)

    def validate():
        nonlocal last_mae
        if len(val_set) == 0:
            return
        result = validation_mae(ema.model, val_set, tc.val_windows)
        last_mae = result["mae"]
        history["val_step"].append(step)
        history["val_mae"].append(last_mae)

    from tqdm import tqdm

    t_start = time.perf_counter()
    bar = tqdm(total=total, initial=step, disable=not progress, desc="train", unit="step", dynamic_ncols=True)
    try:
        policy.train()
        while step < stop:
            batch = train_set.batch(batch_rng.integers(0, len(train_set), tc.batch_size))
            with torch.autocast(device_type="cuda", dtype=torch.bfloat16, enabled=use_amp):
                loss = policy.loss(batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if tc.grad_clip_norm > 0:
                torch.nn.utils.clip_grad_norm_([p for p in policy.parameters() if p.requires_grad],
                                               tc.grad_clip_norm)
            optimizer.step()
            scheduler.step()
            ema.update(policy)
            step += 1
            history["step"].append(step)
            history["loss"].append(float(loss.detach()))
            if tc.val_every > 0 and step % tc.val_every == 0 and step < total:
                validate()
            if step in snapshots and step < total:
                if not (history["val_step"] and history["val_step"][-1] == step):
                    validate()
                save(snapshot_path(out_path, step))
            if tc.checkpoint_every > 0 and step % tc.checkpoint_every == 0 and step < stop:
                save()
            bar.update(1)
            bar.set_postfix(loss=f"{history['loss'][-1]:.4f}", val_mae=f"{last_mae:.3f}")
        if step >= total:
            validate()
    except KeyboardInterrupt:
        log(f"interrupted at step {step}; checkpointing")
        save()
        raise
    finally:
        bar.close()
    save()
    seconds = time.perf_counter() - t_start
    log(f"step {step}/{total}: loss {history['loss'][-1] if history['loss'] else float('nan'):.4f}, "
        f"val MAE {last_mae:.4f} (normalised), {seconds:.1f} s -> {out_path}, {curve}")
    return TrainResult(checkpoint=out_path, loss_curve=curve, step=step,
                       final_loss=history["loss"][-1] if history["loss"] else float("nan"), val_mae=last_mae,
                       seconds=seconds, train_episodes=len(train_paths), val_episodes=len(val_paths))
