"""Where the plant's own time goes: the SimStation alone (arms holding still, no control stack), with
parts of the scene taken away, interleaved, with the machine's load beside each row.

    python benchmarks/bench_plant_parts.py [--duration 1.0] [--repeats 3] [--out benchmarks/results/plant_parts.json]

Variants (each the default scenario, diagrams/sim.yaml, 2 ms SAP plant, otherwise):
- camera on: the endoscope rendering at 30 Hz;
- camera off;
- camera off, the appendix not touching the tissue bed (the bed's collision geometry left out);
- camera off, no deformable appendix at all.
The real-time factor of each is simulated / wall seconds of `Simulator.AdvanceTo`; medians over repeats.
Issue 10's question: what a 4× faster full episode would have to take away.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_realtime import bare_plant_rtf  # noqa: E402
from bench_speedup import _cpu_counters, _load, write_result  # noqa: E402

import lapdrake.stations.sim_station as sim_station  # noqa: E402
from lapdrake.builder import build_diagram  # noqa: E402
from lapdrake.scenario import DEFAULT_SCENARIO, load_scenario  # noqa: E402


def _scene_without_bed_collision(plant, trocars, _add_scene=sim_station._add_scene):
    """The scene with its visual geometry only: the appendix then rests on nothing but its fixed base."""
    register = plant.RegisterCollisionGeometry
    plant.RegisterCollisionGeometry = lambda *args, **kwargs: None
    try:
        _add_scene(plant, trocars)
    finally:
        plant.RegisterCollisionGeometry = register


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=1.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "plant_parts.json")
    args = parser.parse_args(argv)
    if args.repeats < 1 or not args.duration > 0:
        parser.error("--repeats must be at least 1 and --duration > 0")
    try:  # before minutes of simulation, not after
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.touch()
    except OSError as e:
        parser.error(f"--out {args.out}: {e.strerror}")
    base = load_scenario(DEFAULT_SCENARIO)
    q0 = build_diagram(base, seed=0).q0
    off = copy.deepcopy(base)
    off.station.camera.enabled = False
    no_appendix = copy.deepcopy(off)
    no_appendix.station.appendix.enabled = False
    variants = [("camera on", base, None), ("camera off", off, None),
                ("camera off, appendix not on the bed", off, _scene_without_bed_collision),
                ("camera off, no appendix", no_appendix, None)]
    rows = []
    for repeat in range(args.repeats):
        for name, scenario, scene in variants:
            original = sim_station._add_scene
            if scene is not None:
                sim_station._add_scene = scene
            load0, (total0, steal0) = _load(), _cpu_counters()
            try:
                rtf = bare_plant_rtf(scenario, 0, args.duration, q0)
            finally:
                sim_station._add_scene = original
            total1, steal1 = _cpu_counters()
            rows.append({"variant": name, "repeat": repeat, "rtf": rtf, "load_before": load0,
                         "load_after": _load(), "steal_share": (steal1 - steal0) / max(total1 - total0, 1.0)})
            print(f"{repeat} {name:38s} rtf {rtf:.3f}  load {load0[0]:.2f}", flush=True)
    medians = {name: statistics.median(r["rtf"] for r in rows if r["variant"] == name) for name, _, _ in variants}
    result = {"duration_s": args.duration, "repeats": args.repeats, "median_rtf": medians, "rows": rows}
    write_result(args.out, result, medians)
    return 0


if __name__ == "__main__":
    sys.exit(main())
