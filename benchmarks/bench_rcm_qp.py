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
"""

from __future__ import annotations

import argparse
import time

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


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    args = parser.parse_args(argv)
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
