"""One scripted episode's AdvanceTo wall time as a RESULT line, for timing two installs side by side:
python benchmarks/time_episode.py SEED DURATION (benchmarks/results/speedup_scripted_9b068c6_vs_main.json)."""
import json, sys
from lapdrake.scenario import load_scenario
from lapdrake.simulation import run_episode
e = run_episode(load_scenario(), int(sys.argv[1]), float(sys.argv[2]))
print("RESULT " + json.dumps({"wall_s": e["wall_s"], "rtf": e["realtime_factor"], "stages": e["stages"], "rcm": e["max_rcm_error_mm"]}))
