# Run-time phase input: the simulator's oracle vs the causal TCN on the endoscope (one checkpoint).
# Paper: the TCN trained on demonstration video cut lift from 81 % to 31 % (p = 0.01).
study:
  name: phase_input
  protocol: {episodes: 16, duration_s: 15.0, first_seed: 0}
  reference:
    label: Oracle phase
    demos: ../../out/corpus/invivo
    policy_config: ../../diagrams/policy_default.yaml
    phase: oracle
    n_exec: 3
  factors:
  - name: Phase input
    cells:
    - {label: TCN, phase: tcn, phase_checkpoint: ../../out/phase.pt}
