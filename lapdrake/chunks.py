"""The action chunk passed from the policy to the ChunkExecutor (docs/design.md §2, §5)."""

from __future__ import annotations

import dataclasses

import numpy as np

from lapdrake.contract import ACTION_NAMES, CHUNK_LENGTH, ImmutableValue

ACTION_INDEX = {name: i for i, name in enumerate(ACTION_NAMES)}
NUM_ACTIONS = len(ACTION_NAMES)


@dataclasses.dataclass(frozen=True)
class ActionChunk(ImmutableValue):
    """One policy output: CHUNK_LENGTH steps at the action rate, columns laid out as ACTION_NAMES.

    anchor_time_s: the time the chunk refers to (its first step; host clock). A changed anchor time is
        how a consumer recognises a new chunk.
    actions: (CHUNK_LENGTH, len(ACTION_NAMES)). Per arm tip-frame deltas (dx, dy, dz in metres, droll in
        radians) relative to the chunk's anchor tip pose, the absolute jaw aperture (0 closed … 1 open);
        last the absolute right-arm energy request (0 … 1). Stored read-only.
    valid: False when the policy has nothing to offer (e.g. before its first inference); consumers hold.
    """

    anchor_time_s: float = -np.inf
    actions: np.ndarray = dataclasses.field(
        default_factory=lambda: np.full((CHUNK_LENGTH, NUM_ACTIONS), np.nan))
    valid: bool = False

    def __post_init__(self):
        actions = np.array(self.actions, dtype=float).reshape(CHUNK_LENGTH, NUM_ACTIONS)
        actions.flags.writeable = False
        object.__setattr__(self, "actions", actions)
        object.__setattr__(self, "anchor_time_s", float(self.anchor_time_s))
        object.__setattr__(self, "valid", bool(self.valid))


    def column(self, name: str) -> np.ndarray:
        """The CHUNK_LENGTH values of one ACTION_NAMES channel, e.g. "right.energy"."""
        return self.actions[:, ACTION_INDEX[name]]

    def is_usable(self) -> bool:
        """Valid and every value finite."""
        return self.valid and bool(np.all(np.isfinite(self.actions)))


@dataclasses.dataclass(frozen=True)
class PlannedActions(ImmutableValue):
    """What the ChunkExecutor will send from now on if it adopts no new chunk (its `planned_actions`
    output), laid out as a chunk anchored now, for the policy to continue (inpainting, issue 21).

    time_s: now, the first step's time; steps `action_period_s` apart (the chunk's).
    actions: (K, len(ACTION_NAMES)), K ≤ CHUNK_LENGTH: per arm the commanded tip position and roll as
        deltas in the tip frame measured now (the frame a chunk computed now is anchored in), the jaw
        aperture and the right arm's energy channel of the steps the executor will send. Empty while it
        holds (no usable chunk).
    committed_until_s: the end of the current commitment (before it no new chunk is adopted).
    """

    time_s: float = -np.inf
    action_period_s: float = 0.1
    actions: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, NUM_ACTIONS)))
    committed_until_s: float = -np.inf

    def __post_init__(self):
        actions = np.array(self.actions, dtype=float).reshape(-1, NUM_ACTIONS)
        actions.flags.writeable = False
        object.__setattr__(self, "actions", actions)


    def prefix_for(self, anchor_time_s: float, until_s: float) -> tuple[np.ndarray, np.ndarray]:
        """(prefix (CHUNK_LENGTH, n) raw, mask (CHUNK_LENGTH,) bool) of a chunk anchored at
        `anchor_time_s`: its steps whose times (anchor + j periods) fall before `until_s` and within
        these planned steps (to half a period), each the planned step nearest in time."""
        prefix = np.zeros((CHUNK_LENGTH, NUM_ACTIONS))
        mask = np.zeros(CHUNK_LENGTH, bool)
        if len(self.actions) == 0 or not np.isfinite(self.time_s):
            return prefix, mask
        dt = self.action_period_s
        for j in range(CHUNK_LENGTH):
            t_j = anchor_time_s + j * dt
            i = int(np.floor((t_j - self.time_s) / dt + 0.5))
            if t_j < until_s - 1e-9 and 0 <= i < len(self.actions):
                prefix[j], mask[j] = self.actions[i], True
        return prefix, mask
