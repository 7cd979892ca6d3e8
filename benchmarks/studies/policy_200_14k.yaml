# The policy issue's closed-loop report on the 200-demonstration corpus trained longer: out/e2e200/ckpt.pt
# (6000 steps, the default config) resumed to 14000 steps (`lapdrake train --data out/e2e200/pairs --config
# diagrams/policy_default.yaml --out out/e2e200/ckpt14k.pt --steps 14000 --resume` on a copy; the LR
# schedule restarts over the longer span). The checkpoint carries its corpus's phase durations, so the
# oracle's clock is the corpus's without a scenario override. Cells: the RCM controller's acceleration
# bound, the TCN phase (trained on this checkpoint's encoder: out/e2e200/phase14k.pt), the latency-faithful
# simulation.
study:
  name: policy_200_14k
  protocol: {episodes: 16, duration_s: 15.0, first_seed: 0}
  reference:
    label: oracle phase
    checkpoint: ../../out/e2e200/ckpt14k.pt
    phase: oracle
  factors:
  - name: Controller
    cells:
    - {label: "tip acceleration <= 2 m/s^2", max_tip_accel_m_s2: 2.0, max_roll_accel_rad_s2: 40.0}
  - name: Phase input
    cells:
    - {label: TCN phase, phase: tcn, phase_checkpoint: ../../out/e2e200/phase14k.pt}
  - name: Latency
    cells:
    - {label: latency-faithful, latency_faithful: true}
