# Diffusion policy training config: the CPU default (small CNN, half-resolution frames).
# Loaded with yaml_load_typed into lapdrake.learning.config.PolicyConfig; an unknown key is an error.
# The paper's configuration: encoder.kind dinov3_vitb16 with weights_path set to a local DINOv3 file,
# trainable_blocks 1, data.image_height 192 / image_width 320, unet.down_dims [256, 512, 1024].
encoder:
  kind: small_cnn
  weights_path: null
  feature_dim: 64
  trainable_blocks: 1
  small_cnn_channels: [16, 32, 64, 128]
  keypoints: 32
unet:
  down_dims: [64, 128, 256]
  kernel_size: 5
  n_groups: 8
  step_embed_dim: 64
  phase_embed_dim: 16
diffusion:
  num_train_timesteps: 100
  num_inference_steps: 8
  clip_sample: true
data:
  image_height: 96
  image_width: 160
  n_obs: 2
  obs_dt_s: 0.1
  normalizer: minmax
  val_fraction: 0.05
  random_shift_px: 4
train:
  steps: 6000       # 40 demos: val MAE 0.175 at 2000 steps, 0.063 at 6000 (lift 0/16 -> 14/16 in closed loop); ~20 min on 1 CPU thread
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
  num_threads: 1  # CPU: 1 thread; libgomp's spinning barriers make 2 threads ~15x slower when other jobs share the 2 cores
  amp: true
