# Selection in the deployed loop as a study (issue 21): the checkpoint of `benchmarks/e2e_policy.sh
# out/wide 200 2 14000 diagrams/sim_wide.yaml` and its two blind rows, every cell in the instant and the
# latency-faithful loop on the same 16 seeds (table.md: both columns side by side, Fisher p of each
# blind row against the reference). `lapdrake evaluate --selection` runs the same four cells of the
# selection (the blind rows in the instant loop only) into one selection_deployed.json.
study:
  name: selection_deployed
  scenario: ../../diagrams/sim_wide.yaml
  loops: [instant, latency_faithful]
  protocol: {episodes: 16, duration_s: 15.0, first_seed: 0}
  reference:
    label: policy
    checkpoint: ../../out/wide/ckpt.pt
    phase: oracle
  factors:
  - name: Blind rows
    cells:
    - {label: image held at the first frame, baseline: blind_image}
    - {label: mean demonstration open loop, baseline: open_loop_replay, replay_pairs: ../../out/wide/pairs}
