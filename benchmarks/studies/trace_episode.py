"""Traces one simulated episode at 100 Hz for diagnosis: the cutting jaw against the tissue it should
hold, the energy request against the interlock's gates, and (policy driver) every chunk's energy channel.

    python benchmarks/studies/trace_episode.py --seed 0 --out trace.npz [--policy CKPT] [--duration 15]
                                               [--no-energy-latch]

Written for issue 12 (why the scripted surgeon loses the tissue from the dissector's jaws in seeds 0 and
6; why the policy's energy requests are denied as SINGLE_REQUEST). The trace is read-only instrumentation:
the systems run unchanged, their ports and the StageMonitor's geometry helpers are evaluated in the
simulator's monitor, and the policy's chunks are collected as they are published.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from lapdrake.builder import build_diagram
from lapdrake.scenario import load_scenario
from lapdrake.systems.sim.stage_monitor import STAGES


def trace(scenario, seed: int, duration_s: float, period_s: float = 0.01) -> dict:
    chunks = []
    built = build_diagram(scenario, seed=seed)
    s = built.systems
    if "driver" in s and type(s["driver"]).__name__ == "PolicySystem":
        policy = s["driver"]
        infer = policy._infer

        def recording_infer(request):
            chunk, error = infer(request)
            if chunk.valid:
                chunks.append((chunk.anchor_time_s, np.array(chunk.actions)))
            return chunk, error

        policy._infer = recording_infer
    diagram = built.diagram
    simulator = Simulator(diagram)
    root = simulator.get_mutable_context()
    monitor, interlock = s["stage_monitor"], s["energy_interlock"]
    mc, ic = monitor.GetMyContextFromRoot(root), interlock.GetMyContextFromRoot(root)
    plant = built.station.plant
    pc = plant.GetMyContextFromRoot(root)
    executor = s.get("chunk_executor")
    ec = executor.GetMyContextFromRoot(root) if executor is not None else None
    g_right = monitor._arms["right"]
    cut_site = monitor._cut_site
    rows = []
    next_t = [0.0]

    def sample(context):
        t = context.get_time()
        if t + 1e-9 < next_t[0]:
            return EventStatus.Succeeded()
        next_t[0] = t + period_s
        v = monitor.vertices(mc)
        points = monitor._material_points(v)
        held = {arm: len(monitor.held_vertices(mc, arm, points)) for arm in ("left", "right")}
        X_EW = monitor.tip_pose(mc, "right").inverse()
        p_E = (X_EW.rotation().matrix() @ v.T).T + X_EW.translation()
        # Vertices in the jaws' footprint (y across the jaw width, z along its length), whatever their x.
        foot = (np.abs(p_E[:, 1]) <= g_right.jaw_width_m / 2 + 0.002) & (np.abs(p_E[:, 2]) <= g_right.jaw_length_m / 2 + 0.001)
        site = p_E[cut_site]
        X_WE = monitor.tip_pose(mc, "right")
        rcm_mm, p_WE_arm = {}, {}
        for arm in ("left", "right"):
            X = monitor.tip_pose(mc, arm)
            z = X.rotation().col(2)
            d = monitor._arms[arm].p_WT - X.translation()
            rcm_mm[arm] = float(np.linalg.norm(d - (d @ z) * z) * 1e3)  # trocar point to the shaft line
            p_WE_arm[arm] = X.translation().copy()
        state = monitor.get_input_port(3).Eval(mc)
        decision = interlock.GetOutputPort("decision").Eval(ic)
        row = {
            "t": t,
            "stages": monitor.GetOutputPort("stages").Eval(mc).copy(),
            "right_aperture": float(state[4]),
            "held_left": held["left"], "held_right": held["right"],
            "footprint_n": int(foot.sum()),
            "footprint_abs_x_max_mm": float(np.abs(p_E[foot, 0]).max() * 1e3) if foot.any() else np.nan,
            "site_in_E_mm": site.mean(axis=0) * 1e3,
            "site_spread_x_mm": float(np.ptp(site[:, 0]) * 1e3),
            "p_WE_right": X_WE.translation().copy(),
            "p_WE_left": p_WE_arm["left"],
            "rcm_left_mm": rcm_mm["left"], "rcm_right_mm": rcm_mm["right"],
            "R_WE_right": X_WE.rotation().matrix().copy(),
            "site_W": v[cut_site].mean(axis=0),
            "energy_request": float(interlock.get_input_port(0).Eval(ic)[0]),
            "cutting_jaw_measured": float(interlock.get_input_port(1).Eval(ic)[0]),
            "energy_command": float(interlock.GetOutputPort("energy_command").Eval(ic)[0]),
            "reason": decision.reason, "decision_t": decision.time_s,
            "right_jaw_command": float(s["station"].GetInputPort("right_jaw_command").Eval(
                s["station"].GetMyContextFromRoot(root))[0]),
        }
        if ec is not None:
            row["executor_energy"] = float(executor.GetOutputPort("energy_request").Eval(ec)[0])
        rows.append(row)
        if monitor.GetOutputPort("stages").Eval(mc)[STAGES.index("trocar_violation")] > 0.5:
            return EventStatus.ReachedTermination(diagram, "trocar violation")
        return EventStatus.Succeeded()

    simulator.set_monitor(sample)
    simulator.Initialize()
    simulator.AdvanceTo(duration_s)
    log = interlock.GetOutputPort("log").Eval(ic)
    out = {k: np.array([r[k] for r in rows]) for k in rows[0]}
    out["chunk_anchor_s"] = np.array([c[0] for c in chunks])
    out["chunk_actions"] = np.array([c[1] for c in chunks]) if chunks else np.zeros((0, 16, 11))
    out["log_times"] = np.array([e.time_s for e in log.entries])
    out["log_reasons"] = np.array([e.reason for e in log.entries])
    out["summary"] = json.dumps({"granted_s": log.granted_s, "granted_with_jaw_open_s": log.granted_with_jaw_open_s,
                                 "denials": dict(log.denial_counts),
                                 "stage_times": monitor.GetOutputPort("stage_times").Eval(mc)})
    if built.surgeon_plan is not None:
        out["plan_energy"] = np.array(built.surgeon_plan.energy_intervals)
        out["plan_boundaries"] = built.surgeon_plan.phase_boundaries_s
        out["plan_right_p_WE"] = np.array([w.p_WE for w in built.surgeon_plan.waypoints["right"]])
        out["plan_right_t"] = np.array([w.time_s for w in built.surgeon_plan.waypoints["right"]])
        out["appendix_axis_W"] = np.array(built.station.appendix.X_WA.rotation().matrix()[:, 0])
        out["appendix_X_WA"] = built.station.appendix.X_WA.GetAsMatrix4()
    return out


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--policy", default=None)
    parser.add_argument("--phase", default="oracle")
    parser.add_argument("--no-energy-latch", action="store_true",
                        help="the executor passes the energy channel through (before issue 12)")
    parser.add_argument("--scenario", default=None, help="scenario YAML (default diagrams/sim.yaml)")
    parser.add_argument("--max-tip-accel", type=float, default=None,
                        help="control.rcm_ik.max_tip_accel_m_s2 (and 20× it for the roll, rad/s²)")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    from lapdrake.scenario import ScenarioError, validate_scenario
    try:
        scenario = load_scenario(args.scenario) if args.scenario else load_scenario()
    except ScenarioError as e:
        parser.error(str(e))  # one line, exit status 2
    if args.policy:
        scenario.control.driver = "policy"
        scenario.control.policy_checkpoint = args.policy
        scenario.control.phase_source = args.phase
    if args.max_tip_accel is not None:
        scenario.control.rcm_ik.max_tip_accel_m_s2 = args.max_tip_accel
        scenario.control.rcm_ik.max_roll_accel_rad_s2 = 20.0 * args.max_tip_accel
    if args.no_energy_latch:
        scenario.control.executor.energy_latch = False
    try:
        validate_scenario(scenario)  # the overrides obey the scenario's ranges (a negative bound is refused)
    except ScenarioError as e:
        parser.error(str(e))
    out = trace(scenario, args.seed, args.duration)
    np.savez_compressed(args.out, **out)
    print(out["summary"])


if __name__ == "__main__":
    main()
