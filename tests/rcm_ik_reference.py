"""The reference run of RcmDifferentialIK that tests/test_rcm_ik_reference.py compares against.

    PYTHONPATH=<checkout> python tests/rcm_ik_reference.py   # rewrites tests/data/rcm_ik_reference.npz

Written by the IK as of 0f4e03c (before issue 23's changes): one arm with no robot connected (the
controller runs on its own command) tracking a trocar-coordinate trajectory for 2 s, its
`position_command` and outputs every 5 ms. A cheaper IK must command the same joint positions (1e-9).
"""

from pathlib import Path

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from lapdrake.systems.control.rcm_kinematics import RcmKinematics, solve_initial_configuration
from lapdrake.geometry import TrocarCoordinates
from lapdrake.systems.control.rcm_differential_ik import RcmDifferentialIK

REFERENCE = Path(__file__).parent / "data" / "rcm_ik_reference.npz"
PERIOD_S = 0.005
DURATION_S = 2.0
X_WB = RigidTransform(RollPitchYaw(0.0, 0.0, 2.4), [0.62, -0.42, 0.0])
P_WT = np.array([0.13, -0.035, 0.12])
HEADING = float(np.arctan2(-P_WT[1], -P_WT[0]))
# (roll, depression, heading, depth) waypoints: a sweep, a roll, an insertion and back, a fast jump.
_T = np.array([0.0, 0.4, 0.8, 1.2, 1.25, 2.0])
_X = np.array([[0.0, 0.75, HEADING, 0.10], [0.4, 0.85, HEADING + 0.2, 0.12], [-0.6, 0.65, HEADING - 0.1, 0.09],
               [0.2, 0.75, HEADING + 0.15, 0.14], [0.9, 0.70, HEADING - 0.2, 0.11],
               [0.0, 0.75, HEADING, 0.10]]).T


def run() -> dict:
    kin = RcmKinematics.build("left", X_WB, "grasper", P_WT)
    q0 = solve_initial_configuration(kin, TrocarCoordinates(0.0, 0.75, HEADING, 0.10), None, "left")
    builder = DiagramBuilder()
    ik = builder.AddSystem(RcmDifferentialIK(kin))
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(_T, _X)))
    builder.Connect(source.get_output_port(), ik.GetInputPort("trocar_target"))
    simulator = Simulator(builder.Build())
    context = ik.GetMyContextFromRoot(simulator.get_mutable_context())
    ik.set_initial_command(context, q0)
    out = {name: [] for name in ("position_command", "rcm_error", "trocar_state", "inverse_condition")}
    for k in range(int(round(DURATION_S / PERIOD_S))):
        simulator.AdvanceTo((k + 0.5) * PERIOD_S)  # just after the update at k · 5 ms
        for name in out:
            out[name].append(np.array(ik.GetOutputPort(name).Eval(context)))
    out = {name: np.array(v) for name, v in out.items()}
    out["tip_pose"] = ik.GetOutputPort("tip_pose").Eval(context).GetAsMatrix4()
    out["qp_failures"] = np.array(ik.qp_failure_count(context))
    return out


def main():
    arrays = run()
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(REFERENCE, **arrays)
    print(f"wrote {REFERENCE}: {', '.join(f'{k} {v.shape}' for k, v in arrays.items())}")


if __name__ == "__main__":
    main()
