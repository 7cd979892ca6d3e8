"""FEM threads 1 vs 2 on the same seed, interleaved (1, 2, 1, 2), outcomes beside: python benchmarks/bench_fem_threads.py SEED DURATION OUT.json"""
import json, sys, time
from lapdrake.scenario import load_scenario
from lapdrake.simulation import run_episode
seed, dur = int(sys.argv[1]), float(sys.argv[2])
out = {}
for n in (1, 2, 1, 2):
    s = load_scenario().with_overrides({"station.fem_threads": n})
    t = time.perf_counter()
    e = run_episode(s, seed, dur)
    out.setdefault(n, []).append({"wall_s": time.perf_counter() - t, "rtf": e["realtime_factor"],
                                  "stages": e["stages"], "rcm": e["max_rcm_error_mm"], "load": open("/proc/loadavg").read().split()[:3]})
    print(n, out[n][-1], flush=True)
json.dump(out, open(sys.argv[3], "w"), indent=1)
