"""lapdrake.learning: the diffusion policy, its training, the phase predictor and the acceptance gates.

- config: typed configs (PolicyConfig, PhaseConfig) loaded from YAML with yaml_load_typed.
- dataset: exported episodes -> observation windows + action chunks; the Normalizer.
- encoders: small CNN, ResNet-18 (torchvision names), DINOv3 ViT-B/16 (official names).
- unet, diffusion: FiLM temporal U-Net; DDPM schedule, DDIM sampling, EMA.
- policy: DiffusionPolicy, checkpoint loading, PolicyRunner (one policy step).
- train: the training loop behind `lapdrake train`.
- phase_tcn: causal TCN phase predictor behind `lapdrake train-phase`; PhaseTracker.
- gates: event-level acceptance gates behind `lapdrake gates`.
- synthetic: synthetic episodes for tests and benchmarks.
"""
