"""Closed-loop selection at scale: the paper's simulator protocol as a library, run on Ray.

The paper (§III-D, Table 2) selects its policy by closed-loop simulation under one fixed protocol:
16 seeded episodes of 15 s per configuration, each scored by the StageMonitor's latched stages (grasp,
lift ≥ 10 mm, at site, jaw on tissue, cut) and one hard failure, the trocar violation (RCM error above
10 mm ends the episode). Progress counts only violation-free episodes. The selection criterion is the
*full approach* — lift ∧ at site ∧ jaw on tissue, without a violation — the furthest stage the simulator
scores reliably. Counts are reported with Wilson 95 % intervals; two configurations are compared with
Fisher's exact test (both from scipy, `stats`).

- `stats`: counts, Wilson intervals and Fisher p-values of a list of episode summaries (pure).
- `engine`: runs independent tasks one per process on Ray (a local Ray by default, a cluster when given an
  address), or in this process when one worker and no address are asked for; the same task function
  either way. pydrake's MonteCarloSimulation is serial and Python systems cannot run on threads, so
  parallel episodes are processes, each building its own diagram.
- `evaluate`: `lapdrake evaluate`, one task per episode (`simulation.run_episode`), one JSON per
  episode written as it finishes, resumable and deterministic per seed, and the summary.
- `timeline`: the stage-timeline plot of an evaluation.
- `sweep`: `lapdrake sweep`, a study of configurations (train or reuse a checkpoint, evaluate it), one
  task per cell, and the Table-2 layout as Markdown, CSV and LaTeX.
- `ship`: the selected checkpoint as the package ships it (fp16 weights, checked) with its card, from
  its selection_deployed.json (benchmarks/ship_policy.py; `--policy selected` runs it).
"""
