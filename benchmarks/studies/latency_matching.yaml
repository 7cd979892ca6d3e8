# Latency matching on vs off, trained on an ex-vivo-logger corpus (depth lag ~349 ms) and run with the
# ex-vivo logger in the simulator: the condition where the paper found lift 81 % vs 19 % (p = 0.001).
# "Without" exports the training pairs with every channel's latency zeroed; the closed loop keeps the
# deployed compensator (the paper's ablation: only the training data change). The run-time variant is
# the factor `runtime_latency_matching: false` (benchmarks/studies/table2.yaml). Results written before
# this change (benchmarks/results/study_latency_matching*) zeroed the run-time table too.
study:
  name: latency_matching
  logger_generation: exvivo
  protocol: {episodes: 16, duration_s: 15.0, first_seed: 0}
  resources: {train_cpus: 1.0, train_gpus: 0.0, eval_cpus: 1.0}
  reference:
    label: With
    demos: ../../out/corpus/exvivo
    policy_config: ../../diagrams/policy_default.yaml
    latency_matching: true
    phase: oracle
    n_exec: 3
  factors:
  - name: Latency matching
    cells:
    - {label: Without, latency_matching: false}
