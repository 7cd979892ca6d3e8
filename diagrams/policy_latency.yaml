# Policy step latency, ms: observation window -> 16-step chunk (resize, encode, condition, 8 DDIM passes),
# per encoder kind and device. `station.latency_faithful` draws each simulated inference delay from it
# (log-normal through p50 and p95; lapdrake.latency.policy_step_latency_ms).
# Measured with benchmarks/bench_policy_latency.py, steady case (one new frame per step, the other cached,
# as at 10 Hz). Re-measure on your own machine and edit this file, or give
# station.latency_faithful.inference_ms: [p50, p95].
small_cnn:
  # --threads 1 (control.policy_num_threads), torch 2.13 CPU, the 2-core shared machine, load 2.8,
  # 2026-12-16. With 2 threads under load 4.9 it was 883 / 3014 ms: the simulation's own core matters.
  cpu: {p50_ms: 91.3, p95_ms: 117.5}
dinov3_vitb16:
  cpu: {p50_ms: 432.8, p95_ms: 444.6}  # the same run: random init, 320x192, last block trainable
  cuda: {p50_ms: 23.5, p95_ms: 23.5}   # the paper's median on an RTX 4090 (no spread published)
