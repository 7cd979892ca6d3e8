"""Image encoders, selected by `EncoderConfig.kind`.

- `small_cnn`: four stride-2 conv stages and a spatial-softmax head; the CPU default.
- `resnet18`: lapdrake's own ResNet-18 whose parameter names are torchvision's (`conv1`, `bn1`,
  `layer1.0.conv1`, ..., `fc`), so a local torchvision state dict loads with `strict=True`.
  torchvision itself is not a dependency (it does not import beside the CPU torch build here).
- `dinov3_vitb16`: lapdrake's own DINOv3 ViT-B/16 whose parameter names are those of the official
  `dinov3_vitb16` backbone (facebookresearch/dinov3 `DinoVisionTransformer` with the hub settings:
  4 storage (register) tokens, token order [CLS, registers, patches], axial RoPE with base 100 and
  "separate" coordinate normalisation, LayerScale 1e-5, LayerNorm eps 1e-5, masked key bias in `qkv`),
  read from public code. An attention pool over the patch tokens gives the feature. Only the last
  `trainable_blocks` blocks (`blocks.{12-k} .. blocks.11`) and the final `norm` train.

Every `ImageEncoder` takes uint8 or [0, 1] float images (B, 3, H, W), normalises them with the ImageNet
mean/std, and returns (B, feature_dim). `pooled_features` returns the backbone's own pooled feature
(global average for CNNs, the CLS token for the ViT), which the phase TCN reads from a frozen backbone.
"""

from __future__ import annotations

import math
import os

import torch
import torch.nn.functional as F
from torch import nn

from lapdrake.learning.config import EncoderConfig
from lapdrake.learning.files import load_weights_file

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


# --------------------------------------------------------------------------------------------------
# Heads.

class SpatialSoftmax(nn.Module):
    """Keypoints (expected image coordinates of K softmax maps) plus the global average of the features."""

    def __init__(self, in_channels: int, keypoints: int):
        super().__init__()
        self.keypoint_conv = nn.Conv2d(in_channels, keypoints, kernel_size=1)
        self.out_dim = 2 * keypoints + in_channels

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        b, _, h, w = features.shape
        logits = self.keypoint_conv(features).flatten(2)  # (B, K, h*w)
        attention = logits.softmax(-1)
        ys = torch.linspace(-1.0, 1.0, h, device=features.device, dtype=features.dtype)
        xs = torch.linspace(-1.0, 1.0, w, device=features.device, dtype=features.dtype)
        grid_y, grid_x = torch.meshgrid(ys, xs, indexing="ij")
        expected_x = (attention * grid_x.reshape(1, 1, -1)).sum(-1)
        expected_y = (attention * grid_y.reshape(1, 1, -1)).sum(-1)
        return torch.cat([expected_x, expected_y, features.mean((2, 3))], dim=1)


class AttentionPool(nn.Module):
    """Multi-head attention pooling of tokens (B, N, D) -> (B, D) with one learned query per head."""

    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"attention pool: dim {dim} is not a multiple of {num_heads} heads")
        self.num_heads = num_heads
        self.key = nn.Linear(dim, dim)
        self.query = nn.Parameter(torch.randn(num_heads, dim // num_heads) * 0.02)
        self.out_dim = dim

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        b, n, d = tokens.shape
        head_dim = d // self.num_heads
        keys = self.key(tokens).reshape(b, n, self.num_heads, head_dim)
        logits = torch.einsum("bnhc,hc->bhn", keys, self.query) / math.sqrt(head_dim)
        weights = logits.softmax(-1)
        values = tokens.reshape(b, n, self.num_heads, head_dim)
        return torch.einsum("bhn,bnhc->bhc", weights, values).reshape(b, d)


# --------------------------------------------------------------------------------------------------
# Small CNN.

class SmallCnn(nn.Module):
    def __init__(self, channels):
        super().__init__()
        layers, previous = [], 3
        for c in channels:
            layers += [nn.Conv2d(previous, c, 3, stride=2, padding=1), nn.GroupNorm(min(8, c), c), nn.ReLU()]
            previous = c
        self.stages = nn.Sequential(*layers)
        self.out_channels = previous

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(x)


# --------------------------------------------------------------------------------------------------
# ResNet-18 with torchvision's parameter names.

class BasicBlock(nn.Module):
    def __init__(self, in_planes: int, planes: int, stride: int = 1):
        super().__init__()
        self.conv1 = nn.Conv2d(in_planes, planes, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = None
        if stride != 1 or in_planes != planes:
            self.downsample = nn.Sequential(nn.Conv2d(in_planes, planes, 1, stride=stride, bias=False),
                                            nn.BatchNorm2d(planes))

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class ResNet18(nn.Module):
    """torchvision's resnet18 layout. `fc` (512 -> 1000) exists only so a torchvision state dict loads
    strictly; the encoder reads the layer4 feature map and never trains `fc`."""

    def __init__(self, frozen_batchnorm: bool = True):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, stride=2, padding=3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, stride=2, padding=1)
        self.layer1 = nn.Sequential(BasicBlock(64, 64), BasicBlock(64, 64))
        self.layer2 = nn.Sequential(BasicBlock(64, 128, 2), BasicBlock(128, 128))
        self.layer3 = nn.Sequential(BasicBlock(128, 256, 2), BasicBlock(256, 256))
        self.layer4 = nn.Sequential(BasicBlock(256, 512, 2), BasicBlock(512, 512))
        self.avgpool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(512, 1000)
        self.out_channels = 512
        self.frozen_batchnorm = frozen_batchnorm
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
        self.fc.requires_grad_(False)
        if frozen_batchnorm:
            for m in self.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.requires_grad_(False)

    def train(self, mode: bool = True):
        super().train(mode)
        if self.frozen_batchnorm:
            for m in self.modules():
                if isinstance(m, nn.BatchNorm2d):
                    m.eval()
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.maxpool(self.relu(self.bn1(self.conv1(x))))
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


# --------------------------------------------------------------------------------------------------
# DINOv3 ViT with the official parameter names.

def _rope_rotate_half(x: torch.Tensor) -> torch.Tensor:
    x1, x2 = x.chunk(2, dim=-1)
    return torch.cat([-x2, x1], dim=-1)


class RopePositionEmbedding(nn.Module):
    """Axial 2-D RoPE over the patch grid; `periods` is a persistent buffer as in the official model."""

    def __init__(self, embed_dim: int, num_heads: int, base: float = 100.0):
        super().__init__()
        head_dim = embed_dim // num_heads
        if head_dim % 4:
            raise ValueError("RoPE needs a head dimension divisible by 4")
        periods = base ** (2 * torch.arange(head_dim // 4, dtype=torch.float32) / (head_dim // 2))
        self.register_buffer("periods", periods, persistent=True)

    def forward(self, h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
        dd = dict(device=self.periods.device, dtype=torch.float32)
        coords_h = torch.arange(0.5, h, **dd) / h  # "separate" normalisation
        coords_w = torch.arange(0.5, w, **dd) / w
        coords = torch.stack(torch.meshgrid(coords_h, coords_w, indexing="ij"), dim=-1).flatten(0, 1)
        coords = 2.0 * coords - 1.0  # (h*w, 2) in [-1, 1]
        angles = 2 * math.pi * coords[:, :, None] / self.periods[None, None, :]
        angles = angles.flatten(1, 2).tile(2)  # (h*w, head_dim)
        return torch.sin(angles), torch.cos(angles)


class LinearKMaskedBias(nn.Linear):
    """qkv projection whose key bias is masked out by the `bias_mask` buffer (1, 0, 1 per third)."""

    def __init__(self, in_features: int, out_features: int, bias: bool = True):
        super().__init__(in_features, out_features, bias=bias)
        if bias:
            mask = torch.ones(out_features)
            mask[out_features // 3:2 * out_features // 3] = 0
            self.register_buffer("bias_mask", mask)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        bias = self.bias * self.bias_mask.to(self.bias.dtype) if self.bias is not None else None
        return F.linear(x, self.weight, bias)


class SelfAttention(nn.Module):
    def __init__(self, dim: int, num_heads: int):
        super().__init__()
        self.num_heads = num_heads
        self.qkv = LinearKMaskedBias(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, rope: tuple[torch.Tensor, torch.Tensor]) -> torch.Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(x).reshape(b, n, 3, self.num_heads, d // self.num_heads).unbind(2)
        q, k, v = (t.transpose(1, 2) for t in (q, k, v))  # (B, heads, N, head_dim)
        sin, cos = rope
        prefix = n - sin.shape[0]  # CLS and registers carry no position
        sin, cos = sin.to(q.dtype), cos.to(q.dtype)
        q = torch.cat([q[:, :, :prefix], q[:, :, prefix:] * cos + _rope_rotate_half(q[:, :, prefix:]) * sin], 2)
        k = torch.cat([k[:, :, :prefix], k[:, :, prefix:] * cos + _rope_rotate_half(k[:, :, prefix:]) * sin], 2)
        out = F.scaled_dot_product_attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(b, n, d))


class LayerScale(nn.Module):
    def __init__(self, dim: int, init_value: float = 1e-5):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), init_value))

    def forward(self, x):
        return x * self.gamma


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, dim)

    def forward(self, x):
        return self.fc2(self.act(self.fc1(x)))


class SelfAttentionBlock(nn.Module):
    def __init__(self, dim: int, num_heads: int, ffn_ratio: float = 4.0):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=1e-5)
        self.attn = SelfAttention(dim, num_heads)
        self.ls1 = LayerScale(dim)
        self.norm2 = nn.LayerNorm(dim, eps=1e-5)
        self.mlp = Mlp(dim, int(dim * ffn_ratio))
        self.ls2 = LayerScale(dim)

    def forward(self, x, rope):
        x = x + self.ls1(self.attn(self.norm1(x), rope))
        return x + self.ls2(self.mlp(self.norm2(x)))


class PatchEmbed(nn.Module):
    def __init__(self, patch_size: int, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x):
        x = self.proj(x)  # (B, D, h, w)
        return x.flatten(2).transpose(1, 2), x.shape[2], x.shape[3]


class DinoV3ViT(nn.Module):
    """DINOv3 ViT backbone (defaults: ViT-B/16, 4 registers); `forward` returns the normed tokens
    (B, 1 + registers + patches, D) in the order [CLS, registers, patches]."""

    def __init__(self, embed_dim: int = 768, depth: int = 12, num_heads: int = 12, patch_size: int = 16,
                 storage_tokens: int = 4):
        super().__init__()
        self.embed_dim, self.patch_size, self.n_storage_tokens = embed_dim, patch_size, storage_tokens
        self.patch_embed = PatchEmbed(patch_size, embed_dim)
        self.cls_token = nn.Parameter(torch.empty(1, 1, embed_dim))
        if storage_tokens:
            self.storage_tokens = nn.Parameter(torch.empty(1, storage_tokens, embed_dim))
        self.rope_embed = RopePositionEmbedding(embed_dim, num_heads)
        self.blocks = nn.ModuleList(SelfAttentionBlock(embed_dim, num_heads) for _ in range(depth))
        self.norm = nn.LayerNorm(embed_dim, eps=1e-5)
        self.mask_token = nn.Parameter(torch.empty(1, embed_dim))
        self._init_weights()

    def _init_weights(self):
        if self.cls_token.is_meta:
            return
        nn.init.normal_(self.cls_token, std=0.02)
        if self.n_storage_tokens:
            nn.init.normal_(self.storage_tokens, std=0.02)
        nn.init.zeros_(self.mask_token)
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.trunc_normal_(m.weight, std=0.02)
                nn.init.zeros_(m.bias)

    def set_trainable_blocks(self, k: int) -> None:
        """Freezes everything but the last `k` blocks and, when k > 0, the final norm."""
        self.requires_grad_(False)
        if k > 0:
            for block in self.blocks[len(self.blocks) - k:]:
                block.requires_grad_(True)
            self.norm.requires_grad_(True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Frozen leading layers run without autograd: only the trainable tail keeps activations.
        grad = torch.is_grad_enabled()
        first_trainable = next((i for i, blk in enumerate(self.blocks)
                                if any(p.requires_grad for p in blk.parameters())), len(self.blocks))
        embed_trains = self.patch_embed.proj.weight.requires_grad or self.cls_token.requires_grad
        with torch.set_grad_enabled(grad and embed_trains):
            patches, h, w = self.patch_embed(x)
            b = patches.shape[0]
            prefix = [self.cls_token.expand(b, -1, -1) + 0 * self.mask_token]
            if self.n_storage_tokens:
                prefix.append(self.storage_tokens.expand(b, -1, -1))
            tokens = torch.cat(prefix + [patches], dim=1)
        rope = self.rope_embed(h, w)
        for i, block in enumerate(self.blocks):
            with torch.set_grad_enabled(grad and i >= first_trainable):
                tokens = block(tokens, rope)
        with torch.set_grad_enabled(grad and self.norm.weight.requires_grad):
            return self.norm(tokens)


# --------------------------------------------------------------------------------------------------
# The encoder the policy uses.

class ImageEncoder(nn.Module):
    """Backbone + head + projection to `feature_dim`; see the module docstring."""

    def __init__(self, config: EncoderConfig):
        super().__init__()
        self.config = config
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).reshape(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).reshape(1, 3, 1, 1), persistent=False)
        if config.kind == "small_cnn":
            self.backbone = SmallCnn(config.small_cnn_channels)
            self.head = SpatialSoftmax(self.backbone.out_channels, config.keypoints)
        elif config.kind == "resnet18":
            self.backbone = ResNet18(config.resnet_frozen_batchnorm)
            self.head = SpatialSoftmax(self.backbone.out_channels, config.keypoints)
        elif config.kind == "dinov3_vitb16":
            self.backbone = DinoV3ViT(config.vit_embed_dim, config.vit_depth, config.vit_num_heads,
                                      config.vit_patch_size, config.vit_storage_tokens)
            self.backbone.set_trainable_blocks(config.trainable_blocks)
            self.head = AttentionPool(config.vit_embed_dim, config.vit_pool_heads)
        else:
            raise ValueError(f"unknown encoder kind {config.kind!r}")
        self.proj = nn.Linear(self.head.out_dim, config.feature_dim)

    @property
    def is_vit(self) -> bool:
        return isinstance(self.backbone, DinoV3ViT)

    def load_backbone_weights(self, path: str | os.PathLike) -> None:
        """Loads a local torchvision / official DINOv3 state dict into the backbone, strictly."""
        state = load_weights_file(path, "backbone state dict")
        for key in ("state_dict", "model", "teacher"):
            if isinstance(state, dict) and key in state and isinstance(state[key], dict):
                state = state[key]
        self.backbone.load_state_dict(state, strict=True)

    def preprocess(self, images: torch.Tensor) -> torch.Tensor:
        if images.dtype == torch.uint8:
            images = images.float() / 255.0
        return (images - self.mean) / self.std

    def backbone_output(self, images: torch.Tensor) -> torch.Tensor:
        return self.backbone(self.preprocess(images))

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        out = self.backbone_output(images)
        if self.is_vit:
            out = out[:, 1 + self.backbone.n_storage_tokens:]  # patch tokens
        return self.proj(self.head(out))

    @torch.no_grad()
    def pooled_features(self, images: torch.Tensor) -> torch.Tensor:
        out = self.backbone_output(images)
        return out[:, 0] if self.is_vit else out.mean((2, 3))

    @property
    def pooled_dim(self) -> int:
        return self.config.vit_embed_dim if self.is_vit else self.backbone.out_channels


def build_encoder(config: EncoderConfig, load_weights: bool = True) -> ImageEncoder:
    encoder = ImageEncoder(config)
    if load_weights and config.weights_path:
        encoder.load_backbone_weights(config.weights_path)
    return encoder


def count_parameters(module: nn.Module, trainable_only: bool = False) -> int:
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)
