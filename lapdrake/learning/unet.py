"""1-D temporal U-Net noise predictor with FiLM conditioning.

The design follows diffusion_policy's ConditionalUnet1D (Chi et al. 2023): the action chunk (B, T, A)
is convolved along time; every residual block is modulated by FiLM (a per-channel scale and bias) computed
from one conditioning vector, the concatenation of a diffusion-step embedding and the global condition
(image features, observation history, phase embedding, timing channels). Here the FiLM scale is applied as
(1 + scale) so that a freshly initialised network starts near the unmodulated one.
"""

from __future__ import annotations

import math
import typing

import torch
from torch import nn


class SinusoidalStepEmbedding(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, step: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=step.device) / max(half - 1, 1))
        angles = step.float()[:, None] * freqs[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


class Conv1dBlock(nn.Sequential):
    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, n_groups: int):
        super().__init__(nn.Conv1d(in_channels, out_channels, kernel_size, padding=kernel_size // 2),
                         nn.GroupNorm(n_groups, out_channels), nn.Mish())


class FilmResidualBlock1D(nn.Module):
    def __init__(self, in_channels: int, out_channels: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.block1 = Conv1dBlock(in_channels, out_channels, kernel_size, n_groups)
        self.block2 = Conv1dBlock(out_channels, out_channels, kernel_size, n_groups)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_channels))
        self.residual = (nn.Conv1d(in_channels, out_channels, 1) if in_channels != out_channels
                         else nn.Identity())

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        h = self.block1(x)
        scale, bias = self.film(cond).unsqueeze(-1).chunk(2, dim=1)
        h = self.block2(h * (1 + scale) + bias)
        return h + self.residual(x)


class ConditionalUnet1D(nn.Module):
    """eps = unet(noisy_actions (B, T, A), step (B,), global_cond (B, C)) -> (B, T, A).

    T must be divisible by 2 ** (len(down_dims) - 1).
    """

    def __init__(self, action_dim: int, global_cond_dim: int, down_dims: typing.Sequence[int] = (64, 128, 256),
                 kernel_size: int = 5, n_groups: int = 8, step_embed_dim: int = 64):
        super().__init__()
        self.step_encoder = nn.Sequential(SinusoidalStepEmbedding(step_embed_dim),
                                          nn.Linear(step_embed_dim, 4 * step_embed_dim), nn.Mish(),
                                          nn.Linear(4 * step_embed_dim, step_embed_dim))
        cond_dim = step_embed_dim + global_cond_dim
        dims = [action_dim, *down_dims]
        levels = list(zip(dims[:-1], dims[1:]))
        self.down = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(levels):
            last = i == len(levels) - 1
            self.down.append(nn.ModuleList([
                FilmResidualBlock1D(c_in, c_out, cond_dim, kernel_size, n_groups),
                FilmResidualBlock1D(c_out, c_out, cond_dim, kernel_size, n_groups),
                nn.Conv1d(c_out, c_out, 3, stride=2, padding=1) if not last else nn.Identity()]))
        mid = down_dims[-1]
        self.mid = nn.ModuleList([FilmResidualBlock1D(mid, mid, cond_dim, kernel_size, n_groups),
                                  FilmResidualBlock1D(mid, mid, cond_dim, kernel_size, n_groups)])
        self.up = nn.ModuleList()
        # Each up level joins the skip of the same resolution, then upsamples; the full-resolution skip
        # of the first down level is left out, as in diffusion_policy.
        for c_in, c_out in reversed(levels[1:]):
            self.up.append(nn.ModuleList([
                FilmResidualBlock1D(2 * c_out, c_in, cond_dim, kernel_size, n_groups),
                FilmResidualBlock1D(c_in, c_in, cond_dim, kernel_size, n_groups),
                nn.ConvTranspose1d(c_in, c_in, 4, stride=2, padding=1)]))
        self.final = nn.Sequential(Conv1dBlock(down_dims[0], down_dims[0], kernel_size, n_groups),
                                   nn.Conv1d(down_dims[0], action_dim, 1))
        self.downsample_factor = 2 ** (len(down_dims) - 1)

    def forward(self, sample: torch.Tensor, step: torch.Tensor, global_cond: torch.Tensor) -> torch.Tensor:
        if sample.shape[1] % self.downsample_factor:
            raise ValueError(f"chunk length {sample.shape[1]} not divisible by {self.downsample_factor}")
        if step.ndim == 0:
            step = step.expand(sample.shape[0])
        cond = torch.cat([self.step_encoder(step), global_cond], dim=-1)
        x = sample.transpose(1, 2)  # (B, A, T)
        skips = []
        for block1, block2, downsample in self.down:
            x = block2(block1(x, cond), cond)
            skips.append(x)
            x = downsample(x)
        for block in self.mid:
            x = block(x, cond)
        for block1, block2, upsample in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(block2(block1(x, cond), cond))
        return self.final(x).transpose(1, 2)
