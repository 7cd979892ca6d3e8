"""Per-call cost of the RCM differential-IK step: the QP solve alone and the whole update, OSQP vs Clarabel.

Runs the left arm of the station (base at (0.62, −0.42, 0) yawed 2.4 rad, trocar (0.13, −0.035, 0.12))
through a fast scripted trocar-coordinate motion in a kinematic loop (command fed back as the
measurement), and times, per controller update:

- qp: `solver.Solve(prog, guess, options, result)` (+ reading the solution) inside each update, on the
  program as updated in place;
- update: one full periodic discrete update through the framework (`EvalUniquePeriodicDiscreteUpdate`:
  input evaluation + kinematics snapshot + coefficient update + QP + integration), as the Simulator
  runs it.

    /work/venv/bin/python benchmarks/bench_rcm_qp.py [--steps 2000]

Target: QP solve median ≤ 0.3 ms.

Against an older checkout (issue 23 item 4: the Python around the QP):

    python benchmarks/bench_rcm_qp.py --baseline /tmp/base [--rounds 3] [--steps 2000] [--block 100] [--out JSON]

runs `EpisodeLikeLoop` for both checkouts in two live subprocesses (PYTHONPATH and cwd at each), advanced
`--block` updates in turn, the order alternating, so that a swing of the machine's load lands on both:
OSQP with the default scenario's `control.rcm_ik` (100 Hz), the measured state one tick behind the
command (a tracking arm), and the two outputs an episode reads at the measured q (`rcm_error`,
`tip_pose`). Per update: the wall (perf_counter) and the thread's CPU time of the framework's discrete
update, the outputs' wall; in a second loop over the same motion, the `solve_qp` call, OSQP's own time
inside it (its `run_time`: setup + solve + polish) and the rest of the update (update − solve_qp: the
Python around the QP plus the framework). Rows carry /proc/loadavg; the summary has medians over rounds,
baseline / current ratios (median over rounds), and the largest difference between the checkouts' joint
commands (0.0: the QP was given the same numbers).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from lapdrake import geometry
from lapdrake.systems.control.rcm_kinematics import RcmKinematics, solve_initial_configuration
from lapdrake.geometry import TrocarCoordinates
from lapdrake.systems.control.rcm_differential_ik import RcmDifferentialIK, RcmIkParams

X_WB = RigidTransform(RollPitchYaw(0.0, 0.0, 2.4), [0.62, -0.42, 0.0])
P_WT = np.array([0.13, -0.035, 0.12])
START = TrocarCoordinates(0.0, 0.75, float(np.arctan2(-P_WT[1], -P_WT[0])), 0.10)


def target_at(t: float) -> np.ndarray:
    """A periodic fast motion about START: ±0.2 rad depression/heading, ±2 cm depth, ±0.8 rad roll."""
    w = 2 * np.pi * 0.5
    return START.as_array() + np.array([0.8 * np.sin(w * t), 0.2 * np.sin(1.3 * w * t),
                                        0.2 * np.sin(0.7 * w * t + 1.0), 0.02 * np.sin(1.1 * w * t)])


def _stats_ms(samples_s) -> str:
    a = np.asarray(samples_s) * 1e3
    return f"median {np.median(a):.3f} ms  p95 {np.percentile(a, 95):.3f} ms  max {a.max():.3f} ms"


def bench(solver: str, steps: int, kin: RcmKinematics, q0: np.ndarray) -> dict:
    params = RcmIkParams(solver=solver)
    ik = RcmDifferentialIK(kin, params)
    context = ik.CreateDefaultContext()
    ik.set_initial_command(context, q0)
    state_port = ik.GetInputPort("robot_state")
    target_port = ik.GetInputPort("trocar_target")
    qp_times, update_times, rcm = [], [], []
    solve_qp = ik.solve_qp

    def timed_solve_qp(v_guess=None):  # The QP solve inside each update, timed where it happens.
        start = time.perf_counter()
        v = solve_qp(v_guess)
        qp_times.append(time.perf_counter() - start)
        return v

    ik.solve_qp = timed_solve_qp
    for k in range(steps):
        t = k * params.period_s
        context.SetTime(t)
        q = ik.GetOutputPort("position_command").Eval(context)
        state_port.FixValue(context, np.concatenate([q, np.zeros(7)]))
        target_port.FixValue(context, target_at(t))
        start = time.perf_counter()
        discrete = ik.EvalUniquePeriodicDiscreteUpdate(context)
        update_times.append(time.perf_counter() - start)
        context.SetDiscreteState(discrete)
        rcm.append(kin.rcm_error(ik.GetOutputPort("position_command").Eval(context)))
    skip = min(50, steps // 10)  # Warm-up (first calls allocate).
    return {"qp": qp_times[skip:], "update": update_times[skip:], "rcm_max_m": max(rcm),
            "failures": ik.qp_failure_count(context)}


class EpisodeLikeLoop:
    """The IK as an episode runs it (see the module docstring), advanced `run(n)` updates at a time;
    per-update times in seconds. timed_qp: also time the solve_qp call and OSQP's own time in it (a
    second loop over the same motion, so the plain loop's update times carry no timer)."""

    def __init__(self, kin: RcmKinematics, q0: np.ndarray, timed_qp: bool):
        from lapdrake.scenario import DEFAULT_SCENARIO, load_scenario
        self.params = load_scenario(DEFAULT_SCENARIO).control.rcm_ik
        self.ik = ik = RcmDifferentialIK(kin, self.params)
        self.context = ik.CreateDefaultContext()
        ik.set_initial_command(self.context, q0)
        self.state_port, self.target_port = ik.GetInputPort("robot_state"), ik.GetInputPort("trocar_target")
        self.command = ik.GetOutputPort("position_command")
        self.readers = [ik.GetOutputPort(name) for name in ("rcm_error", "tip_pose")]
        self.wall, self.cpu, self.outputs, self.qp, self.osqp, self.commands = [], [], [], [], [], []
        self.k, self.q_last = 0, q0
        if timed_qp:
            solve_qp = ik.solve_qp

            def timed_solve_qp(v_guess=None):
                start = time.perf_counter()
                v = solve_qp(v_guess)
                self.qp.append(time.perf_counter() - start)
                self.osqp.append(ik._result.get_solver_details().run_time)  # bench only: OSQP's own seconds
                return v

            ik.solve_qp = timed_solve_qp

    def run(self, n: int) -> None:
        ik, context = self.ik, self.context
        for _ in range(n):
            t = self.k * self.params.period_s
            self.k += 1
            context.SetTime(t)
            q = self.command.Eval(context).copy()
            self.state_port.FixValue(context, np.concatenate([self.q_last, np.zeros(7)]))  # one tick behind
            self.q_last = q
            self.target_port.FixValue(context, target_at(t))
            wall0, cpu0 = time.perf_counter(), time.thread_time()
            discrete = ik.EvalUniquePeriodicDiscreteUpdate(context)
            self.cpu.append(time.thread_time() - cpu0)
            self.wall.append(time.perf_counter() - wall0)
            context.SetDiscreteState(discrete)
            start = time.perf_counter()
            for reader in self.readers:
                reader.Eval(context)
            self.outputs.append(time.perf_counter() - start)
            self.commands.append(q)


def _load() -> list[float]:
    with open("/proc/loadavg") as f:
        return [float(x) for x in f.read().split()[:3]]


def _child(commands_path: str) -> None:
    """Serves `run N` lines on stdin (answering `ok`), then `done`: prints the RESULT row."""
    kin = RcmKinematics.build("left", X_WB, "grasper", P_WT)
    q0 = solve_initial_configuration(kin, START, None, "left")
    plain, timed = EpisodeLikeLoop(kin, q0, False), EpisodeLikeLoop(kin, q0, True)
    print("ready", flush=True)
    for line in sys.stdin:
        if line.startswith("run "):
            plain.run(int(line.split()[1]))
            timed.run(int(line.split()[1]))
            print("ok", flush=True)
        else:
            break
    skip = 50  # Warm-up (first calls allocate).
    np.save(commands_path, np.array(plain.commands))
    samples = {"update_wall": plain.wall, "update_cpu": plain.cpu, "outputs": plain.outputs,
               "qp": timed.qp, "osqp": timed.osqp}
    row = {f"{key}_median_us": 1e6 * statistics.median(v[skip:]) for key, v in samples.items()}
    row["python_median_us"] = 1e6 * statistics.median(np.subtract(timed.wall, timed.qp)[skip:])
    row["failures"] = plain.ik.qp_failure_count(plain.context)
    print("RESULT " + json.dumps(row), flush=True)


def compare(baseline: Path, rounds: int, steps: int, block: int, out: Path) -> dict:
    """Both checkouts' loops in two live subprocesses, advanced `block` updates in turn (the order
    alternating), so a load swing lands on both; `rounds` such pairs of processes."""
    checkouts = {"baseline": baseline.resolve(), "current": Path(__file__).resolve().parents[1]}
    rows, max_dq = [], 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            load0, procs = _load(), {}
            for label, checkout in checkouts.items():
                procs[label] = subprocess.Popen(
                    [sys.executable, str(Path(__file__).resolve()), "--child", str(Path(tmp) / f"{label}_{r}.npy")],
                    cwd=checkout, env=dict(os.environ, PYTHONPATH=str(checkout)), text=True,
                    stdin=subprocess.PIPE, stdout=subprocess.PIPE)
            for proc in procs.values():
                if proc.stdout.readline().strip() != "ready":
                    raise RuntimeError("a child failed to start")
            for b in range(steps // block):
                for label in (list(procs) if b % 2 == 0 else list(reversed(procs))):
                    procs[label].stdin.write(f"run {block}\n")
                    procs[label].stdin.flush()
                    if procs[label].stdout.readline().strip() != "ok":
                        raise RuntimeError(f"{label}: child failed")
            commands = {}
            for label, proc in procs.items():
                stdout, _ = proc.communicate("done\n")
                line = [x for x in stdout.splitlines() if x.startswith("RESULT ")][-1]
                row = json.loads(line[len("RESULT "):])
                row.update(label=label, round=r, load_before=load0, load_after=_load())
                rows.append(row)
                commands[label] = np.load(Path(tmp) / f"{label}_{r}.npy")
                print(f"round {r} {label:8s} update wall {row['update_wall_median_us']:6.1f} us, cpu "
                      f"{row['update_cpu_median_us']:6.1f} us | solve_qp {row['qp_median_us']:5.1f} us, OSQP's "
                      f"own {row['osqp_median_us']:5.1f} us, the rest {row['python_median_us']:5.1f} us | outputs "
                      f"{row['outputs_median_us']:5.1f} us | load {load0[0]:.2f}->{row['load_after'][0]:.2f}",
                      flush=True)
            max_dq = max(max_dq, float(np.max(np.abs(commands["baseline"] - commands["current"]))))
    keys = [key for key in rows[0] if key.endswith("_median_us")]
    summary = {label: {key: statistics.median(x[key] for x in rows if x["label"] == label) for key in keys}
               for label in checkouts}
    for key in ("update_wall", "update_cpu", "python", "qp", "osqp", "outputs"):
        summary[f"{key}_ratio_baseline_over_current"] = statistics.median(
            next(x[f"{key}_median_us"] for x in rows if x["label"] == "baseline" and x["round"] == r)
            / next(x[f"{key}_median_us"] for x in rows if x["label"] == "current" and x["round"] == r)
            for r in range(rounds))
    summary["max_abs_q_command_difference_rad"] = max_dq
    result = {"baseline": str(checkouts["baseline"]), "steps": steps, "block": block, "rounds": rounds,
              "summary": summary, "rows": rows}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    print(f"wrote {out}")
    return result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--baseline", type=Path, help="an older checkout to compare against, interleaved")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--block", type=int, default=100, help="updates per turn of each checkout")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "rcm_qp.json")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        return _child(args.child)
    if args.baseline:
        return compare(args.baseline, args.rounds, args.steps, args.block, args.out)
    kin = RcmKinematics.build("left", X_WB, "grasper", P_WT)
    q0 = solve_initial_configuration(kin, START, None, "left")
    tip_speed = np.max(np.linalg.norm(np.diff([geometry.tip_pose_from_trocar(
        P_WT, TrocarCoordinates.from_array(target_at(t))).translation()
        for t in np.arange(0, 4, 0.005)], axis=0), axis=1) / 0.005)
    print(f"target peak tip speed {tip_speed * 1e3:.0f} mm/s, {args.steps} updates at 200 Hz")
    for solver in ("osqp", "clarabel"):
        r = bench(solver, args.steps, kin, q0)
        print(f"{solver:9s} QP solve: {_stats_ms(r['qp'])}")
        print(f"{'':9s} update  : {_stats_ms(r['update'])}")
        print(f"{'':9s} max RCM error {r['rcm_max_m'] * 1e3:.4f} mm, QP failures {r['failures']}")


if __name__ == "__main__":
    main()
