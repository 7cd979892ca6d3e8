"""The scripted surgeon (issue 24, item 2) or a policy (issue 21, item 5) over the real wire: `lapdrake
sim-driver` and `lapdrake hardware --driver scripted` (or `--policy CKPT`) `--auto-operator` as two processes
over UDP multicast inside a private network namespace (tests/test_sim_driver_two_processes.py's launch),
per seed; prints each arm's peak RCM error and the stages from the sim-driver's summary, the hardware
side's start-up (clock, status faults, holds, hand-over time), with a policy its inference time and the
commands skipped as late, and keeps both summaries and logs in --out.

    python benchmarks/wire_two_processes.py --seed 0 --duration 8 --out /tmp/wire_s0
    python benchmarks/wire_two_processes.py --policy CKPT --sim-scenario diagrams/sim_wide.yaml \
        --seed 0 1 2 3 --duration 15 --json benchmarks/results/wire_policy.json
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import subprocess
import sys
import time

from lapdrake.hardware.lcm_url import in_private_network
from lapdrake.resources import diagram_file


def run(seed: int, duration_s: float, out: pathlib.Path, stream: bool = True, policy: str | None = None,
        sim_scenario: str | None = None, arm_response: bool = False) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    scenario = diagram_file("hardware_sim_driver.yaml")
    lapdrake = f"{sys.executable} -m lapdrake.cli"
    rig = f"--scenario {pathlib.Path(sim_scenario).resolve()} " if sim_scenario else ""
    rig += "--arm-response " if arm_response else ""
    driver = f"--policy {pathlib.Path(policy).resolve()}" if policy else "--driver scripted"
    sim_side = f"--sim-scenario {pathlib.Path(sim_scenario).resolve()} " if sim_scenario else ""
    s_log, h_log, s_json, h_json = out / "sim_driver.log", out / "hardware.log", out / "sim_driver.json", out / "hardware.json"
    for p in (s_json, h_json):
        p.unlink(missing_ok=True)
    script = (f"(cd {out}; {lapdrake} sim-driver {rig}--hardware-scenario {scenario} --seed {seed} --duration 120 "
              f"{'' if stream else '--no-endoscope'} --summary {s_json} > {s_log} 2>&1 & S=$!; "
              f"until grep -q serving {s_log}; do kill -0 $S || exit 97; sleep 0.2; done; "
              f"{lapdrake} hardware --scenario {scenario} {driver} {sim_side}--seed {seed} --auto-operator "
              f"--duration {duration_s} --summary {h_json} > {h_log} 2>&1; H=$?; kill -TERM $S; wait $S; exit $H)")
    start = time.monotonic()
    done = subprocess.run(in_private_network(script), capture_output=True, text=True,
                          env=dict(os.environ, PYTHONFAULTHANDLER="1"))
    wall = time.monotonic() - start
    hw = json.loads(h_json.read_text()) if h_json.exists() else {}
    sd = json.loads(s_json.read_text()) if s_json.exists() else {}
    return {"seed": seed, "status": done.returncode, "wall_s": wall,
            "rcm_peak": sd.get("sim_driver", {}).get("rcm_peak"),
            "plan_start_s": hw.get("plan_start_s"), "connected_after_s": hw.get("connected_after_s"),
            "holds": (hw.get("gate") or {}).get("holds"), "status_faults": hw.get("status_faults"),
            "stages": (sd.get("episodes") or [{}])[0].get("stages"),
            "policy": hw.get("policy"), "late_skipped": (hw.get("gate") or {}).get("late_skipped"),
            "hardware_summary": hw, "sim_driver_summary": sd}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, nargs="+", default=[0])
    p.add_argument("--duration", type=float, default=8.0)
    p.add_argument("--out", default="/tmp/wire_two_processes")
    p.add_argument("--no-endoscope", action="store_true")
    p.add_argument("--policy", default=None, help="a policy checkpoint drives (default: the scripted surgeon)")
    p.add_argument("--sim-scenario", default=None, help="the rig's scenario (default: the shipped sim.yaml)")
    p.add_argument("--arm-response", action="store_true",
                   help="the rig's arms answer as the FR3 does (lapdrake sim-driver --arm-response)")
    p.add_argument("--json", default=None, help="also write every run's record here, with the machine's load")
    args = p.parse_args(argv)
    # Bad input is one line and exit 2, before either process starts.
    for flag, path in (("--policy", args.policy), ("--sim-scenario", args.sim_scenario)):
        if path is not None and not pathlib.Path(path).is_file():
            p.exit(2, f"wire_two_processes.py: {flag} {path}: no such file\n")
    if args.json is not None and not os.access(pathlib.Path(args.json).resolve().parent, os.W_OK):
        p.exit(2, f"wire_two_processes.py: --json {args.json}: its folder is not writable\n")
    runs = []
    for i, seed in enumerate(args.seed):
        load = os.getloadavg()
        r = run(seed, args.duration, pathlib.Path(args.out) / f"run{i}_seed{seed}", stream=not args.no_endoscope,
                policy=args.policy, sim_scenario=args.sim_scenario, arm_response=args.arm_response)
        r["loadavg_before"] = load
        short = {k: v for k, v in r.items() if not k.endswith("_summary")}
        print(json.dumps(short), flush=True)
        runs.append(r)
        if args.json:
            pathlib.Path(args.json).write_text(json.dumps(
                {"note": f"benchmarks/wire_two_processes.py {' '.join(argv or sys.argv[1:])}", "runs": runs},
                indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
