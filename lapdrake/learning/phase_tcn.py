"""Vision-based phase predictor: a causal TCN over frozen-backbone features of recent endoscope frames.

The backbone (a policy checkpoint's encoder, or one built from `PhaseConfig.encoder`) stays frozen; its
pooled feature of each frame (global average for CNNs, the CLS token for the ViT) is standardised and fed
to a stack of dilated causal 1-D convolutions (kernel 2, dilations 1, 2, 4, ... until the receptive field
covers `window` frames `frame_dt_s` apart). At every time step the TCN outputs phase logits (4, trained
with cross-entropy) and the two timing channels (phase fraction, time to boundary; squared error).

At run time `PhaseTracker` feeds it one frame per `frame_dt_s` and lets the phase only advance
(phase_k = max(phase_{k-1}, argmax logits_k)), since the phases occur in a fixed order.
"""

from __future__ import annotations

import dataclasses
import math
import os
import pathlib
import time
import typing

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lapdrake.learning.config import PhaseConfig, config_from_yaml, config_to_yaml
from lapdrake.learning.dataset import (NUM_PHASES, TIMING_DIM, episode_paths, history_indices, load_episodes_reporting,
                                       resize_rgb, split_train_val)
from lapdrake.learning.encoders import ImageEncoder, build_encoder
from lapdrake.learning.files import load_weights_file
from lapdrake.atomic_files import replacing
from lapdrake.contract import ImmutableValue

PHASE_CHECKPOINT_FORMAT = "lapdrake.phase/1"


class CausalConvBlock(nn.Module):
    """Two causal dilated convolutions with a residual connection (no normalisation across time)."""

    def __init__(self, channels: int, kernel_size: int, dilation: int):
        super().__init__()
        self.pad = (kernel_size - 1) * dilation
        self.conv1 = nn.Conv1d(channels, channels, kernel_size, dilation=dilation)
        self.conv2 = nn.Conv1d(channels, channels, kernel_size, dilation=dilation)

    def forward(self, x):
        h = F.relu(self.conv1(F.pad(x, (self.pad, 0))))
        h = self.conv2(F.pad(h, (self.pad, 0)))
        return F.relu(x + h)


class CausalTcn(nn.Module):
    """(B, T, in_dim) -> phase logits (B, T, 4), timing (B, T, 2); output t depends only on inputs <= t."""

    def __init__(self, in_dim: int, channels: int = 64, kernel_size: int = 2, window: int = 16):
        super().__init__()
        self.input = nn.Conv1d(in_dim, channels, 1)
        # Each block has two convolutions, so its receptive field grows by 2 (k - 1) d.
        blocks, field, dilation = [], 1, 1
        while field < window:
            blocks.append(CausalConvBlock(channels, kernel_size, dilation))
            field += 2 * (kernel_size - 1) * dilation
            dilation *= 2
        self.blocks = nn.Sequential(*blocks)
        self.receptive_field = field
        self.head = nn.Conv1d(channels, NUM_PHASES + TIMING_DIM, 1)

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.head(self.blocks(self.input(features.transpose(1, 2)))).transpose(1, 2)
        return out[..., :NUM_PHASES], out[..., NUM_PHASES:]


class PhasePredictor(nn.Module):
    """Frozen encoder + feature standardisation + TCN; the state dict is a complete, standalone model."""

    def __init__(self, config: PhaseConfig, encoder: typing.Optional[ImageEncoder] = None):
        super().__init__()
        self.config = config
        self.encoder = encoder if encoder is not None else build_encoder(config.encoder, load_weights=False)
        self.encoder.requires_grad_(False).eval()
        dim = self.encoder.pooled_dim
        self.register_buffer("feature_mean", torch.zeros(dim))
        self.register_buffer("feature_std", torch.ones(dim))
        self.tcn = CausalTcn(dim, config.channels, config.kernel_size, config.window)

    def train(self, mode: bool = True):
        super().train(mode)
        self.encoder.eval()
        return self

    @torch.no_grad()
    def frame_features(self, rgb_frames: np.ndarray, batch_size: int = 64) -> torch.Tensor:
        """(N, H, W, 3) uint8 frames of any size -> standardised features (N, F)."""
        cfg = self.config
        out = []
        for start in range(0, len(rgb_frames), batch_size):
            batch = np.stack([resize_rgb(f, cfg.image_height, cfg.image_width)
                              for f in rgb_frames[start:start + batch_size]])
            images = torch.from_numpy(batch).permute(0, 3, 1, 2).to(self.feature_mean.device)
            out.append(self.encoder.pooled_features(images))
        features = torch.cat(out) if out else torch.zeros(0, self.feature_mean.numel())
        return (features - self.feature_mean) / self.feature_std

    def forward(self, features: torch.Tensor):
        return self.tcn(features)


@dataclasses.dataclass
class PhaseEstimate:
    phase: int
    phase_fraction: float
    time_to_boundary: float
    probabilities: np.ndarray


@dataclasses.dataclass(frozen=True)
class TrackerState(ImmutableValue):
    """What PhaseTracker carries from frame to frame (immutable: a Drake Context may hold it).

    features: the window's frame features, oldest first; last_time: the last frame fed; phase: the
    latched ordinal; estimate: the last PhaseEstimate.
    """

    features: tuple = ()
    last_time: float = -math.inf
    phase: int = 0
    estimate: typing.Optional[PhaseEstimate] = None


class PhaseTracker:
    """Run-time phase estimation from a stream of frames; the phase ordinal never decreases.

    `step(state, rgb, t)` is the pure form (PhasePredictorSystem keeps the TrackerState in its Context);
    `reset` and `update` keep one TrackerState here for scripts and tests.
    """

    def __init__(self, predictor: PhasePredictor):
        self.predictor = predictor.eval()
        self.reset()

    def reset(self, phase: int = 0) -> None:
        self.state = TrackerState(phase=int(phase))

    def update(self, rgb: np.ndarray, time_s: float) -> PhaseEstimate:
        self.state, estimate = self.step(self.state, rgb, time_s)
        return estimate

    @torch.no_grad()
    def step(self, state: TrackerState, rgb: np.ndarray, time_s: float) -> tuple[TrackerState, PhaseEstimate]:
        cfg = self.predictor.config
        if state.estimate is not None and time_s - state.last_time < cfg.frame_dt_s - 1e-3:
            return state, state.estimate  # sub-sample to the TCN's frame rate
        features = (state.features + (self.predictor.frame_features(np.asarray(rgb)[None])[0],))[-cfg.window:]
        window = [features[0]] * (cfg.window - len(features)) + list(features)
        logits, timing = self.predictor(torch.stack(window)[None])
        probabilities = logits[0, -1].softmax(-1).cpu().numpy()
        phase = max(state.phase, int(probabilities.argmax()))
        fraction, to_boundary = timing[0, -1].cpu().numpy().astype(float)
        estimate = PhaseEstimate(phase, float(np.clip(fraction, 0.0, 1.0)), float(max(to_boundary, 0.0)),
                                 probabilities)
        return TrackerState(features, float(time_s), phase, estimate), estimate


def load_phase_predictor(path: str | os.PathLike, device="cpu") -> PhasePredictor:
    checkpoint = load_weights_file(path, "lapdrake phase checkpoint", device)
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != PHASE_CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a lapdrake phase checkpoint")
    config = config_from_yaml(checkpoint["config_yaml"], PhaseConfig)
    predictor = PhasePredictor(config)
    predictor.load_state_dict(checkpoint["model"], strict=True)
    return predictor.to(device).eval()


@dataclasses.dataclass
class PhaseTrainResult:
    checkpoint: pathlib.Path
    step: int
    final_loss: float
    val_accuracy: float
    val_timing_mae: float
    seconds: float


def train_phase(data_dir: str | os.PathLike, config: typing.Optional[PhaseConfig], out_path: str | os.PathLike,
                encoder_checkpoint: typing.Optional[str | os.PathLike] = None,
                steps: typing.Optional[int] = None, progress: bool = True,
                log: typing.Callable[[str], None] = print) -> PhaseTrainResult:
    """Trains the TCN on the episodes under `data_dir`; the encoder stays frozen.

    encoder_checkpoint: a policy checkpoint whose (EMA) encoder becomes the frozen backbone; otherwise
      `config.encoder` is built (from its local `weights_path`, or randomly initialised).
    """
    from tqdm import tqdm

    config = config or PhaseConfig()
    if steps is not None:
        config = dataclasses.replace(config, steps=int(steps))
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    if encoder_checkpoint is not None:
        from lapdrake.learning.policy import load_policy

        policy = load_policy(encoder_checkpoint)
        encoder = policy.encoder
        config = dataclasses.replace(config, encoder=policy.config.encoder,
                                     image_height=policy.config.data.image_height,
                                     image_width=policy.config.data.image_width)
    else:
        encoder = build_encoder(config.encoder)
    predictor = PhasePredictor(config, encoder)

    paths = episode_paths(data_dir)
    train_paths, val_paths = split_train_val(paths, config.val_fraction)

    skipped = []

    def prepare(paths):
        """Each readable episode with frames as training data; a bad file is a verdict (named in the log
        and kept in the checkpoint's data_report), never the end of the batch."""
        episodes, bad = load_episodes_reporting(paths, config,
                                                unusable=lambda e: None if len(e) else "no frames")
        skipped.extend(b for b in bad if b not in skipped)  # a lone episode is both train and held out
        return [dict(features=predictor.encoder.pooled_features(torch.from_numpy(e.frames).permute(0, 3, 1, 2)),
                     phase=torch.as_tensor(e.phase), timing=torch.as_tensor(e.timing),
                     history=history_indices(e.t, config.window, config.frame_dt_s)) for e in episodes]

    t_start = time.perf_counter()
    train_data, val_data = prepare(train_paths), prepare(val_paths)
    for path, reason in skipped:
        log(f"skipped {path}: {reason}")
    if not train_data:
        raise ValueError(f"{data_dir}: no training episode can be read for the phase predictor"
                         + (f" ({skipped[0][0]}: {skipped[0][1]})" if skipped else ""))
    all_features = torch.cat([d["features"] for d in train_data])
    predictor.feature_mean.copy_(all_features.mean(0))
    predictor.feature_std.copy_(all_features.std(0).clamp_min(1e-6))
    for d in train_data + val_data:
        d["features"] = (d["features"] - predictor.feature_mean) / predictor.feature_std
    windows = [(k, i) for k, d in enumerate(train_data) for i in range(len(d["phase"]))]

    def gather(data, items):
        feats, phases, timings = [], [], []
        for k, i in items:
            h = data[k]["history"][i]
            feats.append(data[k]["features"][h])
            phases.append(data[k]["phase"][h])
            timings.append(data[k]["timing"][h])
        return torch.stack(feats), torch.stack(phases), torch.stack(timings)

    optimizer = torch.optim.AdamW(predictor.tcn.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    predictor.train()
    loss = torch.zeros(())
    for step in tqdm(range(config.steps), disable=not progress, desc="train-phase", unit="step"):
        picks = rng.integers(0, len(windows), config.batch_size)
        features, phase, timing = gather(train_data, [windows[j] for j in picks])
        logits, timing_hat = predictor(features)
        loss = (F.cross_entropy(logits.reshape(-1, NUM_PHASES), phase.reshape(-1))
                + config.timing_weight * F.mse_loss(timing_hat, timing))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
    predictor.eval()
    accuracy = timing_mae = float("nan")  # no held-out episode left: no held-out figure, not a made-up one
    if val_data:
        with torch.no_grad():
            val_items = [(k, i) for k, d in enumerate(val_data) for i in range(len(d["phase"]))]
            features, phase, timing = gather(val_data, val_items)
            logits, timing_hat = predictor(features)
            accuracy = float((logits[:, -1].argmax(-1) == phase[:, -1]).float().mean())
            timing_mae = float((timing_hat[:, -1] - timing[:, -1]).abs().mean())
    out_path = pathlib.Path(out_path)
    with replacing(out_path) as tmp:
        torch.save({"format": PHASE_CHECKPOINT_FORMAT, "config_yaml": config_to_yaml(config),
                    "model": predictor.state_dict(), "step": config.steps,
                    "data_report": {"skipped": [list(s) for s in skipped]}}, tmp)
    seconds = time.perf_counter() - t_start
    log(f"phase TCN: {config.steps} steps, loss {float(loss.detach()):.4f}, held-out accuracy {accuracy:.3f}, "
        f"timing MAE {timing_mae:.3f}, {seconds:.1f} s -> {out_path}")
    return PhaseTrainResult(out_path, config.steps, float(loss.detach()), accuracy, timing_mae, seconds)
