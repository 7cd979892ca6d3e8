"""One way to run a built diagram forward: chunked `AdvanceTo` with progress, a wall-time limit, Ctrl-C
and Drake's own errors turned into how the run ended.

Every application that advances a diagram (simulate, demos, replay, identify, the sim-driver, the
hardware run) goes through `run_chunks`, so each of them reports the same way how a run ended:
`"duration"` (it reached its end time), `"stopped"` (its `on_chunk` said so, e.g. a trocar violation or
a lost rig), `"wall time limit"`, `"interrupted"` (SIGINT) or `"simulator error: …"` (Drake stopped the
plant, e.g. an inverted FEM element). The chunks change nothing in the simulation: events at a chunk
boundary run at the next step either way; they only decide how often the caller is told.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Callable

import numpy as np

# `ended_by` of an episode that Drake stopped with an error (e.g. an inverted appendix FEM element: "A mesh
# field element was degenerate"): the episode is scored as far as it got, and a study keeps its row.
SIMULATOR_ERROR = "simulator error"
DURATION = "duration"
STOPPED = "stopped"
WALL_LIMIT = "wall time limit"
INTERRUPTED = "interrupted"


def simulator_error(error: RuntimeError) -> str:
    """The `ended_by` of an episode stopped by `error`: its kind and the error's first line."""
    lines = str(error).strip().splitlines()
    return f"{SIMULATOR_ERROR}: {lines[0] if lines else type(error).__name__}"


@dataclasses.dataclass
class RunOutcome:
    ended_by: str       # one of the module's endings, or "simulator error: …", or a termination's message
    time_s: float       # the diagram's time when the run ended
    wall_s: float       # wall seconds spent advancing (excluding what the caller did before)
    interrupted: bool = False  # the run ended on Ctrl-C: the caller exits 130 after writing what it has


def chunk_ends(start_s: float, end_s: float, chunk_s: float) -> np.ndarray:
    """The chunk end times after `start_s` up to and including `end_s`."""
    n = int(np.ceil((end_s - start_s) / chunk_s - 1e-9))
    ends = start_s + chunk_s * np.arange(1, n + 1)
    return np.append(ends[ends < end_s - 1e-9], end_s)


def run_chunks(simulator, end_s: float, *, chunk_s: float | None = None,
               on_chunk: Callable[[float, float], bool | str | None] | None = None,
               advance: Callable[[float], object] | None = None, wall_limit_s: float | None = None,
               catch_interrupt: bool = True, catch_simulator_errors: bool = True) -> RunOutcome:
    """Advances `simulator` to `end_s` in chunks of `chunk_s` (None: in one call).

    `on_chunk(t, wall_s)` hears each chunk's end time and its wall seconds; returning True stops the run
    (`ended_by = "stopped"`), returning a string stops it with that ending (e.g. "trocar violation"); its
    own exceptions propagate (only `advance` is Drake's). `advance(t)` replaces `simulator.AdvanceTo` (the hardware diagram's
    clock-paced advance). A Simulator termination (the StageMonitor's trocar violation) ends the run with
    its own message. Drake's RuntimeErrors end it as "simulator error: …" (unless
    `catch_simulator_errors` is False: the hardware diagram, where no plant can stop, lets them
    propagate); a Python system's own exceptions keep their types and propagate.
    """
    context = simulator.get_context()
    advance = advance or simulator.AdvanceTo
    start_s = context.get_time()
    ends = chunk_ends(start_s, end_s, chunk_s) if chunk_s else np.array([end_s])
    wall_start = time.perf_counter()
    ended_by = DURATION
    interrupted = False
    try:
        for t_end in ends:
            wall0 = time.perf_counter()
            try:
                status = advance(float(t_end))
            except RuntimeError as e:  # Drake stopped the plant; a Python system's own types pass through
                if not catch_simulator_errors:
                    raise
                ended_by = simulator_error(e)
                break
            stop = on_chunk(context.get_time(), time.perf_counter() - wall0) if on_chunk is not None else None
            if stop:
                ended_by = stop if isinstance(stop, str) else STOPPED
                break
            if status is not None and hasattr(status, "reason") and (
                    status.reason() != status.reason().kReachedBoundaryTime):
                ended_by = status.message()
                break
            if wall_limit_s is not None and time.perf_counter() - wall_start > wall_limit_s:
                ended_by = WALL_LIMIT
                break
    except KeyboardInterrupt:
        if not catch_interrupt:
            raise
        ended_by, interrupted = INTERRUPTED, True
    return RunOutcome(ended_by, context.get_time(), time.perf_counter() - wall_start, interrupted)
