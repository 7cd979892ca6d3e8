"""DDPM noise schedule (squared cosine), training targets, and deterministic DDIM sampling.

Training (Ho et al. 2020): x_t = sqrt(abar_t) x_0 + sqrt(1 - abar_t) eps, the network predicts eps.
The betas follow the squared-cosine schedule of Nichol & Dhariwal (abar(t) = cos²((t/T + s)/(1 + s) π/2),
s = 0.008, each beta capped at 0.999), T = 100 by default.

Sampling (Song et al. 2021): DDIM with eta = 0 over `num_inference_steps` "leading" timesteps
(k * T // n for k = n-1 .. 0, diffusers' default spacing); the predicted x_0 is clipped to [-1, 1] (the
normalised action range) when `clip_sample`, and the step into t = -1 uses abar = 1. Given the initial
noise, sampling is deterministic; the noise comes from a caller's `torch.Generator`.

Inpainting a known prefix (chunk continuation, issue 21): `sample(..., known=x0_known, known_mask=m)`
overwrites the masked entries of x_t before every denoising step — with the known values noised to the
step's level, sqrt(abar_t) x0_known + sqrt(1 - abar_t) eps_known, eps_known drawn once after the initial
noise (RePaint's rule, in distribution for a network trained on fully noised chunks), or with the clean
values (`known_clean`, diffusion_policy's `condition_mask` rule, in distribution for a network trained
with a clean prefix: training-time real-time chunking) — and returns them exactly. With no mask set
the result is bit-identical to unconditioned sampling (the initial noise is drawn first).
"""

from __future__ import annotations

import math
import typing

import torch
from torch import nn


def squared_cosine_betas(num_steps: int, max_beta: float = 0.999) -> torch.Tensor:
    def alpha_bar(t):
        return math.cos((t + 0.008) / 1.008 * math.pi / 2) ** 2

    return torch.tensor([min(1 - alpha_bar((i + 1) / num_steps) / alpha_bar(i / num_steps), max_beta)
                         for i in range(num_steps)], dtype=torch.float64)


class NoiseSchedule(nn.Module):
    def __init__(self, num_train_timesteps: int = 100, num_inference_steps: int = 8, clip_sample: bool = True):
        super().__init__()
        self.num_train_timesteps = num_train_timesteps
        self.num_inference_steps = num_inference_steps
        self.clip_sample = clip_sample
        alphas_cumprod = torch.cumprod(1.0 - squared_cosine_betas(num_train_timesteps), dim=0)
        self.register_buffer("alphas_cumprod", alphas_cumprod.float(), persistent=False)
        ratio = num_train_timesteps // num_inference_steps
        self.register_buffer("inference_timesteps",
                             torch.arange(num_inference_steps - 1, -1, -1) * ratio, persistent=False)

    def add_noise(self, x0: torch.Tensor, noise: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        abar = self.alphas_cumprod[t].reshape(-1, *([1] * (x0.ndim - 1)))
        return abar.sqrt() * x0 + (1 - abar).sqrt() * noise

    @torch.no_grad()
    def sample(self, predict_eps: typing.Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
               shape: tuple, generator: typing.Optional[torch.Generator] = None,
               device=None, known: typing.Optional[torch.Tensor] = None,
               known_mask: typing.Optional[torch.Tensor] = None, known_clean: bool = False) -> torch.Tensor:
        """DDIM (eta = 0). `predict_eps(x_t, t)` with t a long tensor (B,). `known` (shape) and
        `known_mask` (bool, shape or shape[:2]: whole steps) inpaint a known part (module docstring)."""
        device = device or self.alphas_cumprod.device
        x = torch.randn(shape, generator=generator, device=generator.device if generator else device)
        x = x.to(device)
        mask = None
        if known is not None and known_mask is not None and bool(torch.as_tensor(known_mask).any()):
            mask = torch.as_tensor(known_mask, dtype=torch.bool, device=device)
            if mask.ndim == len(shape) - 1:
                mask = mask[..., None].expand(shape)
            known = torch.as_tensor(known, dtype=x.dtype, device=device)
            eps_known = torch.randn(shape, generator=generator,
                                    device=generator.device if generator else device).to(device)
        ratio = self.num_train_timesteps // self.num_inference_steps
        for t in self.inference_timesteps.tolist():
            abar_t = self.alphas_cumprod[t]
            if mask is not None:
                value = known if known_clean else abar_t.sqrt() * known + (1 - abar_t).sqrt() * eps_known
                x = torch.where(mask, value, x)
            eps = predict_eps(x, torch.full((shape[0],), t, dtype=torch.long, device=device)).float()
            abar_prev = self.alphas_cumprod[t - ratio] if t - ratio >= 0 else torch.ones_like(abar_t)
            x0 = (x - (1 - abar_t).sqrt() * eps) / abar_t.sqrt()
            if self.clip_sample:
                x0 = x0.clamp(-1.0, 1.0)
                eps = (x - abar_t.sqrt() * x0) / (1 - abar_t).sqrt()
            x = abar_prev.sqrt() * x0 + (1 - abar_prev).sqrt() * eps
        if mask is not None:
            x = torch.where(mask, known, x)
        return x


class Ema:
    """Exponential moving average of a model's parameters (and a copy of its buffers).

    decay(step) = clamp(1 - (1 + step) ** -power, 0, max_decay), diffusion_policy's warm-up form: the
    average follows the raw weights closely early in training and slowly later.
    """

    def __init__(self, model: nn.Module, power: float = 0.75, max_decay: float = 0.9999):
        import copy

        self.model = copy.deepcopy(model).eval()
        self.model.requires_grad_(False)
        self.power, self.max_decay = power, max_decay
        self.step = 0

    def decay(self) -> float:
        return min(max(1.0 - (1.0 + self.step) ** -self.power, 0.0), self.max_decay)

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        d = self.decay()
        for ema_p, p in zip(self.model.parameters(), model.parameters()):
            if p.requires_grad:
                ema_p.mul_(d).add_(p.detach(), alpha=1 - d)
            else:
                ema_p.copy_(p.detach())
        for ema_b, b in zip(self.model.buffers(), model.buffers()):
            ema_b.copy_(b)
        self.step += 1

    def state_dict(self) -> dict:
        return {"model": self.model.state_dict(), "step": self.step}

    def load_state_dict(self, state: dict) -> None:
        self.model.load_state_dict(state["model"])
        self.step = int(state["step"])
