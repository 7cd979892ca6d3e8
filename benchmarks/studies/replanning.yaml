# Replanning: n_exec 3 vs 1 with one checkpoint (the cells share its training). Paper: violations 19 % vs
# 69 %, full approach 81 % vs 31 % (p = 0.01).
study:
  name: replanning
  protocol: {episodes: 16, duration_s: 15.0, first_seed: 0}
  reference:
    label: n_exec = 3
    demos: ../../out/corpus/invivo
    policy_config: ../../diagrams/policy_default.yaml
    phase: oracle
    n_exec: 3
  factors:
  - name: Replanning
    cells:
    - {label: n_exec = 1, n_exec: 1}
