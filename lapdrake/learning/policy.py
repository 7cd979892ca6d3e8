"""The diffusion policy: one class, variants by config.

    condition = [encoder(frame_k) for the n_obs frames, normalised obs history (n_obs x 8),
                 phase embedding (a linear map of the ordinal's thermometer code [p>=1, p>=2, p>=3]),
                 normalised timing channels (phase fraction, time to boundary)]
    eps       = ConditionalUnet1D(noisy normalised chunk (16 x 11), diffusion step, condition)

Trained with the DDPM epsilon loss; sampled with 8 DDIM steps (see `diffusion.py`). The normaliser is a
submodule, so `state_dict()` carries it; `load_policy` rebuilds a policy from a checkpoint alone.

Chunk continuation (issue 21): a prefix of already committed actions can be inpainted at every DDIM
step (`prefix`, `prefix_mask`); with `train.rtc_max_delay` > 0 the network was trained with a clean
prefix of random length and the loss on the rest (training-time real-time chunking), and the prefix is
inpainted clean, else noised to each step's level.
"""

from __future__ import annotations

import collections
import functools
import hashlib
import os
import typing

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lapdrake import contract
from lapdrake.learning.config import PolicyConfig, config_from_yaml
from lapdrake.learning.dataset import (ACTION_DIM, NUM_PHASES, OBS_DIM, TIMING_DIM, Normalizer,
                                       resize_rgb)
from lapdrake.learning.diffusion import NoiseSchedule
from lapdrake.learning.encoders import build_encoder
from lapdrake.learning.unet import ConditionalUnet1D
from lapdrake.learning.files import load_weights_file

CHECKPOINT_FORMAT = "lapdrake.policy/1"


def phase_thermometer(phase: torch.Tensor) -> torch.Tensor:
    """Ordinal code of the phase: (B,) -> (B, NUM_PHASES - 1) with entry k = [phase >= k + 1]."""
    phase = torch.as_tensor(phase).round().clamp(0, NUM_PHASES - 1)
    levels = torch.arange(1, NUM_PHASES, device=phase.device, dtype=phase.dtype)
    return (phase[:, None] >= levels[None, :]).float()


def random_shift(images: torch.Tensor, pad: int) -> torch.Tensor:
    """Translates each image (N, C, H, W) by up to `pad` pixels (replicate padding), torch's global RNG."""
    if pad <= 0:
        return images
    n, _, h, w = images.shape
    padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")
    offsets = torch.randint(0, 2 * pad + 1, (n, 2))
    return torch.stack([padded[i, :, dy:dy + h, dx:dx + w] for i, (dy, dx) in enumerate(offsets.tolist())])


class DiffusionPolicy(nn.Module):
    def __init__(self, config: PolicyConfig, normalizer: typing.Optional[Normalizer] = None,
                 load_weights: bool = True):
        super().__init__()
        self.config = config
        self.encoder = build_encoder(config.encoder, load_weights=load_weights)
        self.normalizer = normalizer if normalizer is not None else Normalizer()
        self.phase_embed = nn.Linear(NUM_PHASES - 1, config.unet.phase_embed_dim)
        n_obs = config.data.n_obs
        cond_dim = n_obs * (config.encoder.feature_dim + OBS_DIM) + config.unet.phase_embed_dim + TIMING_DIM
        self.unet = ConditionalUnet1D(ACTION_DIM, cond_dim, config.unet.down_dims, config.unet.kernel_size,
                                      config.unet.n_groups, config.unet.step_embed_dim)
        self.noise = NoiseSchedule(config.diffusion.num_train_timesteps, config.diffusion.num_inference_steps,
                                   config.diffusion.clip_sample)

    # -- conditioning ------------------------------------------------------------------------------

    def encode_images(self, images: torch.Tensor, augment: bool = False) -> torch.Tensor:
        """(B, n_obs, 3, H, W) uint8 or [0, 1] float -> (B, n_obs, feature_dim)."""
        b, n = images.shape[:2]
        flat = images.reshape(b * n, *images.shape[2:])
        if augment:
            flat = random_shift(flat.float() / 255.0 if flat.dtype == torch.uint8 else flat,
                                self.config.data.random_shift_px)
        return self.encoder(flat).reshape(b, n, -1)

    def condition(self, features: torch.Tensor, obs: torch.Tensor, phase: torch.Tensor,
                  timing: torch.Tensor) -> torch.Tensor:
        b = features.shape[0]
        obs_n = self.normalizer.normalize("obs", obs.float()).reshape(b, -1)
        timing_n = self.normalizer.normalize("timing", timing.float())
        return torch.cat([features.reshape(b, -1).float(), obs_n,
                          self.phase_embed(phase_thermometer(phase.to(features.device))), timing_n], dim=-1)

    # -- training ----------------------------------------------------------------------------------

    def loss(self, batch: dict) -> torch.Tensor:
        device = self.normalizer.actions_offset.device
        images = batch["images"].to(device)
        features = self.encode_images(images, augment=self.training)
        cond = self.condition(features, batch["obs"].to(device), batch["phase"].to(device),
                              batch["timing"].to(device))
        x0 = self.normalizer.normalize("actions", batch["actions"].to(device).float())
        noise = torch.randn(x0.shape).to(device)
        t = torch.randint(0, self.noise.num_train_timesteps, (x0.shape[0],)).to(device)
        x_t = self.noise.add_noise(x0, noise, t)
        max_delay = self.config.train.rtc_max_delay
        if max_delay <= 0:
            return F.mse_loss(self.unet(x_t, t, cond).float(), noise)
        prefix = self.rtc_prefix_mask(x0.shape[0], x0.shape[1], max_delay).to(device)
        x_t = torch.where(prefix[..., None], x0, x_t)  # the committed actions enter clean
        error = (self.unet(x_t, t, cond).float() - noise) ** 2
        rest = (~prefix)[..., None].expand_as(error)
        return error[rest].mean()

    @staticmethod
    def rtc_prefix_mask(batch: int, length: int, max_delay: int) -> torch.Tensor:
        """(batch, length) bool: the first d steps of each window, d uniform in 0 … max_delay (torch's
        global RNG), at most length - 1 so the loss always has a step."""
        d = torch.randint(0, min(max_delay, length - 1) + 1, (batch,))
        return torch.arange(length)[None, :] < d[:, None]

    # -- inference ---------------------------------------------------------------------------------

    @torch.no_grad()
    def sample_from_condition(self, cond: torch.Tensor, generator: typing.Optional[torch.Generator] = None,
                              prefix: typing.Optional[torch.Tensor] = None,
                              prefix_mask: typing.Optional[torch.Tensor] = None) -> torch.Tensor:
        """Normalised chunks (B, 16, 11) from conditions (B, C); `prefix` (B, 16, 11) normalised and
        `prefix_mask` (B, 16) or (B, 16, 11) bool: the committed actions, inpainted."""
        shape = (cond.shape[0], contract.CHUNK_LENGTH, ACTION_DIM)
        return self.noise.sample(lambda x, t: self.unet(x, t, cond), shape, generator, device=cond.device,
                                 known=prefix, known_mask=prefix_mask,
                                 known_clean=self.config.train.rtc_max_delay > 0)

    @torch.no_grad()
    def predict_actions(self, images, obs, phase, timing, generator=None, prefix=None, prefix_mask=None
                        ) -> torch.Tensor:
        """Raw (unnormalised) chunks (B, 16, 11) for a batch of observation windows; `prefix` (raw, B x
        16 x 11) where `prefix_mask` (B, 16) is set: committed actions the chunk continues."""
        device = self.normalizer.actions_offset.device
        features = self.encode_images(torch.as_tensor(images).to(device))
        cond = self.condition(features, torch.as_tensor(obs).to(device), torch.as_tensor(phase).to(device),
                              torch.as_tensor(timing).to(device))
        if prefix is not None:
            prefix = self.normalizer.normalize("actions", torch.as_tensor(prefix, dtype=torch.float32).to(device))
            prefix_mask = torch.as_tensor(prefix_mask, dtype=torch.bool).to(device)
        return self.normalizer.unnormalize("actions", self.sample_from_condition(cond, generator, prefix, prefix_mask))


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    checkpoint = load_weights_file(path, "lapdrake policy checkpoint", map_location)
    if not isinstance(checkpoint, dict) or checkpoint.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"{path}: not a lapdrake policy checkpoint (format {checkpoint.get('format') if isinstance(checkpoint, dict) else type(checkpoint).__name__!r})")
    return checkpoint


@functools.lru_cache(maxsize=8)
def _phase_durations_of(path: str, mtime_ns: int, size: int):
    durations = load_checkpoint(path).get("phase_durations_s")
    return None if durations is None else tuple(float(d) for d in durations)


def checkpoint_phase_durations(path: str | os.PathLike) -> tuple | None:
    """The median phase durations of the checkpoint's training episodes (4 seconds, contract.PHASES
    order), None for a checkpoint written before it kept them. Cached per file version: a 16-episode
    evaluation builds 16 diagrams from one checkpoint."""
    stat = os.stat(path)
    return _phase_durations_of(os.fspath(path), stat.st_mtime_ns, stat.st_size)


def policy_from_checkpoint(checkpoint: dict, weights: str = "ema", device="cpu") -> DiffusionPolicy:
    config = config_from_yaml(checkpoint["config_yaml"], PolicyConfig)
    policy = DiffusionPolicy(config, load_weights=False)
    policy.load_state_dict(checkpoint[weights], strict=True)
    return policy.to(device).eval()


def load_policy(path: str | os.PathLike, device="cpu", weights: str = "ema") -> DiffusionPolicy:
    """The policy of a checkpoint (EMA weights by default), in eval mode, from the file alone. A
    checkpoint whose config does not load or whose tensors do not fit its config is a ValueError naming
    the file in one line (not torch's dump of every mismatched key)."""
    checkpoint = load_checkpoint(path)
    try:
        return policy_from_checkpoint(checkpoint, weights, device)
    except (RuntimeError, KeyError, TypeError, ValueError) as e:
        lines = [line.strip() for line in str(e).splitlines() if line.strip()]
        mismatched = [line for line in lines if "size mismatch" in line or "Missing key" in line
                      or "Unexpected key" in line]
        reason = (mismatched[0] if mismatched else lines[0] if lines else type(e).__name__)[:200]
        more = f" (and {len(mismatched) - 1} more)" if len(mismatched) > 1 else ""
        raise ValueError(f"{path}: the checkpoint's weights do not fit its config: {reason}{more}") from None


class PolicyRunner:
    """One policy step, observation -> chunk, as the PolicySystem and the latency benchmark run it.

    Frames arrive as (capture_time_s, rgb) of any size and are resized to the encoder input. Image
    features are cached per capture time (the frame at t - obs_dt was already encoded one step earlier),
    which halves the encoder cost at 10 Hz; it does not change the result.
    """

    def __init__(self, policy: DiffusionPolicy, device=None, cache_size: int = 8, fp16_encoder: bool = False):
        self.policy = policy.eval()
        self.device = torch.device(device) if device else policy.normalizer.actions_offset.device
        # On CUDA the encoder may run under fp16 autocast (the paper ran DINOv3 in fp16 on the GPU).
        self._autocast = fp16_encoder and self.device.type == "cuda"
        self.policy.to(self.device)
        self.config = policy.config
        self._cache: collections.OrderedDict = collections.OrderedDict()
        self._cache_size = cache_size

    @staticmethod
    def _key(t: float, rgb: np.ndarray) -> tuple:
        """A frame's cache key: its capture time and a digest of its pixels. Capture times repeat from
        episode to episode (and between Contexts), so the time alone would hand back another frame's
        features."""
        rgb = np.ascontiguousarray(rgb)
        return float(t), rgb.shape, hashlib.blake2b(rgb.data, digest_size=16).digest()

    def _features(self, frames) -> torch.Tensor:
        data = self.config.data
        keys = [self._key(t, rgb) for t, rgb in frames]
        missing = [(key, rgb) for key, (_, rgb) in zip(keys, frames) if key not in self._cache]
        # One frame at a time: a frame's features must not depend on which others were missing with it
        # (batched convolutions round differently), or a chunk would depend on the cache's history.
        for key, rgb in missing:
            if key in self._cache:
                continue  # the same frame twice in one window
            image = torch.from_numpy(resize_rgb(rgb, data.image_height, data.image_width)[None])
            with torch.autocast("cuda", dtype=torch.float16, enabled=self._autocast):
                self._cache[key] = self.policy.encoder(image.permute(0, 3, 1, 2).to(self.device)).float()[0]
            self._cache.move_to_end(key)
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return torch.stack([self._cache[key] for key in keys])

    @torch.no_grad()
    def __call__(self, frames: typing.Sequence[tuple[float, np.ndarray]], obs_history: np.ndarray,
                 phase: float, timing: typing.Sequence[float], seed: int = 0,
                 prefix: typing.Optional[np.ndarray] = None, prefix_mask: typing.Optional[np.ndarray] = None
                 ) -> np.ndarray:
        """frames: n_obs (capture_time_s, rgb) oldest first; obs_history (n_obs, 8); -> (16, 11).
        `prefix` (16, 11) raw actions where `prefix_mask` (16,) is set: the committed steps, inpainted
        (the returned chunk holds them exactly, up to float32)."""
        features = self._features(frames)[None]
        obs = torch.as_tensor(np.asarray(obs_history, np.float32)[None], device=self.device)
        cond = self.policy.condition(features, obs, torch.tensor([float(phase)], device=self.device),
                                     torch.as_tensor(np.asarray(timing, np.float32)[None], device=self.device))
        generator = torch.Generator(device="cpu").manual_seed(int(seed))
        known = mask = None
        if prefix is not None and prefix_mask is not None and np.any(prefix_mask):
            raw = torch.as_tensor(np.nan_to_num(np.asarray(prefix, np.float32))[None], device=self.device)
            known = self.policy.normalizer.normalize("actions", raw)
            mask = torch.as_tensor(np.asarray(prefix_mask, bool)[None], device=self.device)
        normalized = self.policy.sample_from_condition(cond, generator, known, mask)
        return self.policy.normalizer.unnormalize("actions", normalized)[0].cpu().numpy()
