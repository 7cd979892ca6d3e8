# Table 2's deployed configuration (the paper's): a DINOv3 ViT-B/16 with its last block fine-tuned,
# 320x192 frames, the larger U-Net. `weights_path` is taken from the working directory: run the study
# from the repository root with the official DINOv3 ViT-B/16 state dict at that path (nothing is
# downloaded). benchmarks/studies/table2.yaml sets `trainable_blocks` per row.
encoder:
  kind: dinov3_vitb16
  weights_path: out/weights/dinov3_vitb16_pretrain.pth
  feature_dim: 64
  trainable_blocks: 1
unet:
  down_dims: [256, 512, 1024]
  kernel_size: 5
  n_groups: 8
  step_embed_dim: 64
  phase_embed_dim: 16
diffusion:
  num_train_timesteps: 100
  num_inference_steps: 8
  clip_sample: true
data:
  image_height: 192
  image_width: 320
  n_obs: 2
  obs_dt_s: 0.1
  normalizer: minmax
  val_fraction: 0.05
  random_shift_px: 4
train:
  steps: 6000       # table2.yaml keeps the checkpoints of steps 1000-5000 of this run as its MAE rows
  batch_size: 32
  lr: 0.0005
  weight_decay: 1.0e-6
  warmup_steps: 100
  grad_clip_norm: 1.0
  ema_power: 0.75
  ema_max_decay: 0.9999
  seed: 0
  val_every: 500
  val_windows: 128
  checkpoint_every: 500
  num_threads: 0    # 0: the study's resources.train_cpus (lapdrake.evaluation.sweep.train_task)
  amp: true
