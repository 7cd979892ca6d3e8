# The paper's Table 2 (the ex-vivo configuration ablation) as one study: every row lapdrake can run, on
# the same 16 seeds of 15 s, in both loops (instant, and the rig's latencies in simulated time), with the
# blind rows and the offline-MAE rows. GR00T-H (a VLA) is the one row lapdrake cannot run.
#
#   lapdrake sweep benchmarks/studies/table2.yaml --plan                       # cells, trainings, wall time
#   lapdrake sweep benchmarks/studies/table2.yaml --out benchmarks/results/table2 --ray-address HOST:PORT
#
# Run from the repository root (the policy configs' weights paths are taken from it). Run again to
# resume: a finished cell, a training, a phase TCN are never recomputed. Writes table.md, table.csv,
# table.tex, study.json (every episode, the Spearman correlations) and mae_scatter.png.
#
# Inputs (none is downloaded):
# - out/corpus/exvivo_wide: ex-vivo-logger demonstrations on the wide scene (diagrams/sim_wide.yaml):
#     lapdrake demos --scenario diagrams/sim_wide.yaml --layout exvivo --episodes 200 --out out/corpus/exvivo_wide
# - out/pairs/exvivo_wide: their pairs for the open-loop replay row:
#     lapdrake replay out/corpus/exvivo_wide --export out/pairs/exvivo_wide
# - out/weights/dinov3_vitb16_pretrain.pth and out/weights/resnet18-f37072fd.pth (table2_policy_*.yaml).
#
# What each factor tests, against the paper's figure (reference row 19 % violations, 81 % full approach):
# - Model: ResNet-18 88 % violations; DINOv3 frozen 6 % violations, 44 % full approach.
# - Phase input: TCN on demonstration video lift 31 % (p = 0.01); TCN in the simulator's own domain 38 %
#   (p = 0.03). `phase_train: demos` trains the TCN on the pairs the row's policy trained on, `sim` on
#   scripted episodes of this study's scenario rendered by its SimStation camera (phase_sim below); both
#   with the policy's encoder frozen, as `lapdrake train-phase --encoder-ckpt` does.
# - Unfrozen DINOv3 blocks 0-4: violations 6, 19, 19, 56, 69 %; MAE 0.152 ... 0.142 (lower MAE, more
#   violations: the offline-vs-closed-loop question, with the MAE rows below).
# - Latency matching: only the training pairs change (exported with every channel unshifted); the
#   closed loop keeps the deployed compensator. Paper: lift 81 % vs 19 % (p = 0.001). The run-time
#   variant (the compensator unshifted too) is its own factor.
# - Replanning: n_exec 3 vs 1, violations 19 % vs 69 %, full approach 81 % vs 31 % (p = 0.01).
# - Training steps: the reference run's checkpoints at 1000-5000 steps (no retraining) add rows of
#   differing MAE for Spearman's ρ of MAE against violations and governor aborts.
study:
  name: table2
  scenario: ../../diagrams/sim_wide.yaml
  logger_generation: exvivo
  protocol: {episodes: 16, duration_s: 15.0, first_seed: 0}
  # A DINOv3 training wants a GPU; on a CPU-only cluster set train_gpus: 0 (Ray refuses a task no node
  # can place, and the sweep reports it).
  resources: {train_cpus: 4.0, train_gpus: 1.0, eval_cpus: 1.0}
  # The simulator-domain TCN's episodes: seeds 1000-1015, apart from the evaluation's 0-15.
  phase_sim: {episodes: 16, first_seed: 1000, duration_s: 15.0, steps: 1000}
  loops: [instant, latency_faithful]
  reference:
    label: DP, DINOv3, last block unfrozen
    demos: ../../out/corpus/exvivo_wide
    policy_config: table2_policy_dinov3.yaml
    trainable_blocks: 1
    latency_matching: true
    phase: oracle          # the paper's manual phase: in simulation read from the simulator state
    n_exec: 3
  factors:
  - name: Model
    cells:
    - {label: "DP, ResNet-18", policy_config: table2_policy_resnet18.yaml}
    - {label: "DP, DINOv3 frozen", trainable_blocks: 0}
  - name: Phase input
    cells:
    - {label: TCN (demo video), phase_train: demos}
    - {label: TCN (simulator), phase_train: sim}
  - name: Unfrozen DINOv3 blocks
    cells:
    - {label: None (frozen), trainable_blocks: 0}      # the Model factor's training: shared, not retrained
    - {label: Last 2 blocks, trainable_blocks: 2}
    - {label: Last 3 blocks, trainable_blocks: 3}
    - {label: Last 4 blocks, trainable_blocks: 4}
  - name: Latency matching
    cells:
    - {label: Without, latency_matching: false}
  - name: Run-time latency matching
    cells:
    - {label: Compensator unshifted, runtime_latency_matching: false}
  - name: Replanning
    cells:
    - {label: n_exec = 1, n_exec: 1}
  - name: Training steps
    checkpoint_steps: [1000, 2000, 3000, 4000, 5000]
  - name: Blind rows
    cells:
    - {label: First frame held, baseline: blind_image}
    - {label: Mean demonstration replay, baseline: open_loop_replay, replay_pairs: ../../out/pairs/exvivo_wide}
