"""ChunkExecutor `timing: anchor` (UMI's timing rules, issue 21 item 3a): steps already past when a chunk
arrives are dropped, and the arm's waypoints are sent early by its own delay (and lag)."""

import numpy as np
import pytest

from lapdrake.chunks import ACTION_INDEX, ActionChunk, NUM_ACTIONS
from lapdrake.contract import ARMS, CHUNK_LENGTH
from lapdrake.geometry import TrocarCoordinates, tip_pose_from_trocar
from lapdrake.scenario import ScenarioError, load_scenario, validate_scenario
from lapdrake.systems.control.chunk_executor import ChunkExecutor, ChunkExecutorParams

P_WT = {"left": np.array([0.45, 0.12, 0.30]), "right": np.array([0.45, -0.12, 0.30])}
TIP = {"left": TrocarCoordinates(0.3, 0.9, 2.8, 0.08), "right": TrocarCoordinates(-0.5, 1.0, -2.6, 0.1)}
STEP_S = 0.1


def _indexed_chunk(anchor_s: float) -> ActionChunk:
    """Each step's jaw columns say its index (j / 15), its energy is on from step 8, the rest still."""
    actions = np.zeros((CHUNK_LENGTH, NUM_ACTIONS))
    for arm in ARMS:
        actions[:, ACTION_INDEX[f"{arm}.jaw"]] = np.arange(CHUNK_LENGTH) / (CHUNK_LENGTH - 1)
    actions[8:, ACTION_INDEX["right.energy"]] = 1.0
    actions[:, ACTION_INDEX["right.jaw"]] = np.where(np.arange(CHUNK_LENGTH) >= 6, 0.0,
                                                     actions[:, ACTION_INDEX["right.jaw"]])
    return ActionChunk(anchor_s, actions, True)


def _run(params: ChunkExecutorParams, stream, until_s: float):
    """Ticks the executor every 10 ms; `stream` is [(arrival time, chunk)]. Returns per tick (t, the
    executed steps (anchor, {group: step}), left jaw, energy request)."""
    executor = ChunkExecutor(params, P_WT)
    context = executor.CreateDefaultContext()
    for arm in ARMS:
        executor.GetInputPort(f"{arm}_tip_pose").FixValue(context, tip_pose_from_trocar(P_WT[arm], TIP[arm]))
    out, current = [], ActionChunk()
    for t in np.round(np.arange(0.0, until_s, 0.01), 6):
        for arrival, chunk in stream:
            if abs(arrival - t) < 1e-9:
                current = chunk
        executor.GetInputPort("action_chunk").FixValue(context, current)
        context.SetTime(float(t))
        executor.ExecuteForcedEvents(context)
        out.append((float(t), executor.executed_steps(context),
                    executor.GetOutputPort("left_jaw_command").Eval(context)[0],
                    executor.GetOutputPort("energy_request").Eval(context)[0]))
    return out


def _at(ticks, t):
    return next(x for x in ticks if abs(x[0] - t) < 1e-9)


ANCHOR = ChunkExecutorParams(timing="anchor")


@pytest.mark.parametrize("delay_s", [0.0, 0.13, 0.23])
def test_steps_already_past_on_arrival_are_dropped(delay_s):
    ticks = _run(ANCHOR, [(round(1.0 + delay_s, 2), _indexed_chunk(1.0))], 1.8)
    arrival = _at(ticks, round(1.0 + delay_s, 2))
    _, steps = arrival[1], arrival[1][1]
    first_jaw = int(np.floor(delay_s / STEP_S + 1e-6))  # the jaw has no lead: the step for "now"
    assert steps["jaw"] == first_jaw and arrival[2] == pytest.approx(first_jaw / (CHUNK_LENGTH - 1))
    # The tip and roll are sent 85 ms early: the step for now + 85 ms.
    assert steps["tip"] == steps["roll"] == int(np.floor((delay_s + 0.085) / STEP_S + 1e-6))


def test_the_step_sent_at_a_time_does_not_depend_on_the_inference_delay():
    # Anchored at 1.0, arriving 30 ms or 130 ms later: at 1.25 s both send the steps for 1.25 (+ 85 ms).
    a = _at(_run(ANCHOR, [(1.03, _indexed_chunk(1.0))], 1.4), 1.25)[1][1]
    b = _at(_run(ANCHOR, [(1.13, _indexed_chunk(1.0))], 1.4), 1.25)[1][1]
    assert a == b == {"tip": 3, "roll": 3, "jaw": 2, "energy": 2}
    # The paper's "adoption" timing counts from the adoption instead: j0 + steps since it.
    adoption = ChunkExecutorParams()
    a = _at(_run(adoption, [(1.03, _indexed_chunk(1.0))], 1.4), 1.25)[1][1]
    b = _at(_run(adoption, [(1.13, _indexed_chunk(1.0))], 1.4), 1.25)[1][1]
    assert a["jaw"] == adoption.j0_jaw + 2 and b["jaw"] == adoption.j0_jaw + 1


def test_the_lag_leads_the_arm_waypoints_when_asked():
    with_lag = ChunkExecutorParams(timing="anchor", lead_lag=True)
    steps = _at(_run(with_lag, [(1.1, _indexed_chunk(1.0))], 1.3), 1.1)[1][1]
    assert steps["tip"] == int(np.floor((0.1 + 0.085 + 0.205) / STEP_S + 1e-6)) == 3
    assert steps["jaw"] == 1
    custom = ChunkExecutor(ChunkExecutorParams(timing="anchor", arm_delay_s=0.3, jaw_lead_s=0.1), P_WT)
    assert custom.anchor_indices(1.0, 1.0)[0] == {"tip": 3, "roll": 3, "jaw": 1, "energy": 1}


def test_a_chunk_whose_steps_are_all_past_holds_its_last_step():
    ticks = _run(ANCHOR, [(3.0, _indexed_chunk(1.0))], 3.2)
    steps = _at(ticks, 3.0)[1][1]
    assert set(steps.values()) == {CHUNK_LENGTH - 1}
    assert _at(ticks, 3.0)[2] == pytest.approx(1.0)


def test_the_executed_stream_advances_one_step_per_action_period_across_commitments():
    # A chunk every 100 ms, each 80 ms late: the executed jaw step is always the one for the current
    # time, so the jaw's stream of "times it is for" is continuous across replans (no repeated or
    # skipped steps, unlike a fixed j0 under a varying delay).
    stream = [(round(a + 0.08, 2), _indexed_chunk(a)) for a in np.round(np.arange(1.0, 2.0, 0.1), 2)]
    ticks = _run(ANCHOR, stream, 2.0)
    for t in np.round(np.arange(1.15, 1.95, 0.1), 2):
        anchor, steps = _at(ticks, t)[1]
        assert anchor + steps["jaw"] * STEP_S == pytest.approx(np.floor(t * 10 + 1e-6) / 10, abs=1e-9)


def test_the_energy_latch_reads_the_steps_committed_from_arrival():
    # Energy on from step 8 with the cutting jaw closed from step 6: a chunk arriving with its jaw and
    # energy steps at 8 asks; one arriving at step 2 commits steps 2-4 (energy off) and does not.
    late = _run(ANCHOR, [(1.8, _indexed_chunk(1.0))], 1.9)
    assert _at(late, 1.8)[3] == 1.0
    early = _run(ANCHOR, [(1.2, _indexed_chunk(1.0))], 1.3)
    assert _at(early, 1.2)[3] == 0.0


def test_the_timing_is_a_scenario_option_checked_by_name():
    scenario = load_scenario()
    assert scenario.control.executor.timing == "adoption"  # off until measured in closed loop
    scenario.control.executor.timing = "umi"
    with pytest.raises(ScenarioError, match="control.executor.timing"):
        validate_scenario(scenario)
    scenario.control.executor.timing = "anchor"
    scenario.control.executor.arm_delay_s = -0.1
    with pytest.raises(ScenarioError, match="control.executor.arm_delay_s"):
        validate_scenario(scenario)
    with pytest.raises(ValueError, match="timing"):
        ChunkExecutor(ChunkExecutorParams(timing="later"), P_WT)
