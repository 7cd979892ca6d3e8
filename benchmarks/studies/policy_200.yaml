# The policy issue's closed-loop report on the 200-demonstration checkpoint (benchmarks/e2e_policy.sh
# out/e2e200 200 2: 200 scripted in-vivo-layout demonstrations of 15 s from seed 100, the default config,
# 6000 steps), with the oracle phase; then the same evaluation with the causal TCN phase predictor
# (`lapdrake train-phase` on the same pairs, this checkpoint's encoder frozen), and with the SimStation's
# latency-faithful option on (the FR3's 85 ms + 205 ms command response and the measured CPU inference
# time in simulated time). Issue 12 asks for each of these.
study:
  name: policy_200
  protocol: {episodes: 16, duration_s: 15.0, first_seed: 0}
  reference:
    label: oracle phase
    checkpoint: ../../out/e2e200/ckpt.pt
    phase: oracle
  factors:
  - name: Phase input
    cells:
    - {label: TCN phase, phase: tcn, phase_checkpoint: ../../out/e2e200/phase.pt}
  - name: Latency
    cells:
    - {label: latency-faithful, latency_faithful: true}
