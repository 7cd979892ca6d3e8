"""Episodes of the default scenario, their scored outcome only (stages, stage times, RCM, grasp depth,
energy, ending), for comparing two checkouts (run it with each checkout's own install):

    python benchmarks/compare_outcomes.py OUT.json SEEDS DURATION [POLICY_CHECKPOINT]

Scripted, or with POLICY_CHECKPOINT the policy driving on the oracle phase. Each episode also sets
scenario.seed to its seed: code before issue 21 seeded the policy's DDIM noise from scenario.seed (every
episode the same noise), code after it from the episode's seed, so this gives both the same noise and
makes the comparison like for like (benchmarks/results/outcomes_9b068c6_vs_main*.json)."""
import json, sys
from lapdrake.scenario import load_scenario
from lapdrake.simulation import run_episode
import lapdrake
out = {"lapdrake": lapdrake.__file__, "episodes": []}
checkpoint = sys.argv[4] if len(sys.argv) > 4 else ""
for seed in map(int, sys.argv[2].split(",")):
    scenario = load_scenario()
    scenario.seed = seed
    if checkpoint:
        scenario.control.driver, scenario.control.policy_checkpoint = "policy", checkpoint
    e = run_episode(scenario, seed, float(sys.argv[3]))
    out["episodes"].append({k: e[k] for k in ("seed", "stages", "stage_times_s", "trocar_violation", "max_rcm_error_mm",
                                              "grasp_depth_mm", "energy", "ended_by")})
    print(json.dumps(out["episodes"][-1]), flush=True)
json.dump(out, open(sys.argv[1], "w"), indent=1)
