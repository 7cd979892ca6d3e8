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

    python benchmarks/bench_rcm_qp.py --baseline /tmp/base [--rounds 5] [--steps 2000] [--out JSON]

runs `episode_like` for each checkout, per round, in a fresh subprocess with PYTHONPATH and cwd at it
(the order alternates between rounds): OSQP with the default scenario's `control.rcm_ik` (100 Hz), the
measured state one tick behind the command (a tracking arm), and the two outputs an episode reads at
the measured q (`rcm_error`, `tip_pose`). Per update it records the wall (perf_counter) and the
thread's CPU time of the framework's discrete update and the outputs' wall; then, in a second pass over
the same motion, the `solve_qp` call and OSQP's own time inside it (its `run_time`: setup + solve +
polish). Rows carry /proc/loadavg before and after; the summary has medians of the rounds' medians,
baseline / current ratios per round (median), and the largest difference between the checkouts' joint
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


def episode_like(steps: int, kin: RcmKinematics, q0: np.ndarray) -> dict:
    """The IK as an episode runs it (see the module docstring); per-update times in seconds."""
    from lapdrake.scenario import DEFAULT_SCENARIO, load_scenario
    params = load_scenario(DEFAULT_SCENARIO).control.rcm_ik
    out = {}
    for timed_qp in (False, True):
        ik = RcmDifferentialIK(kin, params)
        context = ik.CreateDefaultContext()
        ik.set_initial_command(context, q0)
        state_port, target_port = ik.GetInputPort("robot_state"), ik.GetInputPort("trocar_target")
        command = ik.GetOutputPort("position_command")
        readers = [ik.GetOutputPort(name) for name in ("rcm_error", "tip_pose")]
        wall, cpu, outputs, qp, osqp, commands = [], [], [], [], [], []
        if timed_qp:
            solve_qp = ik.solve_qp

            def timed_solve_qp(v_guess=None):
                start = time.perf_counter()
                v = solve_qp(v_guess)
                qp.append(time.perf_counter() - start)
                osqp.append(ik._result.get_solver_details().run_time)  # bench only: OSQP's own seconds
                return v

            ik.solve_qp = timed_solve_qp
        q_last = q0
        for k in range(steps):
            t = k * params.period_s
            context.SetTime(t)
            q = command.Eval(context).copy()
            state_port.FixValue(context, np.concatenate([q_last, np.zeros(7)]))  # the arm one tick behind
            q_last = q
            target_port.FixValue(context, target_at(t))
            wall0, cpu0 = time.perf_counter(), time.thread_time()
            discrete = ik.EvalUniquePeriodicDiscreteUpdate(context)
            cpu.append(time.thread_time() - cpu0)
            wall.append(time.perf_counter() - wall0)
            context.SetDiscreteState(discrete)
            start = time.perf_counter()
            for reader in readers:
                reader.Eval(context)
            outputs.append(time.perf_counter() - start)
            commands.append(q)
        skip = min(50, steps // 10)  # Warm-up (first calls allocate).
        if timed_qp:
            out.update(qp=qp[skip:], osqp=osqp[skip:])
        else:
            out.update(update_wall=wall[skip:], update_cpu=cpu[skip:], outputs=outputs[skip:],
                       commands=np.array(commands), failures=ik.qp_failure_count(context))
    return out


def _load() -> list[float]:
    with open("/proc/loadavg") as f:
        return [float(x) for x in f.read().split()[:3]]


def _child(steps: int, commands_path: str) -> None:
    kin = RcmKinematics.build("left", X_WB, "grasper", P_WT)
    q0 = solve_initial_configuration(kin, START, None, "left")
    r = episode_like(steps, kin, q0)
    np.save(commands_path, r.pop("commands"))
    row = {f"{key}_median_us": 1e6 * statistics.median(r[key])
           for key in ("update_wall", "update_cpu", "outputs", "qp", "osqp")}
    row["failures"] = r["failures"]
    print("RESULT " + json.dumps(row))


def compare(baseline: Path, rounds: int, steps: int, out: Path) -> dict:
    checkouts = {"baseline": baseline.resolve(), "current": Path(__file__).resolve().parents[1]}
    rows, max_dq = [], 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(rounds):
            commands = {}
            for label in (list(checkouts) if r % 2 == 0 else list(reversed(checkouts))):
                path = str(Path(tmp) / f"{label}_{r}.npy")
                load0 = _load()
                proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--child", path,
                                       "--steps", str(steps)], cwd=checkouts[label], capture_output=True,
                                      text=True, env=dict(os.environ, PYTHONPATH=str(checkouts[label])))
                lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
                if proc.returncode != 0 or not lines:
                    raise RuntimeError(f"{label}: run failed:\n{proc.stderr[-2000:]}")
                row = json.loads(lines[-1][len("RESULT "):])
                row.update(label=label, round=r, load_before=load0, load_after=_load())
                rows.append(row)
                commands[label] = np.load(path)
                print(f"round {r} {label:8s} update wall {row['update_wall_median_us']:6.1f} us, cpu "
                      f"{row['update_cpu_median_us']:6.1f} us | solve_qp {row['qp_median_us']:5.1f} us, OSQP's "
                      f"own {row['osqp_median_us']:5.1f} us | outputs {row['outputs_median_us']:5.1f} us | "
                      f"load {load0[0]:.2f}->{row['load_after'][0]:.2f}", flush=True)
            max_dq = max(max_dq, float(np.max(np.abs(commands["baseline"] - commands["current"]))))
    keys = [key for key in rows[0] if key.endswith("_median_us")]
    summary = {label: {key: statistics.median(x[key] for x in rows if x["label"] == label) for key in keys}
               for label in checkouts}

    def ratio(key):
        return statistics.median(
            next(x[key] for x in rows if x["label"] == "baseline" and x["round"] == r)
            / next(x[key] for x in rows if x["label"] == "current" and x["round"] == r) for r in range(rounds))

    summary["update_wall_ratio_baseline_over_current"] = ratio("update_wall_median_us")
    summary["update_cpu_ratio_baseline_over_current"] = ratio("update_cpu_median_us")
    summary["outputs_ratio_baseline_over_current"] = ratio("outputs_median_us")
    summary["max_abs_q_command_difference_rad"] = max_dq
    result = {"baseline": str(checkouts["baseline"]), "steps": steps, "rounds": rounds, "summary": summary,
              "rows": rows}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    print(f"wrote {out}")
    return result


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--baseline", type=Path, help="an older checkout to compare against, interleaved")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "rcm_qp.json")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        return _child(args.steps, args.child)
    if args.baseline:
        return compare(args.baseline, args.rounds, args.steps, args.out)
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
