"""Scripted episodes of the default scenario, their scored outcome only (stages, stage times, RCM, grasp
depth, energy, ending), for comparing two checkouts: python benchmarks/compare_outcomes.py OUT.json SEEDS DURATION
(run it with each checkout's own install; benchmarks/results/outcomes_9b068c6_vs_main.json compares two)."""
import json, sys
from lapdrake.scenario import load_scenario
from lapdrake.simulation import run_episode
import lapdrake
out = {"lapdrake": lapdrake.__file__, "episodes": []}
for seed in map(int, sys.argv[2].split(",")):
    e = run_episode(load_scenario(), seed, float(sys.argv[3]))
    out["episodes"].append({k: e[k] for k in ("seed", "stages", "stage_times_s", "trocar_violation", "max_rcm_error_mm",
                                              "grasp_depth_mm", "energy", "ended_by")})
json.dump(out, open(sys.argv[1], "w"), indent=1)
