"""Regression guard (issue 12): a policy's energy channel reaches the generator through the executor and
the interlock in closed loop, at the scenario's rates, when the cutting jaw is closed, and never when open.

The learned policy asked for energy ~8 times per episode, every request denied SINGLE_REQUEST: its
diffusion-sampled energy channel flickered around the interlock's threshold from one chunk to the next,
and the executor, replanning every 0.1 s, passed each chunk's value through, so the interlock (two
consecutive requests above threshold) never saw two in a row. A tiny diagram is enough to catch that:
a stand-in policy publishing such chunks at 10 Hz → ChunkExecutor (100 Hz) → EnergyInterlock (10 Hz).
"""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from lapdrake.chunks import ACTION_INDEX, NUM_ACTIONS, ActionChunk
from lapdrake.contract import ARMS, CHUNK_LENGTH
from lapdrake.geometry import TrocarCoordinates, tip_pose_from_trocar
from lapdrake.systems.control.chunk_executor import ENERGY_REQUEST, ChunkExecutor, ChunkExecutorParams
from lapdrake.systems.control.energy_interlock import EnergyInterlock, EnergyInterlockParams, InterlockReason

P_WT = {"left": np.array([0.13, -0.035, 0.12]), "right": np.array([0.06, 0.075, 0.14])}
POLICY_PERIOD_S = 0.1  # control.policy_period_s in simulation: a replan every action step
CUT_S = 2.0
# The StageMonitor scores a cut after 0.5 s of energy with the jaw on tissue; ask for twice that.
MIN_GRANTED_S = 1.0


class FlickeringPolicy(LeafSystem):
    """Stands in for the PolicySystem: every `period_s` a new chunk (anchored now) whose energy channel
    is a fresh draw around the 0.5 threshold (as a diffusion sample near a binary label's boundary is),
    asking for energy from CUT_S on, with the cutting jaw commanded closed throughout."""

    def __init__(self, jaw_command: float, seed: int = 0, bimodal: bool = False):
        super().__init__()
        self._jaw, self._seed, self._bimodal = jaw_command, seed, bimodal
        self._index = self.DeclareAbstractState(AbstractValue.Make(ActionChunk()))
        self.DeclareAbstractOutputPort("action_chunk", lambda: AbstractValue.Make(ActionChunk()),
                                       lambda c, o: o.set_value(c.get_abstract_state(self._index).get_value()),
                                       prerequisites_of_calc={self.abstract_state_ticket(self._index)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(POLICY_PERIOD_S, 0.0, self._step)

    def _step(self, context, state):
        t = context.get_time()
        rng = np.random.default_rng([self._seed, int(round(t * 1e3))])
        actions = np.zeros((CHUNK_LENGTH, NUM_ACTIONS))
        actions[:, ACTION_INDEX["right.jaw"]] = self._jaw
        if t >= CUT_S and self._bimodal:
            # What the trained policy does: each chunk says "on" (≈ 1) or "off" (≈ 0), on 60 % of chunks.
            level = 1.0 if rng.uniform() < 0.6 else 0.0
            actions[:, ACTION_INDEX["right.energy"]] = np.clip(level + rng.normal(0, 0.05, CHUNK_LENGTH), 0, 1)
        elif t >= CUT_S:
            # Per chunk a level near threshold, per step a little noise: mean 0.5, as often below as above.
            actions[:, ACTION_INDEX["right.energy"]] = rng.uniform(0.3, 0.7) + rng.normal(0, 0.03, CHUNK_LENGTH)
        state.get_mutable_abstract_state(self._index).set_value(ActionChunk(t, actions, True))


def _run(jaw_command: float, measured_jaw: float, energy_latch: bool, seed: int = 0, duration_s: float = 4.0,
         bimodal: bool = False, preempt: bool = False):
    builder = DiagramBuilder()
    policy = builder.AddSystem(FlickeringPolicy(jaw_command, seed, bimodal))
    executor = builder.AddSystem(ChunkExecutor(ChunkExecutorParams(energy_latch=energy_latch, preempt=preempt), P_WT))
    interlock = builder.AddSystem(EnergyInterlock(EnergyInterlockParams()))  # the scenario's: 10 Hz, 0.5, 0.1
    builder.Connect(policy.get_output_port(), executor.GetInputPort("action_chunk"))
    for arm in ARMS:
        X_WE = tip_pose_from_trocar(P_WT[arm], TrocarCoordinates(0.0, 0.9, 2.0, 0.09))
        pose = builder.AddSystem(ConstantValueSource(AbstractValue.Make(RigidTransform(X_WE))))
        builder.Connect(pose.get_output_port(), executor.GetInputPort(f"{arm}_tip_pose"))
    builder.Connect(executor.GetOutputPort(ENERGY_REQUEST), interlock.GetInputPort("energy_request"))
    for port, value in (("cutting_jaw_aperture", measured_jaw), ("armed", 1.0), ("operator_enable", 1.0),
                        ("stale", 0.0)):
        source = builder.AddSystem(ConstantVectorSource([value]))
        builder.Connect(source.get_output_port(), interlock.GetInputPort(port))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration_s)
    return interlock.GetOutputPort("log").Eval(interlock.GetMyContextFromRoot(simulator.get_context()))


# The executor commits n_exec steps of a chunk (default) or adopts every chunk at once (preempt: the
# executor before issue 12's finding, and what the latch was made for): the guard holds for both.
@pytest.mark.parametrize("preempt", [False, True], ids=["commit", "preempt"])
@pytest.mark.parametrize("bimodal", [False, True], ids=["near_threshold", "on_or_off"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_flickering_energy_channel_is_granted_with_the_cutting_jaw_closed_on_tissue(seed, bimodal, preempt):
    # Committing, the executor decides once per n_exec action periods (0.3 s): a longer window.
    log = _run(jaw_command=0.06, measured_jaw=0.07, energy_latch=True, seed=seed, bimodal=bimodal,
               preempt=preempt, duration_s=4.0 if preempt else 8.0)
    assert log.granted_s >= MIN_GRANTED_S
    # No request is isolated: a SINGLE_REQUEST denial is only ever a run's first tick, granted next.
    entries = log.entries
    for k, entry in enumerate(entries):
        if entry.reason == InterlockReason.SINGLE_REQUEST:
            assert k + 1 < len(entries) and entries[k + 1].granted, entry
    if preempt:  # only an onset's first tick; a bimodal channel may drop out (three "off" chunks) once
        assert log.denials_by_reason[InterlockReason.SINGLE_REQUEST] <= (2 if bimodal else 1)
    assert log.granted_with_jaw_open_s == 0.0


@pytest.mark.parametrize("preempt", [False, True], ids=["commit", "preempt"])
@pytest.mark.parametrize("bimodal", [False, True], ids=["near_threshold", "on_or_off"])
@pytest.mark.parametrize("jaw_command", [0.06, 0.9])  # commanded closed (tissue too thick) or open
def test_the_same_channel_is_never_granted_with_the_cutting_jaw_open(jaw_command, bimodal, preempt):
    log = _run(jaw_command=jaw_command, measured_jaw=0.6, energy_latch=True, bimodal=bimodal, preempt=preempt)
    assert log.granted_s == 0.0 and log.granted_with_jaw_open_s == 0.0
    if jaw_command > 0.5:  # the executor releases the request itself: nothing reaches the interlock
        assert log.num_denials == 0
    else:
        assert log.denials_by_reason[InterlockReason.JAW_OPEN] > 0


@pytest.mark.parametrize("bimodal", [False, True], ids=["near_threshold", "on_or_off"])
def test_the_guard_catches_the_pass_through_executor(bimodal):
    """What the guard exists for: the pre-issue-12 executor (channel passed through) loses most of the
    energy to SINGLE_REQUEST denials on the same chunks."""
    latched = _run(jaw_command=0.06, measured_jaw=0.07, energy_latch=True, bimodal=bimodal, preempt=True)
    passed = _run(jaw_command=0.06, measured_jaw=0.07, energy_latch=False, bimodal=bimodal, preempt=True)
    assert passed.denials_by_reason[InterlockReason.SINGLE_REQUEST] >= 3
    assert passed.granted_s < 0.7 * latched.granted_s
