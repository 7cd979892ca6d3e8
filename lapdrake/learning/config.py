"""Typed configuration of the diffusion policy and the phase predictor.

Every knob lives in a dataclass; a YAML file is loaded with Drake's `yaml_load_typed`, which rejects a key
the schema does not know and names it. One policy class, variants by config: the image encoder is chosen
by `encoder.kind`, the rest of the model is the same for all of them.

A checkpoint carries its config as the YAML text `config_to_yaml` writes, so it runs without the file it
was trained from.
"""


import dataclasses  # (no `from __future__ import annotations`: yaml_load_typed reads the real types)
import os
import typing

from pydrake.common.yaml import yaml_dump_typed, yaml_load_typed

ENCODER_KINDS = ("small_cnn", "resnet18", "dinov3_vitb16")


@dataclasses.dataclass
class EncoderConfig:
    """The image encoder, shared by the `n_obs` frames of one observation window.

    kind: "small_cnn" (default; trains on a CPU in minutes), "resnet18" (torchvision parameter names) or
      "dinov3_vitb16" (official DINOv3 parameter names, attention pooling over patch tokens).
    weights_path: a local state-dict file for the backbone (torchvision ResNet-18 or DINOv3 ViT-B/16);
      None = random initialisation. Nothing is ever downloaded.
    feature_dim: size of the per-frame feature the encoder hands to the U-Net conditioning.
    trainable_blocks: ViT only. The last `k` transformer blocks and the final norm train; 0 = frozen.
    resnet_frozen_batchnorm: ResNet only. BatchNorm layers keep their (pretrained) running statistics
      and affine parameters fixed, as the small policy batches would otherwise corrupt them.
    small_cnn_channels: channels of the stride-2 conv stages of the small CNN.
    keypoints: spatial-softmax keypoints of the CNN heads (2 numbers per keypoint).
    vit_*: ViT geometry; the defaults are ViT-B/16. Tests shrink them.
    """

    kind: str = "small_cnn"
    weights_path: typing.Optional[str] = None
    feature_dim: int = 64
    trainable_blocks: int = 1
    resnet_frozen_batchnorm: bool = True
    small_cnn_channels: typing.List[int] = dataclasses.field(default_factory=lambda: [16, 32, 64, 128])
    keypoints: int = 32
    vit_embed_dim: int = 768
    vit_depth: int = 12
    vit_num_heads: int = 12
    vit_patch_size: int = 16
    vit_storage_tokens: int = 4
    vit_pool_heads: int = 8


@dataclasses.dataclass
class UnetConfig:
    """The 1-D temporal U-Net noise predictor (diffusion_policy's ConditionalUnet1D design)."""

    down_dims: typing.List[int] = dataclasses.field(default_factory=lambda: [64, 128, 256])
    kernel_size: int = 5
    n_groups: int = 8
    step_embed_dim: int = 64
    phase_embed_dim: int = 16


@dataclasses.dataclass
class DiffusionConfig:
    """DDPM training (squared-cosine betas) and DDIM sampling."""

    num_train_timesteps: int = 100
    num_inference_steps: int = 8
    clip_sample: bool = True


@dataclasses.dataclass
class DataConfig:
    """How episodes become training windows.

    image_height, image_width: the encoder input; the contract's 320x192 frames are resized to it
      (the CPU default halves them).
    n_obs: observations per window, `obs_dt_s` apart, newest last (the action chunk starts at the newest).
    normalizer: "minmax" (to [-1, 1]) or "meanstd", per dimension, fitted on the training episodes.
    val_fraction: the last fraction of episodes in recording order (sorted file names) is held out,
      at least one episode.
    random_shift_px: training-time image augmentation, a random translation of up to this many pixels.
    relabel_arm_response: demonstrations that match the arm (issue 21): each arm's tip actions are
      relabelled to the command whose FR3 response (`arm_delay_s` pure delay + `arm_lag_s` first-order
      lag, the paper's 85 + 205 ms) reaches the demonstrated motion (lapdrake.learning.arm_relabel),
      from the episodes' `tip_state`; the jaw and energy keep theirs. The gates and every reader of a
      checkpoint's data config see the same labels. Off by default.
    relabel_derivative_span_s: the central difference of the inverse lag's derivative.
    """

    image_height: int = 96
    image_width: int = 160
    n_obs: int = 2
    obs_dt_s: float = 0.1
    normalizer: str = "minmax"
    val_fraction: float = 0.05
    random_shift_px: int = 4
    relabel_arm_response: bool = False
    arm_delay_s: float = 0.085
    arm_lag_s: float = 0.205
    relabel_derivative_span_s: float = 0.05


@dataclasses.dataclass
class TrainConfig:
    """Optimiser, EMA and bookkeeping. `steps` is overridden by `lapdrake train --steps`.

    num_threads: torch CPU threads; 0 leaves torch's default (one per core). On a CPU shared with
      other jobs use 1: libgomp's spinning barriers slow 2 threads on 2 busy cores by an order of magnitude.
    amp: bf16 autocast of the forward pass on CUDA (ignored on CPU).
    rtc_max_delay: training-time real-time chunking (arXiv 2512.05964; issue 21): each window draws a
      delay d uniform in 0 … rtc_max_delay steps, its first d actions enter the noisy chunk clean (the
      actions already committed while the next chunk is computed) and the loss is taken on the rest
      only. At inference the committed prefix is then inpainted clean. 0 (default) = off.
    """

    steps: int = 6000
    batch_size: int = 32
    lr: float = 5e-4
    encoder_lr_scale: float = 1.0
    weight_decay: float = 1e-6
    warmup_steps: int = 100
    grad_clip_norm: float = 1.0
    ema_power: float = 0.75
    ema_max_decay: float = 0.9999
    seed: int = 0
    val_every: int = 500
    val_windows: int = 128
    checkpoint_every: int = 500
    num_threads: int = 0
    amp: bool = True
    rtc_max_delay: int = 0


@dataclasses.dataclass
class PolicyConfig:
    """The whole policy configuration; `diagrams/policy_default.yaml` is its CPU default."""

    encoder: EncoderConfig = dataclasses.field(default_factory=EncoderConfig)
    unet: UnetConfig = dataclasses.field(default_factory=UnetConfig)
    diffusion: DiffusionConfig = dataclasses.field(default_factory=DiffusionConfig)
    data: DataConfig = dataclasses.field(default_factory=DataConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)


@dataclasses.dataclass
class PhaseConfig:
    """The causal TCN phase predictor over frozen-encoder features of recent frames.

    encoder: the frozen backbone (overridden by a policy checkpoint's backbone with --encoder-ckpt).
    window: frames the TCN sees, `frame_dt_s` apart, newest last; its receptive field covers them.
    """

    encoder: EncoderConfig = dataclasses.field(default_factory=EncoderConfig)
    image_height: int = 96
    image_width: int = 160
    window: int = 16
    frame_dt_s: float = 0.1
    channels: int = 64
    kernel_size: int = 2
    steps: int = 1000
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 1e-4
    timing_weight: float = 1.0
    seed: int = 0
    val_fraction: float = 0.05




def load_config(path: typing.Optional[str | os.PathLike], schema: type = PolicyConfig):
    """Loads a config YAML into `schema`; None gives the defaults. An unknown key fails naming it."""
    if path is None:
        return schema()
    import yaml

    from lapdrake.yaml_io import yaml_problem
    if not os.path.isfile(path):
        raise FileNotFoundError(f"config file not found: {path}")
    try:
        config = yaml_load_typed(schema=schema, filename=os.fspath(path))
        validate(config)
    except yaml.YAMLError as e:
        raise ValueError(f"{path}: {yaml_problem(e)}") from None
    except (RuntimeError, ValueError, TypeError, AssertionError, KeyError) as e:
        raise ValueError(f"{path}: {e}".splitlines()[0]) from None
    return config


def config_from_yaml(text: str, schema: type = PolicyConfig):
    config = yaml_load_typed(schema=schema, data=text)
    validate(config)
    return config


def config_to_yaml(config) -> str:
    return yaml_dump_typed(config)


# Ranges of the optimisation values (key as in the YAML, low, high): outside them training cannot run
# or silently does nothing useful (NaN or non-positive rates, zero steps, negative decays).
_RANGES = {
    PolicyConfig: {"train.steps": (1, 10**8), "train.batch_size": (1, 65536), "train.lr": (1e-9, 1.0),
                   "train.encoder_lr_scale": (0.0, 10.0), "train.weight_decay": (0.0, 1.0),
                   "train.warmup_steps": (0, 10**8), "train.grad_clip_norm": (1e-6, 1e6),
                   "train.ema_power": (1e-3, 1.0), "train.ema_max_decay": (0.0, 0.999999),
                   "train.val_every": (0, 10**8), "train.val_windows": (1, 10**6),
                   "train.checkpoint_every": (0, 10**8), "train.num_threads": (0, 1024), "train.seed": (0, 2**32 - 1),
                   "train.rtc_max_delay": (0, 15), "data.arm_delay_s": (0.0, 1.0), "data.arm_lag_s": (0.0, 2.0),
                   "data.relabel_derivative_span_s": (1e-3, 0.5)},
    PhaseConfig: {"steps": (1, 10**8), "batch_size": (1, 65536), "lr": (1e-9, 1.0), "weight_decay": (0.0, 1.0),
                  "window": (1, 4096), "frame_dt_s": (1e-3, 10.0), "channels": (1, 4096), "kernel_size": (1, 64),
                  "image_height": (8, 4096), "image_width": (8, 4096), "timing_weight": (0.0, 1e3),
                  "val_fraction": (0.0, 0.5), "seed": (0, 2**32 - 1)},
}


def _check_ranges(config) -> None:
    import math
    for key, (lo, hi) in _RANGES.get(type(config), {}).items():
        value = config
        for part in key.split("."):
            value = getattr(value, part)
        if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
            raise ValueError(f"{key} = {value!r} is out of range [{lo}, {hi}]")


def validate(config) -> None:
    """Checks the values the schema cannot: ranges, enumerations and sizes."""
    _check_ranges(config)
    encoder = getattr(config, "encoder", None)
    if encoder is not None and encoder.kind not in ENCODER_KINDS:
        raise ValueError(f"encoder.kind {encoder.kind!r} is not one of {ENCODER_KINDS}")
    if isinstance(config, PolicyConfig):
        if config.data.normalizer not in ("minmax", "meanstd"):
            raise ValueError(f"data.normalizer {config.data.normalizer!r} is not 'minmax' or 'meanstd'")
        if config.data.n_obs < 1:
            raise ValueError("data.n_obs must be at least 1")
        if not 1 <= config.diffusion.num_inference_steps <= config.diffusion.num_train_timesteps:
            raise ValueError("diffusion.num_inference_steps must be in [1, num_train_timesteps]")
        if any(d % config.unet.n_groups for d in config.unet.down_dims):
            raise ValueError("unet.down_dims must be multiples of unet.n_groups")
        if not 0 <= config.encoder.trainable_blocks <= config.encoder.vit_depth:
            raise ValueError("encoder.trainable_blocks must be in [0, vit_depth]")
