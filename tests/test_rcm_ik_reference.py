"""RcmDifferentialIK reproduces the stored run of the code before issue 23's changes (joint commands to
1e-9): tests/data/rcm_ik_reference.npz, written by tests/rcm_ik_reference.py at 0f4e03c."""

import numpy as np

import rcm_ik_reference as reference


def test_rcm_ik_commands_the_stored_reference_joint_positions():
    stored = np.load(reference.REFERENCE)
    run = reference.run()
    assert set(run) == set(stored.files)
    moved = np.max(np.abs(stored["position_command"] - stored["position_command"][0]))
    assert moved > 0.05  # the reference run moved the arm
    np.testing.assert_allclose(run["position_command"], stored["position_command"], rtol=0, atol=1e-9)
    for name in ("rcm_error", "trocar_state", "inverse_condition", "tip_pose"):
        np.testing.assert_allclose(run[name], stored[name], rtol=0, atol=1e-9, err_msg=name)
    assert int(run["qp_failures"]) == int(stored["qp_failures"])
