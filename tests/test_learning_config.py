"""Typed policy configs: the default YAML loads, unknown keys fail naming the key."""

import pathlib

import pytest

from lapdrake.learning.config import (PhaseConfig, PolicyConfig, config_from_yaml, config_to_yaml,
                                      load_config)

REPO = pathlib.Path(__file__).resolve().parents[1]


def test_default_yaml_loads_into_policy_config():
    config = load_config(REPO / "diagrams" / "policy_default.yaml")
    assert isinstance(config, PolicyConfig)
    assert config.encoder.kind == "small_cnn"
    assert config.diffusion.num_train_timesteps == 100 and config.diffusion.num_inference_steps == 8
    assert config.data.n_obs == 2


def test_unknown_top_level_key_fails_naming_it(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("train:\n  steps: 3\nbogus_section: 1\n")
    with pytest.raises(ValueError, match="bogus_section"):
        load_config(path)


def test_unknown_nested_key_fails_naming_it(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("encoder:\n  kind: resnet18\n  trainable_blokcs: 2\n")
    with pytest.raises(ValueError, match="trainable_blokcs"):
        load_config(path)


def test_bad_encoder_kind_is_rejected(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("encoder:\n  kind: vgg16\n")
    with pytest.raises(ValueError, match="vgg16"):
        load_config(path)


def test_config_round_trips_through_yaml_text():
    config = PolicyConfig()
    config.encoder.kind = "dinov3_vitb16"
    config.unet.down_dims = [32, 64]
    assert config_from_yaml(config_to_yaml(config)) == config
    assert config_from_yaml(config_to_yaml(PhaseConfig()), PhaseConfig) == PhaseConfig()


@pytest.mark.parametrize("text, key", [
    ("train: {steps: 0}\n", "train.steps"),
    ("train: {lr: .nan}\n", "train.lr"),
    ("train: {lr: -0.1}\n", "train.lr"),
    ("train: {ema_max_decay: 1.0}\n", "train.ema_max_decay"),
    ("train: {batch_size: -4}\n", "train.batch_size"),
])
def test_training_values_out_of_range_are_refused_naming_the_key(tmp_path, text, key):
    from lapdrake.learning.config import load_config
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=key.replace(".", r"\.")):
        load_config(path)


def test_relabelled_yaml_is_the_default_but_the_arm_relabel():
    default = load_config(REPO / "diagrams" / "policy_default.yaml")
    relabelled = load_config(REPO / "diagrams" / "policy_relabelled.yaml")
    assert relabelled.data.relabel_arm_response and not default.data.relabel_arm_response
    relabelled.data.relabel_arm_response = False
    assert relabelled == default
