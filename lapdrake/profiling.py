"""Where a simulated episode's wall time goes: each Python system's callbacks, and the C++ remainder.

`SystemProfiler` is a context manager. While it is active, every `LeafSystem` built in Python has its
output-port calculations and its event callbacks (discrete, unrestricted and publish; periodic,
per-step, initialization and forced) wrapped by a timer as they are declared, so build the diagram
inside the `with` block. Times are *exclusive*: a calculation that evaluates another Python system's
output (an input port pulling an upstream calc) is charged only for its own work; C++ work it pulls in
(a rendered camera image, the plant's outputs) stays in its own share, since no Python frame separates
the two. What no Python callback covers — the plant's discrete update (SAP contact and FEM), C++
systems, and the simulator's own bookkeeping — is the remainder of the run's wall time.

A profile is a measurement about the run, not state of the diagram: it lives on the profiler object,
never in a system's Context, and changes nothing the simulation computes. Its own cost is two
`perf_counter` calls and a little arithmetic per callback (measured by benchmarks/bench_profiler.py).
"""

from __future__ import annotations

import collections
import functools
import json
import time
from lapdrake.atomic_files import write_text_atomically
from pathlib import Path

from pydrake.systems.framework import LeafSystem

# Declare methods that take callbacks, and which of their arguments are callbacks (position, keyword).
# Allocators (`alloc` of an abstract port) are not timed: they run once per context, not per step.
_CALLBACK_ARGUMENTS = {
    "DeclareVectorOutputPort": ((2,), ("calc",)),
    "DeclareAbstractOutputPort": ((2,), ("calc",)),
    "DeclarePeriodicDiscreteUpdateEvent": ((2,), ("update",)),
    "DeclarePeriodicUnrestrictedUpdateEvent": ((2,), ("update",)),
    "DeclarePeriodicPublishEvent": ((2,), ("publish",)),
    "DeclarePerStepDiscreteUpdateEvent": ((0,), ("update",)),
    "DeclarePerStepUnrestrictedUpdateEvent": ((0,), ("update",)),
    "DeclarePerStepPublishEvent": ((0,), ("publish",)),
    "DeclareInitializationDiscreteUpdateEvent": ((0,), ("update",)),
    "DeclareInitializationUnrestrictedUpdateEvent": ((0,), ("update",)),
    "DeclareInitializationPublishEvent": ((0,), ("publish",)),
    "DeclareForcedDiscreteUpdateEvent": ((0,), ("update",)),
    "DeclareForcedUnrestrictedUpdateEvent": ((0,), ("update",)),
    "DeclareForcedPublishEvent": ((0,), ("publish",)),
}
_KIND = {"OutputPort": "calc", "Update": "update", "Publish": "publish"}


def _kind(method: str) -> str:
    return next(kind for key, kind in _KIND.items() if key in method)


class SystemProfiler:
    """Exclusive wall time and call counts per (system name, callback kind); see the module docstring."""

    def __init__(self):
        self.seconds = collections.defaultdict(float)
        self.calls = collections.defaultdict(int)
        self._children = []   # per active callback: time spent in nested timed callbacks
        self._originals = {}
        self.wall_s = 0.0
        self._wall0 = None

    # --- wrapping -------------------------------------------------------------------------------

    def _timed(self, system, kind: str, callback):
        seconds, calls, children = self.seconds, self.calls, self._children

        @functools.wraps(callback)
        def timed(*args, **kwargs):
            children.append(0.0)
            t0 = time.perf_counter()
            try:
                return callback(*args, **kwargs)
            finally:
                elapsed = time.perf_counter() - t0
                nested = children.pop()
                # The path below the root diagram, e.g. "sim_station::left_logger_model".
                key = ("::".join(system.GetSystemPathname().split("::")[2:]) or system.get_name(), kind)
                seconds[key] += elapsed - nested
                calls[key] += 1
                if children:
                    children[-1] += elapsed

        return timed

    def _patched(self, method: str, original):
        positions, keywords = _CALLBACK_ARGUMENTS[method]
        kind, profiler = _kind(method), self

        def declare(system, *args, **kwargs):
            args = list(args)
            for i in positions:
                if i < len(args) and callable(args[i]):
                    args[i] = profiler._timed(system, kind, args[i])
            for k in keywords:
                if callable(kwargs.get(k)):
                    kwargs[k] = profiler._timed(system, kind, kwargs[k])
            return original(system, *args, **kwargs)

        return declare

    def __enter__(self) -> "SystemProfiler":
        for method in _CALLBACK_ARGUMENTS:
            original = getattr(LeafSystem, method)
            self._originals[method] = original
            setattr(LeafSystem, method, self._patched(method, original))
        self._wall0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        for method, original in self._originals.items():
            setattr(LeafSystem, method, original)
        self._originals.clear()
        self.wall_s += time.perf_counter() - self._wall0
        return False

    # --- reporting ------------------------------------------------------------------------------

    @classmethod
    def merged(cls, reports) -> "SystemProfiler":
        """One profile of several runs' `report()`s (e.g. episodes that ran as separate tasks): seconds
        and calls summed per system and kind, wall times summed."""
        total = cls()
        for r in reports:
            total.wall_s += r["wall_s"]
            for row in r["systems"]:
                total.seconds[(row["system"], row["kind"])] += row["seconds"]
                total.calls[(row["system"], row["kind"])] += row["calls"]
        return total

    def report(self, wall_s: float | None = None) -> dict:
        """Shares of `wall_s` (default: the time inside the `with` block): one row per system and kind,
        largest first, and the remainder outside every Python callback."""
        wall = self.wall_s if wall_s is None else float(wall_s)
        rows = sorted(({"system": name, "kind": kind, "seconds": s, "calls": self.calls[(name, kind)],
                        "share": s / wall if wall > 0 else float("nan")}
                       for (name, kind), s in self.seconds.items()), key=lambda r: -r["seconds"])
        python = sum(r["seconds"] for r in rows)
        return {"wall_s": wall, "python_systems_s": python,
                "python_share": python / wall if wall > 0 else float("nan"),
                "remainder_s": wall - python,
                "remainder_share": (wall - python) / wall if wall > 0 else float("nan"),
                "remainder_is": "plant discrete update (SAP, FEM), C++ systems and the simulator",
                "systems": rows}

    def table(self, wall_s: float | None = None, top: int = 20) -> str:
        r = self.report(wall_s)
        lines = [f"{'system':34s} {'kind':8s} {'calls':>8s} {'wall s':>8s} {'share':>7s}"]
        for row in r["systems"][:top]:
            lines.append(f"{row['system'][-34:]:34s} {row['kind']:8s} {row['calls']:8d} {row['seconds']:8.2f} "
                         f"{100 * row['share']:6.1f}%")
        if len(r["systems"]) > top:
            rest = sum(row["seconds"] for row in r["systems"][top:])
            lines.append(f"{'(' + str(len(r['systems']) - top) + ' more)':34s} {'':8s} {'':8s} {rest:8.2f} "
                         f"{100 * rest / r['wall_s']:6.1f}%")
        lines.append(f"{'Python systems, all':43s} {r['python_systems_s']:17.2f} {100 * r['python_share']:6.1f}%")
        lines.append(f"{'remainder (' + r['remainder_is'] + ')':43s}\n{'':43s} {r['remainder_s']:17.2f} "
                     f"{100 * r['remainder_share']:6.1f}%")
        lines.append(f"{'wall':43s} {r['wall_s']:17.2f}")
        return "\n".join(lines)

    def write_json(self, path, wall_s: float | None = None) -> None:
        write_text_atomically(path, json.dumps(self.report(wall_s), indent=1) + "\n")


def run_profiled(run, wall_s_of, profile: bool = True):
    """(run()'s result, its profile report or None): with `profile`, `run` builds and simulates inside a
    SystemProfiler and the report gives shares of `wall_s_of(result)` (the run's simulation wall time);
    one task of `evaluate --profile` or `demos --profile`."""
    if not profile:
        return run(), None
    with SystemProfiler() as profiler:
        result = run()
    return result, profiler.report(wall_s=wall_s_of(result))
