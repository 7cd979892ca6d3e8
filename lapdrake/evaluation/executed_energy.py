"""The energy a policy's chunks get executed with: the ChunkExecutor's request, for the acceptance gates
(lapdrake.learning.gates reads it through its `execute_energy` argument, as learning sits below systems)."""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from lapdrake import contract
from lapdrake.chunks import ActionChunk
from lapdrake.systems.chunk_executor import ENERGY_REQUEST, ChunkExecutor, ChunkExecutorParams, tip_pose_port


def executed_energy(anchor_times_s: np.ndarray, chunks: np.ndarray, executor_params=None) -> np.ndarray:
    """(A,) bool: the ChunkExecutor's energy request half an anchor period after each anchor, the chunk of
    anchor a (chunks (A, 16, 11), raw) published at anchor_times_s[a], as a synchronous policy publishes
    it. The anchor tip poses do not enter the energy request; any finite pose makes a chunk usable."""
    t = np.asarray(anchor_times_s, float)
    if len(t) == 0:
        return np.zeros(0, bool)
    executor = ChunkExecutor(executor_params or ChunkExecutorParams(),
                             {arm: np.zeros(3) for arm in contract.ARMS})
    context = executor.CreateDefaultContext()
    for arm in contract.ARMS:
        executor.GetInputPort(tip_pose_port(arm)).FixValue(context, RigidTransform([0.0, 0.0, -0.1]))
    chunk_port = executor.GetInputPort("action_chunk")
    chunk_port.FixValue(context, ActionChunk())
    context.SetTime(float(t[0]))
    simulator = Simulator(executor, context)
    simulator.Initialize()
    half = 0.5 * float(np.min(np.diff(t))) if len(t) > 1 else 0.05
    requests = np.zeros(len(t), bool)
    for a, t_a in enumerate(t):
        simulator.AdvanceTo(float(t_a))
        chunk_port.FixValue(context, ActionChunk(float(t_a), chunks[a], True))
        simulator.AdvanceTo(float(t_a) + half)
        requests[a] = executor.GetOutputPort(ENERGY_REQUEST).Eval(context)[0] > 0.5
    return requests
