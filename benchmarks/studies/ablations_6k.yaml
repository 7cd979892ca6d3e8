# The ablations that need no new training, on one existing checkpoint: the default policy trained 6000 steps on 40
# in-vivo-layout demonstrations (benchmarks/e2e_policy.sh OUT 40; copied to out/checkpoints/), the
# checkpoint of benchmarks/results/closed_loop_policy_6k_40demos_*.json.
# - Replanning, n_exec 3 vs 1. n_exec = 1 replans every action period, which is what lapdrake's executor
#   did for any n_exec before it committed (issue 12). Paper: violations 19 % vs 69 %, full approach
#   81 % vs 31 % (p = 0.01).
# - Phase input: the simulator's oracle vs the causal TCN on the endoscope, trained (1000 steps, 45 s) on
#   the same 40 demonstrations with this checkpoint's encoder frozen:
#     lapdrake replay DEMOS --export out/pairs/invivo40
#     lapdrake train-phase --data out/pairs/invivo40 --out out/checkpoints/phase_6k_40demos.pt \
#         --encoder-ckpt out/checkpoints/policy_6k_40demos.pt
#   Paper: the TCN trained on demonstration video cut lift from 81 % to 31 % (p = 0.01).
# - (below, commented out) the RCM controller's tip-speed limit: lapdrake's default 150 mm/s against the
#   paper's FR3 controller limit of 50 mm/s ("j0 absorbs the difference", demonstrations up to 110 mm/s).
study:
  name: ablations_6k
  protocol: {episodes: 16, duration_s: 15.0, first_seed: 0}
  reference:
    label: n_exec = 3
    checkpoint: ../../out/checkpoints/policy_6k_40demos.pt
    phase: oracle
    n_exec: 3
  factors:
  - name: Replanning
    cells:
    - {label: n_exec = 1, n_exec: 1}
  - name: Phase input
    cells:
    - {label: TCN phase, phase: tcn, phase_checkpoint: ../../out/checkpoints/phase_6k_40demos.pt}
# A third factor, the controller limit, is ready but was not run on 16 episodes this session (on 2 seeds
# 50 mm/s lowered the peak RCM error from 1.9/5.6 mm to 0.35/0.8 mm and lost the cut site):
#  - name: Controller limit
#    cells:
#    - {label: 50 mm/s tip speed, max_tip_speed_m_s: 0.05}
