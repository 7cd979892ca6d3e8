"""MeanDemonstrationReplay: the mean demonstration, replayed open loop on the oracle phase clock.

The `open_loop_replay` baseline of the evaluation protocol (issue 21), a driver in the policy's place:
no image, no observation, only the phase the policy is conditioned on. Its table
(lapdrake.evaluation.baselines.mean_demonstration) holds, for each phase and each bin of the fraction of
that phase elapsed, the mean of the demonstrations' 16-step action chunks anchored there: each
demonstration's phases are time-warped onto the fraction 0..1, and the oracle phase (the StageMonitor's
ordinal and its fraction on the nominal phase clock) maps the fraction back to time. The chunks run
through the same ChunkExecutor, RCM IK and governor as the policy's; the executor unwinds each in the
measured tip frame, as it does the policy's. If this scores as the policy does, the protocol selects
memory, not sight.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lapdrake.chunks import ActionChunk
from lapdrake.contract import ACTION_NAMES, CHUNK_LENGTH, PHASES


class MeanDemonstrationTable:
    """`chunks` (phases, bins, CHUNK_LENGTH, actions): the mean chunk of each phase and fraction bin
    (bin b covers fractions [b, b + 1) / bins; a fraction of 1 is the last bin)."""

    def __init__(self, chunks: np.ndarray, counts: np.ndarray):
        chunks = np.asarray(chunks, float)
        if chunks.ndim != 4 or chunks.shape[0] != len(PHASES) or chunks.shape[2:] != (CHUNK_LENGTH, len(ACTION_NAMES)):
            raise ValueError(f"a mean demonstration table is ({len(PHASES)}, bins, {CHUNK_LENGTH}, "
                             f"{len(ACTION_NAMES)}), not {chunks.shape}")
        if not np.isfinite(chunks).all():
            raise ValueError("a mean demonstration table has non-finite actions")
        self.chunks, self.counts = chunks, np.asarray(counts, int)
        self.chunks.flags.writeable = False

    @property
    def bins(self) -> int:
        return self.chunks.shape[1]

    def chunk(self, phase: int, fraction: float) -> np.ndarray:
        """The mean chunk at this phase ordinal and fraction of it elapsed."""
        p = int(np.clip(int(round(phase)), 0, len(PHASES) - 1))
        b = int(np.clip(np.floor(float(fraction) * self.bins), 0, self.bins - 1))
        return self.chunks[p, b]

    def save(self, path) -> None:
        np.savez(path, chunks=self.chunks, counts=self.counts, action_names=np.array(ACTION_NAMES))

    @staticmethod
    def load(path) -> "MeanDemonstrationTable":
        with np.load(path, allow_pickle=False) as data:
            names = tuple(str(n) for n in data["action_names"])
            if names != tuple(ACTION_NAMES):
                raise ValueError(f"{path}: action_names {names} differ from the contract's")
            return MeanDemonstrationTable(data["chunks"], data["counts"])


class MeanDemonstrationReplay(LeafSystem):
    """
    .. pydrake_system::

        name: MeanDemonstrationReplay
        input_ports:
        - phase
        output_ports:
        - action_chunk

    Every `period_s` (the policy's period) it publishes the table's mean chunk for the `phase` input
    ([ordinal, fraction, time to boundary], PhaseSource) as a lapdrake.chunks.ActionChunk anchored at
    that time, into the Context's abstract state; the ChunkExecutor adopts them as it adopts a policy's.
    Before the first step it publishes nothing usable (the executor holds).
    """

    def __init__(self, table, period_s: float = 0.1):
        super().__init__()
        self._table = table if isinstance(table, MeanDemonstrationTable) else MeanDemonstrationTable.load(table)
        self._phase = self.DeclareVectorInputPort("phase", 3)
        self._chunk = self.DeclareAbstractState(AbstractValue.Make(ActionChunk()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(float(period_s), 0.0, self._step)
        self.DeclareAbstractOutputPort(
            "action_chunk", lambda: AbstractValue.Make(ActionChunk()),
            lambda context, output: output.set_value(context.get_abstract_state(self._chunk).get_value()),
            prerequisites_of_calc={self.abstract_state_ticket(self._chunk)})

    def _step(self, context, state):
        phase, fraction, _ = self._phase.Eval(context)
        chunk = ActionChunk(anchor_time_s=context.get_time(), actions=self._table.chunk(phase, fraction), valid=True)
        state.get_mutable_abstract_state(self._chunk).set_value(chunk)
