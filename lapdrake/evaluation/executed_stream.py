"""What a policy's chunks get executed as: the ChunkExecutor's jaw commands and energy request, for the
acceptance gates (lapdrake.learning.gates reads them through its `execute` argument, as learning sits
below systems). One executor run gives both, so the jaw and energy gates read the same stream."""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator

from lapdrake import contract
from lapdrake.chunks import ActionChunk
from lapdrake.learning.gates import ExecutedStream
from lapdrake.systems.control.chunk_executor import ENERGY_REQUEST, ChunkExecutor, ChunkExecutorParams, tip_pose_port


def executed_stream(anchor_times_s: np.ndarray, chunks: np.ndarray, executor_params=None) -> ExecutedStream:
    """The chunk of anchor a (chunks (A, 16, 11), raw) published to a ChunkExecutor at anchor_times_s[a],
    as a synchronous policy publishes it, and the executor read once per action period, mid-period (away
    from the step boundaries), from the first anchor to one anchor period after the last. Each reading
    is labelled with the time its executed step is *for* (its chunk's anchor + step index × action
    period): the executor runs j0 steps ahead of the chunk's anchor on purpose (to absorb the arm's and
    the inference's delays), and the gates compare with the demonstration on the demonstration's clock.
    The jaws are the commanded apertures, the energy the executor's request (latch and hysteresis
    included). While the executor holds (no usable chunk) nothing is read. The anchor tip poses do not
    enter jaw or energy; any finite pose makes a chunk usable."""
    params = executor_params or ChunkExecutorParams()
    t = np.asarray(anchor_times_s, float)
    empty = ExecutedStream(np.zeros(0), np.zeros((0, len(contract.ARMS))), np.zeros(0), np.zeros(0, bool))
    if len(t) == 0:
        return empty
    executor = ChunkExecutor(params, {arm: np.zeros(3) for arm in contract.ARMS})
    context = executor.CreateDefaultContext()
    for arm in contract.ARMS:
        executor.GetInputPort(tip_pose_port(arm)).FixValue(context, RigidTransform([0.0, 0.0, -0.1]))
    chunk_port = executor.GetInputPort("action_chunk")
    chunk_port.FixValue(context, ActionChunk())
    context.SetTime(float(t[0]))
    simulator = Simulator(executor, context)
    simulator.Initialize()
    step_s = params.action_period_s
    period_s = float(np.min(np.diff(t))) if len(t) > 1 else step_s
    samples = np.arange(t[0] + 0.5 * step_s, t[-1] + period_s, step_s)
    jaw_ports = [executor.GetOutputPort(contract.jaw_command_port(arm)) for arm in contract.ARMS]
    jaw_t, jaw, energy_t, energy = [], [], [], []
    a = 0
    for t_s in samples:
        while a < len(t) and t[a] <= t_s:  # publish every anchor up to this reading at its own time
            simulator.AdvanceTo(float(max(t[a], context.get_time())))
            chunk_port.FixValue(context, ActionChunk(float(t[a]), chunks[a], True))
            a += 1
        simulator.AdvanceTo(float(t_s))
        steps = executor.executed_steps(context)
        if steps is None:
            continue
        anchor, k = steps
        jaw_t.append(anchor + k["jaw"] * step_s)
        jaw.append([port.Eval(context)[0] for port in jaw_ports])
        energy_t.append(anchor + k["energy"] * step_s)
        energy.append(executor.GetOutputPort(ENERGY_REQUEST).Eval(context)[0] > 0.5)
    if not jaw_t:
        return empty
    return ExecutedStream(np.array(jaw_t), np.array(jaw, float), np.array(energy_t), np.array(energy, bool))
