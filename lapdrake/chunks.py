"""The action chunk passed from the policy to the ChunkExecutor (docs/design.md §2, §5)."""

from __future__ import annotations

import dataclasses

import numpy as np

from lapdrake.contract import ACTION_NAMES, CHUNK_LENGTH

ACTION_INDEX = {name: i for i, name in enumerate(ACTION_NAMES)}
NUM_ACTIONS = len(ACTION_NAMES)


@dataclasses.dataclass(frozen=True)
class ActionChunk:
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

    def __deepcopy__(self, memo):
        return self  # Immutable (actions is read-only).

    def column(self, name: str) -> np.ndarray:
        """The CHUNK_LENGTH values of one ACTION_NAMES channel, e.g. "right.energy"."""
        return self.actions[:, ACTION_INDEX[name]]

    def is_usable(self) -> bool:
        """Valid and every value finite."""
        return self.valid and bool(np.all(np.isfinite(self.actions)))
