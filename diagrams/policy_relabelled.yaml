# The default policy config (diagrams/policy_default.yaml) trained on demonstrations that match the arm
# (issue 21, docs/latency-execution.md): each arm's tip actions relabelled to the command whose FR3
# response (85 ms delay + 205 ms first-order lag) reaches the demonstrated motion. Only `data:
# relabel_arm_response` differs from the default.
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
  relabel_arm_response: true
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
