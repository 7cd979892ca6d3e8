"""Encoders (torchvision / DINOv3 parameter names), the temporal U-Net, the noise schedule and DDIM."""

import pytest
import torch

from lapdrake.learning.config import EncoderConfig
from lapdrake.learning.diffusion import Ema, NoiseSchedule
from lapdrake.learning.encoders import DinoV3ViT, ImageEncoder, count_parameters
from lapdrake.learning.policy import DiffusionPolicy, phase_thermometer
from lapdrake.learning.synthetic import tiny_config
from lapdrake.learning.unet import ConditionalUnet1D

torch.set_num_threads(1)


def test_resnet18_has_torchvision_names_and_round_trips_strictly(tmp_path):
    torch.manual_seed(0)
    encoder = ImageEncoder(EncoderConfig(kind="resnet18"))
    state = encoder.backbone.state_dict()
    for key in ("conv1.weight", "bn1.running_mean", "bn1.num_batches_tracked", "layer1.0.conv1.weight",
                "layer2.0.downsample.0.weight", "layer2.0.downsample.1.running_var", "layer4.1.bn2.bias",
                "fc.weight", "fc.bias"):
        assert key in state, key
    assert count_parameters(encoder.backbone) == 11_689_512  # torchvision resnet18
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    other = ImageEncoder(EncoderConfig(kind="resnet18", weights_path=str(path)))
    other.load_backbone_weights(path)  # strict=True inside
    for key, value in other.backbone.state_dict().items():
        assert torch.equal(value, state[key]), key
    features = other(torch.zeros(2, 3, 64, 96, dtype=torch.uint8))
    assert features.shape == (2, 64)


def test_vit_round_trips_a_saved_state_dict_strictly(tmp_path):
    torch.manual_seed(0)
    config = tiny_config("dinov3_vitb16").encoder
    encoder = ImageEncoder(config)
    path = tmp_path / "vit.pth"
    torch.save(encoder.backbone.state_dict(), path)
    torch.manual_seed(1)
    other = ImageEncoder(config)
    other.load_backbone_weights(path)
    for key, value in other.backbone.state_dict().items():
        assert torch.equal(value, encoder.backbone.state_dict()[key]), key
    with pytest.raises(RuntimeError, match="Missing key"):
        DinoV3ViT(64, 2, 4).load_state_dict({k: v for k, v in torch.load(path).items() if k != "norm.weight"})


def test_vit_tokens_are_cls_registers_then_patches():
    vit = DinoV3ViT(embed_dim=64, depth=1, num_heads=4, patch_size=16, storage_tokens=4)
    tokens = vit(torch.zeros(1, 3, 48, 80))
    assert tokens.shape == (1, 1 + 4 + 3 * 5, 64)


def test_vitb16_matches_official_parameter_layout_and_paper_counts():
    with torch.device("meta"):  # no memory, no init: names and shapes only
        encoder = ImageEncoder(EncoderConfig(kind="dinov3_vitb16", trainable_blocks=1))
    state = encoder.backbone.state_dict()
    expected_shapes = {
        "cls_token": (1, 1, 768), "storage_tokens": (1, 4, 768), "mask_token": (1, 768),
        "patch_embed.proj.weight": (768, 3, 16, 16), "rope_embed.periods": (16,),
        "blocks.0.norm1.weight": (768,), "blocks.0.attn.qkv.weight": (2304, 768),
        "blocks.0.attn.qkv.bias_mask": (2304,), "blocks.11.attn.proj.bias": (768,),
        "blocks.11.ls1.gamma": (768,), "blocks.11.mlp.fc1.weight": (3072, 768),
        "blocks.11.mlp.fc2.weight": (768, 3072), "blocks.11.ls2.gamma": (768,), "norm.bias": (768,)}
    for key, shape in expected_shapes.items():
        assert tuple(state[key].shape) == shape, key
    assert not any(key.startswith("blocks.12") for key in state)
    # Paper Sec. III-D: 7.1 M of 85.7 M backbone parameters train with the last block unfrozen.
    assert round(count_parameters(encoder.backbone) / 1e6, 1) == 85.7
    assert round(count_parameters(encoder.backbone, trainable_only=True) / 1e6, 1) == 7.1


def test_unfreezing_last_block_trains_only_block_11_and_final_norm():
    with torch.device("meta"):
        k1 = ImageEncoder(EncoderConfig(kind="dinov3_vitb16", trainable_blocks=1))
        k0 = ImageEncoder(EncoderConfig(kind="dinov3_vitb16", trainable_blocks=0))
        k2 = ImageEncoder(EncoderConfig(kind="dinov3_vitb16", trainable_blocks=2))
    trainable = {n for n, p in k1.backbone.named_parameters() if p.requires_grad}
    assert trainable and all(n.startswith(("blocks.11.", "norm.")) for n in trainable)
    assert count_parameters(k0.backbone, trainable_only=True) == 0
    block = sum(p.numel() for p in k1.backbone.blocks[11].parameters())
    norm = sum(p.numel() for p in k1.backbone.norm.parameters())
    assert count_parameters(k1, True) - count_parameters(k0, True) == block + norm
    assert count_parameters(k2, True) - count_parameters(k1, True) == block


def test_frozen_vit_blocks_get_no_gradient():
    torch.manual_seed(0)
    encoder = ImageEncoder(tiny_config("dinov3_vitb16").encoder)  # depth 2, last block trainable
    encoder(torch.rand(2, 3, 32, 48)).sum().backward()
    assert all(p.grad is None for p in encoder.backbone.blocks[0].parameters())
    assert all(p.grad is not None for p in encoder.backbone.blocks[1].parameters())
    assert encoder.head.key.weight.grad is not None


@pytest.mark.parametrize("down_dims", [[16], [16, 32], [16, 32, 64]])
def test_unet_predicts_noise_of_the_chunk_shape(down_dims):
    unet = ConditionalUnet1D(action_dim=11, global_cond_dim=20, down_dims=down_dims, step_embed_dim=16)
    out = unet(torch.randn(3, 16, 11), torch.tensor([0, 50, 99]), torch.randn(3, 20))
    assert out.shape == (3, 16, 11)


def test_unet_rejects_chunk_not_divisible_by_downsampling():
    unet = ConditionalUnet1D(11, 4, down_dims=[16, 32, 64], step_embed_dim=16)
    with pytest.raises(ValueError, match="divisible"):
        unet(torch.randn(1, 10, 11), torch.tensor([1]), torch.randn(1, 4))


def test_squared_cosine_schedule_and_ddim_timesteps():
    schedule = NoiseSchedule(100, 8)
    abar = schedule.alphas_cumprod
    assert abar.shape == (100,) and torch.all(abar[1:] < abar[:-1])
    assert abar[0] > 0.999 and abar[-1] < 1e-3
    assert schedule.inference_timesteps.tolist() == [84, 72, 60, 48, 36, 24, 12, 0]


def test_ddim_sampling_is_deterministic_with_a_fixed_generator():
    torch.manual_seed(0)
    config = tiny_config()
    policy = DiffusionPolicy(config).eval()
    cond_dim = (config.data.n_obs * (config.encoder.feature_dim + 8) + config.unet.phase_embed_dim + 2)
    cond = torch.randn(2, cond_dim)
    a = policy.sample_from_condition(cond, torch.Generator().manual_seed(7))
    b = policy.sample_from_condition(cond, torch.Generator().manual_seed(7))
    c = policy.sample_from_condition(cond, torch.Generator().manual_seed(8))
    assert a.shape == (2, 16, 11)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert a.abs().max() <= 1.0 + 1e-5  # clipped to the normalised range


def test_phase_thermometer_is_ordinal():
    code = phase_thermometer(torch.tensor([0.0, 1.0, 2.0, 3.0, 7.0]))
    assert code.tolist() == [[0, 0, 0], [1, 0, 0], [1, 1, 0], [1, 1, 1], [1, 1, 1]]


def test_ema_follows_weights_with_warmup_decay():
    model = torch.nn.Linear(2, 1)
    ema = Ema(model, power=0.75)
    assert ema.decay() == 0.0  # the first update copies
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema.update(model)
    assert torch.equal(ema.model.weight, model.weight)
    with torch.no_grad():
        model.weight.fill_(3.0)
    ema.update(model)
    assert 1.0 < float(ema.model.weight[0, 0]) < 3.0
