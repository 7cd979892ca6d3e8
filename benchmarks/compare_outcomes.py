"""Episodes of the default scenario, their scored outcome only (stages, stage times, RCM, grasp depth,
energy, ending), for comparing two checkouts (run it with each checkout's own install):

    python benchmarks/compare_outcomes.py OUT.json SEEDS DURATION [POLICY_CHECKPOINT]

Scripted, or with POLICY_CHECKPOINT the policy driving on the oracle phase. Each episode also sets
scenario.seed to its seed: code before issue 21 seeded the policy's DDIM noise from scenario.seed (every
episode the same noise), code after it from the episode's seed, so this gives both the same noise and
makes the comparison like for like (benchmarks/results/outcomes_9b068c6_vs_main*.json)."""
import json, os, sys


def refuse(message: str):
    print(message, file=sys.stderr)
    sys.exit(2)


if len(sys.argv) not in (4, 5):
    refuse("usage: compare_outcomes.py OUT.json SEEDS DURATION [POLICY_CHECKPOINT]")
if len(sys.argv) == 5 and not os.path.isfile(sys.argv[4]):
    refuse(f"compare_outcomes.py: policy checkpoint {sys.argv[4]}: no such file")
try:
    SEEDS, DURATION = [int(s) for s in sys.argv[2].split(",")], float(sys.argv[3])
except ValueError:
    refuse(f"compare_outcomes.py: SEEDS must be integers separated by commas and DURATION a number, "
             f"not {sys.argv[2]!r} {sys.argv[3]!r}")
from lapdrake.scenario import load_scenario
from lapdrake.simulation import run_episode
import lapdrake
out = {"lapdrake": lapdrake.__file__, "episodes": []}
checkpoint = sys.argv[4] if len(sys.argv) > 4 else ""
for seed in SEEDS:
    scenario = load_scenario()
    scenario.seed = seed
    if checkpoint:
        scenario.control.driver, scenario.control.policy_checkpoint = "policy", checkpoint
    e = run_episode(scenario, seed, DURATION)
    out["episodes"].append({k: e[k] for k in ("seed", "stages", "stage_times_s", "trocar_violation", "max_rcm_error_mm",
                                              "grasp_depth_mm", "energy", "ended_by")})
    print(json.dumps(out["episodes"][-1]), flush=True)
json.dump(out, open(sys.argv[1], "w"), indent=1)
