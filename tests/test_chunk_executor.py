"""ChunkExecutor: chunks unwound in the measured anchor tip frame, j0/n_exec indexing, holds."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from lapdrake.chunks import ACTION_INDEX, ActionChunk, NUM_ACTIONS
from lapdrake.contract import ARMS, CHUNK_LENGTH
from lapdrake.geometry import TrocarCoordinates, tip_pose_from_trocar, trocar_from_tip_pose
from lapdrake.systems.control.chunk_executor import ChunkExecutor, ChunkExecutorParams

P_WT = {"left": np.array([0.45, 0.12, 0.30]), "right": np.array([0.45, -0.12, 0.30])}
TIP = {"left": TrocarCoordinates(0.3, 0.9, 2.8, 0.08), "right": TrocarCoordinates(-0.5, 1.0, -2.6, 0.1)}
PARAMS = ChunkExecutorParams()  # In vivo: j0 = tip 2, roll 2, jaw 1, energy 1; n_exec 3.
EXECUTOR = ChunkExecutor(PARAMS, P_WT)
# Replanning every action period, each newer chunk adopted at once: the configuration the energy latch
# was made for (a committing executor sees a chunk every n_exec periods, where the latch matters less).
PREEMPTING = ChunkExecutor(ChunkExecutorParams(preempt=True), P_WT)
TOL_M = 1e-12  # Pure geometry, no sensors: round-off only.


def _X_WE(arm, coords=None):
    return tip_pose_from_trocar(P_WT[arm], coords or TIP[arm])


class Rig:
    def __init__(self, executor=EXECUTOR):
        self.executor = executor
        self.context = executor.CreateDefaultContext()
        self.poses = {arm: _X_WE(arm) for arm in ARMS}
        self.chunk = ActionChunk()

    def tick(self, t, chunk=None, poses=None):
        if chunk is not None:
            self.chunk = chunk
        self.poses.update(poses or {})
        self.executor.GetInputPort("action_chunk").FixValue(self.context, self.chunk)
        for arm in ARMS:
            self.executor.GetInputPort(f"{arm}_tip_pose").FixValue(self.context, self.poses[arm])
        self.context.SetTime(t)
        self.executor.ExecuteForcedEvents(self.context)

    def target(self, arm):
        return self.executor.GetOutputPort(f"{arm}_trocar_target").Eval(self.context).copy()

    def jaw(self, arm):
        return self.executor.GetOutputPort(f"{arm}_jaw_command").Eval(self.context)[0]

    @property
    def energy(self):
        return self.executor.GetOutputPort("energy_request").Eval(self.context)[0]


def _chunk(anchor, **columns):
    actions = np.zeros((CHUNK_LENGTH, NUM_ACTIONS))
    for name, values in columns.items():
        actions[:, ACTION_INDEX[name.replace("_", ".", 1)]] = values
    return ActionChunk(anchor, actions, True)


def test_chunk_moves_trocar_target_in_measured_tip_frame():
    rig = Rig()
    rig.tick(0.0)  # Before any chunk: hold at the measured pose.
    for arm in ARMS:
        np.testing.assert_allclose(rig.target(arm), TIP[arm].as_array(), atol=TOL_M)
    dp_E = {"left": np.array([0.004, -0.002, 0.010]), "right": np.array([-0.003, 0.005, -0.006])}
    droll = {"left": 0.2, "right": -0.1}
    columns = {}
    for arm in ARMS:
        for c, v in zip(("dx", "dy", "dz"), dp_E[arm]):
            columns[f"{arm}_{c}"] = np.arange(CHUNK_LENGTH) * v / PARAMS.j0_tip  # Index j0 holds dp_E.
        columns[f"{arm}_droll"] = np.arange(CHUNK_LENGTH) * droll[arm] / PARAMS.j0_roll
    # The robot's measured anchor differs from where the demonstration was: deltas follow the robot.
    anchor = {"left": TrocarCoordinates(0.1, 0.8, 2.9, 0.07), "right": TrocarCoordinates(0.4, 1.1, -2.5, 0.09)}
    rig.tick(0.01, _chunk(1.0, **columns), poses={arm: _X_WE(arm, anchor[arm]) for arm in ARMS})
    for arm in ARMS:
        X_WE_anchor = _X_WE(arm, anchor[arm])
        target = TrocarCoordinates.from_array(rig.target(arm))
        X_WE_target = tip_pose_from_trocar(P_WT[arm], target)
        np.testing.assert_allclose(X_WE_target.translation(), X_WE_anchor.multiply(dp_E[arm]), atol=TOL_M)
        assert target.roll == pytest.approx(anchor[arm].roll + droll[arm], abs=1e-12)
        # Deltas are in the anchor tip frame: the same delta from another anchor lands elsewhere in W.
        assert np.linalg.norm(X_WE_target.translation() - _X_WE(arm).multiply(dp_E[arm])) > 1e-3
    # The measured pose moving during the chunk does not move the anchor.
    before = rig.target("left")
    rig.tick(0.02, poses={"left": _X_WE("left")})
    np.testing.assert_allclose(rig.target("left"), before, atol=TOL_M)


@pytest.mark.parametrize("j0, n_exec", [((2, 2, 1, 1), 3), ((0, 3, 5, 7), 2), ((4, 0, 0, 2), 5)])
def test_step_indexing_per_channel_group(j0, n_exec):
    params = ChunkExecutorParams(j0_tip=j0[0], j0_roll=j0[1], j0_jaw=j0[2], j0_energy=j0[3],
                                 n_exec=n_exec, interpolate=False,  # the staircase: one step per period
                                 energy_latch=False)  # energy passed through, so its index shows
    rig = Rig(ChunkExecutor(params, P_WT))
    steps = np.arange(CHUNK_LENGTH, dtype=float)
    rig.tick(0.0)
    # Values encode the index: dz = index mm, droll = index × 0.01 rad, jaw and energy = index / 20.
    chunk = _chunk(5.0, right_dz=steps * 1e-3, right_droll=steps * 0.01, right_jaw=steps / 20,
                   right_energy=steps / 20)
    X_WE_anchor = rig.poses["right"]
    roll_anchor = trocar_from_tip_pose(P_WT["right"], X_WE_anchor).roll
    t_received = 0.3
    for t in np.arange(t_received, t_received + 0.1 * (n_exec + 2), 0.01):
        rig.tick(t, chunk)
        step = min(int(np.floor((t - t_received) / 0.1 + 1e-6)), n_exec - 1)
        target = TrocarCoordinates.from_array(rig.target("right"))
        p_WE = tip_pose_from_trocar(P_WT["right"], target).translation()
        dz = (p_WE - X_WE_anchor.translation()) @ X_WE_anchor.rotation().col(2)
        assert dz == pytest.approx((j0[0] + step) * 1e-3, abs=1e-12)
        assert target.roll - roll_anchor == pytest.approx((j0[1] + step) * 0.01, abs=1e-12)
        assert rig.jaw("right") == pytest.approx((j0[2] + step) / 20)
        assert rig.energy == pytest.approx((j0[3] + step) / 20)
    assert EXECUTOR.step_indices(0.099) == {"tip": 2, "roll": 2, "jaw": 1, "energy": 1}
    assert EXECUTOR.step_fraction(0.05) == 0.0  # the default staircase
    smooth = ChunkExecutor(ChunkExecutorParams(interpolate=True), P_WT)
    assert smooth.step_fraction(0.05) == pytest.approx(0.5) and smooth.step_fraction(0.25) == 0.0
    assert EXECUTOR.step_indices(0.1) == {"tip": 3, "roll": 3, "jaw": 2, "energy": 2}
    assert EXECUTOR.step_indices(10.0) == {"tip": 4, "roll": 4, "jaw": 3, "energy": 3}


def test_new_chunk_waits_for_the_commitment_then_restarts_indexing_and_relatches_anchor():
    rig = Rig()
    chunk = _chunk(1.0, left_dx=np.full(CHUNK_LENGTH, 0.01), left_jaw=np.arange(CHUNK_LENGTH) / 20)
    rig.tick(0.0, chunk)
    rig.tick(0.25, chunk)
    assert rig.jaw("left") == pytest.approx(3 / 20)
    committed_target = rig.target("left")
    moved = _X_WE("left", TrocarCoordinates(0.3, 0.9, 2.8, 0.09))
    newer = _chunk(1.2, left_dx=np.full(CHUNK_LENGTH, 0.01), left_jaw=np.arange(CHUNK_LENGTH) / 20)
    # A newer chunk during the n_exec = 3 committed steps (0.0 … 0.3 s) waits: nothing changes.
    rig.tick(0.26, newer, poses={"left": moved})
    assert rig.jaw("left") == pytest.approx(3 / 20)
    np.testing.assert_allclose(rig.target("left"), committed_target, atol=TOL_M)
    # At the end of the commitment it is adopted: indexing restarts, the anchor is the pose then.
    rig.tick(0.30, newer)
    assert rig.jaw("left") == pytest.approx(1 / 20)
    p_WE = tip_pose_from_trocar(P_WT["left"], TrocarCoordinates.from_array(rig.target("left"))).translation()
    np.testing.assert_allclose(p_WE, moved.multiply([0.01, 0.0, 0.0]), atol=TOL_M)


def test_next_adoption_is_the_end_of_the_commitment_and_minus_infinity_while_any_chunk_is_taken():
    rig = Rig()
    next_adoption = lambda: rig.executor.GetOutputPort("next_adoption_s").Eval(rig.context)[0]  # noqa: E731
    rig.tick(0.0)
    assert next_adoption() == -np.inf  # nothing adopted yet: any chunk is taken at once
    rig.tick(0.02, _chunk(1.0))
    assert next_adoption() == pytest.approx(0.32, abs=1e-6) and next_adoption() < 0.32
    rig.tick(0.32, _chunk(1.1))  # adopted at that very time
    assert next_adoption() == pytest.approx(0.62, abs=1e-6)
    rig.tick(0.33, ActionChunk(1.2, np.zeros((CHUNK_LENGTH, NUM_ACTIONS)), False))  # a hold, adopted at once
    assert next_adoption() == -np.inf
    preempting = Rig(PREEMPTING)
    preempting.tick(0.0, _chunk(1.0))
    assert preempting.executor.GetOutputPort("next_adoption_s").Eval(preempting.context)[0] == -np.inf


def test_preempt_adopts_a_newer_chunk_at_once():
    rig = Rig(ChunkExecutor(ChunkExecutorParams(preempt=True), P_WT))
    rig.tick(0.0, _chunk(1.0, left_jaw=np.arange(CHUNK_LENGTH) / 20))
    rig.tick(0.25)
    assert rig.jaw("left") == pytest.approx(3 / 20)
    rig.tick(0.26, _chunk(1.2, left_jaw=np.arange(CHUNK_LENGTH) / 20))
    assert rig.jaw("left") == pytest.approx(1 / 20)


def test_an_unusable_chunk_is_replaced_at_once():
    rig = Rig()
    rig.tick(0.0, ActionChunk(0.5, np.zeros((CHUNK_LENGTH, NUM_ACTIONS)), False))  # the policy has nothing
    rig.tick(0.01, _chunk(1.0, left_jaw=np.arange(CHUNK_LENGTH) / 20))
    assert rig.jaw("left") == pytest.approx(1 / 20)


@pytest.mark.parametrize("spoil", ["invalid", "nan_unused_row", "inf_energy", "nan_pose"])
def test_holds_on_invalid_or_non_finite_chunk(spoil):
    rig = Rig()
    good = _chunk(1.0, left_dz=np.full(CHUNK_LENGTH, 0.01), left_jaw=np.full(CHUNK_LENGTH, 0.7),
                  right_jaw=np.full(CHUNK_LENGTH, 0.3), right_energy=np.ones(CHUNK_LENGTH))
    rig.tick(0.0, good)
    held = {arm: rig.target(arm) for arm in ARMS}
    assert rig.energy == 1.0
    actions = np.array(good.actions)
    poses = None
    valid = True
    if spoil == "invalid":
        valid = False
    elif spoil == "nan_unused_row":
        actions[15, ACTION_INDEX["left.dx"]] = np.nan
    elif spoil == "inf_energy":
        actions[:, ACTION_INDEX["right.energy"]] = np.inf
    else:
        poses = {"right": RigidTransform(np.full(3, np.nan))}
    actions[:, ACTION_INDEX["left.dz"]] = 0.05  # What a usable chunk would have moved to.
    actions[:, ACTION_INDEX["left.jaw"]] = 0.0
    for t in (0.1, 0.2, 0.5):
        rig.tick(t, ActionChunk(2.0, actions, valid), poses=poses)
        for arm in ARMS:
            np.testing.assert_allclose(rig.target(arm), held[arm], atol=0)
        assert (rig.jaw("left"), rig.jaw("right")) == (0.7, 0.3)
        assert rig.energy == 0.0


def test_hold_before_any_chunk_uses_measured_pose_and_initial_jaw():
    executor = ChunkExecutor(ChunkExecutorParams(initial_jaw_aperture=1.0), P_WT)
    simulator = Simulator(executor)
    context = simulator.get_mutable_context()
    for arm in ARMS:
        executor.GetInputPort(f"{arm}_tip_pose").FixValue(context, _X_WE(arm))
    executor.GetInputPort("action_chunk").FixValue(context, ActionChunk())
    simulator.Initialize()  # The initialization event sets targets before the first tick.
    for arm in ARMS:
        np.testing.assert_allclose(executor.GetOutputPort(f"{arm}_trocar_target").Eval(context),
                                   TIP[arm].as_array(), atol=TOL_M)
        assert executor.GetOutputPort(f"{arm}_jaw_command").Eval(context)[0] == 1.0
    simulator.AdvanceTo(0.05)
    assert executor.GetOutputPort("energy_request").Eval(context)[0] == 0.0
    assert not any(executor.HasDirectFeedthrough(i, o) for i in range(3) for o in range(5))


def test_energy_is_only_a_request():
    rig = Rig(ChunkExecutor(ChunkExecutorParams(energy_latch=False), P_WT))
    rig.tick(0.0, _chunk(1.0, right_energy=np.full(CHUNK_LENGTH, 0.62)))
    assert rig.energy == pytest.approx(0.62)  # Without the latch: passed on as a value.
    rig.tick(0.3, _chunk(1.1, right_energy=np.full(CHUNK_LENGTH, 1.7)))
    assert rig.energy == 1.0  # Clipped to the request range.
    latched = Rig()
    latched.tick(0.0, _chunk(1.0, right_energy=np.full(CHUNK_LENGTH, 0.62)))
    assert latched.energy == 1.0  # With it (default): a binary request.
    for executor in (EXECUTOR, rig.executor):  # Either way a request: the interlock owns the grant.
        assert "energy_command" not in [executor.get_output_port(i).get_name()
                                        for i in range(executor.num_output_ports())]


def _energy_chunk(anchor, energy, right_jaw=0.06):
    return _chunk(anchor, right_energy=np.full(CHUNK_LENGTH, energy), right_jaw=np.full(CHUNK_LENGTH, right_jaw))


def test_energy_latch_holds_a_flickering_request_across_replans():
    """A channel around the interlock's 0.5 threshold, one chunk per 0.1 s replan."""
    flicker = [0.3, 0.56, 0.42, 0.61, 0.33, 0.52, 0.28, 0.58]
    latched = Rig(PREEMPTING)
    passed = Rig(ChunkExecutor(ChunkExecutorParams(energy_latch=False, preempt=True), P_WT))
    seen = {"latched": [], "passed": []}
    for k, e in enumerate(flicker):
        for rig, name in ((latched, "latched"), (passed, "passed")):
            rig.tick(0.1 * k + 0.01, _energy_chunk(0.1 * k, e))
            seen[name].append(rig.energy)
    assert seen["latched"] == [0.0] + [1.0] * 7  # on at the first chunk ≥ 0.5, held while ≥ 0.25
    # Passed through, it is never above threshold on two consecutive chunks: SINGLE_REQUEST for ever.
    above = np.array(seen["passed"]) >= 0.5
    assert above.any() and not np.any(above[1:] & above[:-1])


def test_energy_latch_keeps_a_chunks_commitment_through_replans_that_do_not_ask():
    """What the policy does (issue 12): chunks sampled anew say "on" or "off", rarely in between. An
    asking chunk commits its n_exec = 3 committed steps (0.3 s); a replan that does not ask does not cut
    that short, one that asks extends it."""
    levels = [0.9, 0.05, 0.95, 0.1, 0.1, 0.1, 0.1]
    rig = Rig(PREEMPTING)
    seen = []
    for k, e in enumerate(levels):
        rig.tick(0.1 * k + 0.01, _energy_chunk(0.1 * k, e))
        seen.append(rig.energy)
    assert seen == [1.0, 1.0, 1.0, 1.0, 1.0, 0.0, 0.0]  # asked at 0.01 and 0.21: on until 0.51


@pytest.mark.parametrize("release", ["below_off", "jaw_opens_next_chunk", "jaw_opens_mid_chunk", "hold"])
def test_energy_latch_releases(release):
    rig = Rig(PREEMPTING)
    rig.tick(0.01, _energy_chunk(0.0, 0.9))
    assert rig.energy == 1.0
    t = 0.11
    if release == "below_off":
        rig.tick(t, _energy_chunk(0.1, 0.2))
        assert rig.energy == 1.0  # the first chunk's commitment runs until 0.31
        t = 0.01 + PARAMS.n_exec * PARAMS.action_period_s + 0.01
        rig.tick(t, _energy_chunk(0.1, 0.2))
    elif release == "jaw_opens_next_chunk":
        rig.tick(t, _energy_chunk(0.1, 0.9, right_jaw=0.8))
    elif release == "jaw_opens_mid_chunk":
        # Committed jaw steps 0.06, 0.35, 0.35: mean 0.25 ≤ 0.3, so the chunk asks ...
        jaw = np.r_[np.full(PARAMS.j0_jaw + 1, 0.06), np.full(CHUNK_LENGTH - PARAMS.j0_jaw - 1, 0.35)]
        opening = _chunk(0.1, right_energy=np.full(CHUNK_LENGTH, 0.9), right_jaw=jaw)
        rig.tick(t, opening)
        assert rig.energy == 1.0
        t += PARAMS.action_period_s  # ... until its next committed jaw step (0.35 > 0.3) is commanded.
        rig.tick(t, opening)
    else:
        rig.tick(t, ActionChunk(0.1, _energy_chunk(0.1, 0.9).actions, valid=False))
    assert rig.energy == 0.0
    rig.tick(t + 0.1, _energy_chunk(0.3, 0.4))
    assert rig.energy == 0.0  # Once released, 0.4 < energy_on does not ask again.


def test_energy_latch_rejects_thresholds_that_invert_the_hysteresis():
    with pytest.raises(ValueError, match="energy_off"):
        ChunkExecutor(ChunkExecutorParams(energy_on=0.3, energy_off=0.5), P_WT)


def test_rejects_j0_beyond_chunk():
    with pytest.raises(ValueError, match="j0_jaw"):
        ChunkExecutor(ChunkExecutorParams(j0_jaw=14, n_exec=3), P_WT)


def test_action_chunk_is_immutable():
    chunk = _chunk(1.0, left_dx=np.ones(CHUNK_LENGTH))
    with pytest.raises(ValueError):
        chunk.actions[0, 0] = 2.0
    assert chunk.column("left.dx").shape == (CHUNK_LENGTH,)
    assert not ActionChunk().is_usable()


def test_params_load_from_scenario_yaml():
    from pydrake.common.yaml import yaml_load_typed

    params = yaml_load_typed(schema=ChunkExecutorParams, data="j0_tip: 1\nn_exec: 4\n")
    assert (params.j0_tip, params.n_exec, params.j0_jaw) == (1, 4, 1)


def test_interpolated_tip_and_roll_move_linearly_between_steps_and_hold_on_the_last():
    rig = Rig(ChunkExecutor(ChunkExecutorParams(interpolate=True), P_WT))  # j0 tip/roll 2, jaw/energy 1, n_exec 3
    steps = np.arange(CHUNK_LENGTH, dtype=float)
    rig.tick(0.0)
    chunk = _chunk(5.0, right_dz=steps * 1e-3, right_droll=steps * 0.01, right_jaw=steps / 20)
    X_WE_anchor = rig.poses["right"]
    roll_anchor = trocar_from_tip_pose(P_WT["right"], X_WE_anchor).roll
    for t, expected_index, jaw_index in [(0.3, 2.0, 1), (0.33, 2.3, 1), (0.38, 2.8, 1), (0.45, 3.5, 2),
                                         (0.5, 4.0, 3), (0.7, 4.0, 3)]:
        rig.tick(t, chunk)
        target = TrocarCoordinates.from_array(rig.target("right"))
        p_WE = tip_pose_from_trocar(P_WT["right"], target).translation()
        dz = (p_WE - X_WE_anchor.translation()) @ X_WE_anchor.rotation().col(2)
        assert dz == pytest.approx(expected_index * 1e-3, abs=1e-9), t
        assert target.roll - roll_anchor == pytest.approx(expected_index * 0.01, abs=1e-9), t
        assert rig.jaw("right") == pytest.approx(jaw_index / 20), t  # the jaw stays on its step


def test_an_arm_not_yet_measured_holds_until_its_first_pose_then_starts_there():
    # A hardware arm before its first status: its tip pose is unknown (NaN). Its target must be unknown
    # too (the RCM IK holds on NaN), not zeros or a default posture's tip, which the IK would drive to.
    unknown = RigidTransform(np.vstack([np.full((3, 4), np.nan), [0.0, 0.0, 0.0, 1.0]]))
    executor = ChunkExecutor(PARAMS, P_WT)
    context = executor.CreateDefaultContext()
    executor.GetInputPort("action_chunk").FixValue(context, ActionChunk())
    executor.GetInputPort("left_tip_pose").FixValue(context, unknown)
    executor.GetInputPort("right_tip_pose").FixValue(context, _X_WE("right"))
    executor.ExecuteInitializationEvents(context)
    assert np.isnan(executor.GetOutputPort("left_trocar_target").Eval(context)).all()
    executor.ExecuteForcedEvents(context)
    assert np.isnan(executor.GetOutputPort("left_trocar_target").Eval(context)).all()
    np.testing.assert_allclose(executor.GetOutputPort("right_trocar_target").Eval(context),
                               TIP["right"].as_array(), atol=1e-9)
    executor.GetInputPort("left_tip_pose").FixValue(context, _X_WE("left"))
    context.SetTime(0.01)
    executor.ExecuteForcedEvents(context)
    np.testing.assert_allclose(executor.GetOutputPort("left_trocar_target").Eval(context),
                               TIP["left"].as_array(), atol=1e-9)


@pytest.mark.parametrize("anchor_pose", ["observation", "adoption"])
def test_a_chunk_is_unwound_from_the_tip_pose_at_its_anchor_time(anchor_pose):
    # The arm moves in depth while the policy infers: the chunk's deltas describe the motion from the
    # observation's instant, so unwound from the pose measured then ("observation"), its step-j0 target
    # is the anchor pose moved by that step's delta; unwound from the pose at adoption, the motion since
    # the anchor is counted twice.
    executor = ChunkExecutor(ChunkExecutorParams(anchor_pose=anchor_pose), P_WT)
    rig = Rig(executor)
    depth = {t: 0.08 + 0.02 * t for t in np.round(np.arange(0.0, 0.51, 0.01), 2)}  # 20 mm/s deeper
    for t, d in depth.items():
        if t < 0.5:
            rig.tick(t, poses={arm: _X_WE(arm, TrocarCoordinates(TIP[arm].roll, TIP[arm].depression,
                                                               TIP[arm].heading, d)) for arm in ARMS})
    dz = 0.004  # step j0 holds +4 mm along the tip's z
    columns = {f"{arm}_dz": np.arange(CHUNK_LENGTH) * dz / PARAMS.j0_tip for arm in ARMS}
    poses_now = {arm: _X_WE(arm, TrocarCoordinates(TIP[arm].roll, TIP[arm].depression, TIP[arm].heading,
                                                   depth[0.5])) for arm in ARMS}
    rig.tick(0.5, _chunk(0.2, **columns), poses=poses_now)
    base_t = 0.2 if anchor_pose == "observation" else 0.5
    for arm in ARMS:
        X_base = _X_WE(arm, TrocarCoordinates(TIP[arm].roll, TIP[arm].depression, TIP[arm].heading, depth[base_t]))
        expected = trocar_from_tip_pose(P_WT[arm], X_base.multiply(RigidTransform([0.0, 0.0, dz])))
        np.testing.assert_allclose(rig.target(arm), expected.as_array(), atol=1e-9)


def test_an_anchor_older_than_the_pose_history_takes_its_oldest_pose():
    executor = ChunkExecutor(ChunkExecutorParams(anchor_pose="observation", pose_history_s=0.1), P_WT)
    rig = Rig(executor)
    for k in range(31):  # 0 … 0.3 s, the depth growing by 1 mm per tick
        t = round(0.01 * k, 2)
        rig.tick(t, poses={arm: _X_WE(arm, TrocarCoordinates(TIP[arm].roll, TIP[arm].depression,
                                                           TIP[arm].heading, 0.08 + 0.001 * k)) for arm in ARMS})
    rig.tick(0.31, _chunk(0.0))  # all-zero deltas: the target is the anchor pose itself
    for arm in ARMS:
        # History kept from 0.21 s (0.31 − 0.1): the oldest pose is the depth of tick 21.
        assert rig.target(arm)[3] == pytest.approx(0.08 + 0.001 * 21, abs=1e-9)


def test_anchor_pose_must_be_known():
    with pytest.raises(ValueError, match="anchor_pose"):
        ChunkExecutor(ChunkExecutorParams(anchor_pose="later"), P_WT)
