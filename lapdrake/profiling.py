"""Where a simulated episode's wall time goes: each Python system's callbacks, and the C++ remainder.

`SystemProfiler` is a context manager. While it is active, every `LeafSystem` built in Python has its
output-port calculations and its event callbacks (discrete, unrestricted and publish; periodic,
per-step, initialization and forced) wrapped by a timer as they are declared, so build the diagram
inside the `with` block. Times are *exclusive*: a calculation that evaluates another Python system's
output (an input port pulling an upstream calc) is charged only for its own work; C++ work it pulls in
(a rendered camera image, the plant's outputs) stays in its own share, since no Python frame separates
the two. What no Python callback covers — the plant's discrete update (SAP contact and FEM), C++
systems, and the simulator's own bookkeeping — is the remainder of the run's wall time.

The profile also keeps a *wall-time timeline* of each episode simulated while it is active
(lapdrake.simulation asks `SystemProfiler.active()`): per 0.1 s of simulated time, the wall seconds it
took and the plant's contact count at its end (deformable contact polygons, and rigid point or
hydroelastic pairs). A slow episode then shows *when* it is slow: in this scene, while the jaws hold
tissue, when SAP solves the appendix's contact (`plot_wall_timeline`).

A profile is a measurement about the run, not state of the diagram: it lives on the profiler object,
never in a system's Context, and changes nothing the simulation computes. Its own cost is two
`perf_counter` calls and a little arithmetic per callback (measured by benchmarks/bench_profiler.py),
and one contact-results read per 0.1 s chunk.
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
        self.timeline = []    # {seed, t_s, wall_s, deformable_polygons, rigid_contacts} per 0.1 s chunk

    _active: list = []        # the profilers inside their `with` blocks, innermost last

    @classmethod
    def active(cls) -> "SystemProfiler | None":
        """The innermost profiler whose `with` block is running, or None."""
        return cls._active[-1] if cls._active else None

    def record_chunk(self, seed: int, t_s: float, wall_s: float, contacts: tuple[int, int]) -> None:
        """One chunk of an episode's timeline: simulated time at its end, its wall seconds, and the
        plant's (deformable contact polygons, rigid contact pairs) at its end."""
        self.timeline.append({"seed": int(seed), "t_s": float(t_s), "wall_s": float(wall_s),
                              "deformable_polygons": int(contacts[0]), "rigid_contacts": int(contacts[1])})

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
        SystemProfiler._active.append(self)
        return self

    def __exit__(self, *exc):
        for method, original in self._originals.items():
            setattr(LeafSystem, method, original)
        self._originals.clear()
        SystemProfiler._active.remove(self)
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
            total.timeline += r.get("timeline", [])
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
                "systems": rows, "timeline": list(self.timeline)}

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

    def write_json(self, path, wall_s: float | None = None, episodes: list[dict] | None = None) -> Path | None:
        """Writes the report as JSON and, when it has a timeline, its plot beside it
        (`<stem>_timeline.png`, plot_wall_timeline; `episodes` mark their stages on it); the plot's path
        or None."""
        report = self.report(wall_s)
        write_text_atomically(path, json.dumps(report, indent=1) + "\n")
        if not report["timeline"]:
            return None
        return plot_wall_timeline(report, Path(path).with_name(Path(path).stem + "_timeline.png"), episodes)


def plant_contacts(plant, plant_context) -> tuple[int, int]:
    """(deformable contact polygons, rigid point-pair and hydroelastic contacts) in the plant's contact
    results now (the last step's, from its sampled output port)."""
    results = plant.get_contact_results_output_port().Eval(plant_context)
    polygons = sum(results.deformable_contact_info(i).contact_mesh().num_faces()
                   for i in range(results.num_deformable_contacts()))
    return polygons, results.num_point_pair_contacts() + results.num_hydroelastic_contacts()


def plot_wall_timeline(report: dict, path, episodes: list[dict] | None = None) -> Path:
    """Writes a PNG of a profile's timeline: the real-time factor of each 0.1 s chunk over simulated
    time (one line per seed), the deformable contact polygons below it, and, given the episodes'
    summaries, each stage's first time as a marker on its seed's line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from lapdrake.atomic_files import replacing
    from lapdrake.systems.sim.stage_monitor import STAGE_MARKERS as markers

    path = Path(path)
    seeds = sorted({row["seed"] for row in report["timeline"]})
    stage_times = {e["seed"]: e["stage_times_s"] for e in episodes or ()}
    fig, (ax, ax_c) = plt.subplots(2, 1, figsize=(8, 4.8), sharex=True, gridspec_kw={"height_ratios": [3, 2]})
    for k, seed in enumerate(seeds):
        rows = [r for r in report["timeline"] if r["seed"] == seed]
        t = [r["t_s"] for r in rows]
        starts = [0.0] + t[:-1]
        rtf = [(b - a) / r["wall_s"] if r["wall_s"] > 0 else float("nan") for a, b, r in zip(starts, t, rows)]
        color = f"C{k % 10}"
        ax.step(t, rtf, where="pre", color=color, lw=1, label=f"seed {seed}" if len(seeds) <= 8 else None)
        ax_c.step(t, [r["deformable_polygons"] for r in rows], where="pre", color=color, lw=1)
        for stage, ts in (stage_times.get(seed) or {}).items():
            if ts is not None and stage in markers:
                y = next((v for tt, v in zip(t, rtf) if tt >= ts), rtf[-1] if rtf else 0.0)
                ax.scatter([ts], [y], marker=markers[stage], color=color, s=28, zorder=3,
                           label=stage.replace("_", " ") if k == 0 else None)
    ax.axhline(1.0, color="0.6", lw=0.8, ls="--")
    ax.set_ylabel("real-time factor per 0.1 s")
    ax.set_ylim(bottom=0)
    ax.set_title(f"where the wall time goes over the episode: {report['wall_s']:.1f} s wall, "
                 f"Python systems {100 * report['python_share']:.0f} %", fontsize=9)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, ncol=4, loc="upper right", frameon=False)
    ax_c.set_ylabel("deformable contact\npolygons", fontsize=8)
    ax_c.set_xlabel("simulated time (s)")
    fig.tight_layout()
    with replacing(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path


def run_profiled(run, wall_s_of, profile: bool = True):
    """(run()'s result, its profile report or None): with `profile`, `run` builds and simulates inside a
    SystemProfiler and the report gives shares of `wall_s_of(result)` (the run's simulation wall time);
    one task of `evaluate --profile` or `demos --profile`."""
    if not profile:
        return run(), None
    with SystemProfiler() as profiler:
        result = run()
    return result, profiler.report(wall_s=wall_s_of(result))
