"""The plant's floor: MultibodyPlant + SceneGraph alone, replaying a scripted episode's commands through
C++ trajectory sources, beside the full diagram on the same seed, interleaved, each in its own process.

    python benchmarks/bench_plant_floor.py [--seeds 1] [--duration 15] [--repeats 2] [--camera]
                                           [--out benchmarks/results/plant_floor.json]

- full: `lapdrake simulate`'s diagram (scripted surgeon, control stack, loggers, StageMonitor), camera as
  the scenario says unless --camera/--no-camera;
- floor: `add_sim_station(plant_only=True)` — the same plant, appendix, contact model and 2 ms step, the
  same C++ command ramp and jaw sampling, and no Python system at all — driven by the joint and jaw
  commands the full diagram sent (recorded to MCAP once per seed in a first run; first-order hold for the
  joints, zero-order hold for the jaws, as the station's own command path holds them).

Both are timed per 0.1 s chunk of simulated time with the plant's contact count at each chunk's end, so
their timelines lie side by side (`<out>_timeline.png`). The replay is open loop: once tissue is in the
jaws its contact can differ from the closed-loop run, which the contact columns show. Every later speed
target is a ratio to `floor`. The machine's load and steal are beside each row.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_speedup import _cpu_counters, _load, write_result  # noqa: E402

REPO = Path(__file__).resolve().parents[1]

_CHILD = r"""
import json, sys, time
import numpy as np
sys.path.insert(0, sys.argv[5])
from lapdrake.scenario import load_scenario
from lapdrake.episode_runner import run_chunks
from lapdrake.profiling import plant_contacts
from pydrake.systems.analysis import Simulator
kind, seed, duration, camera = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
scenario = load_scenario()
if camera != "scenario":
    scenario = scenario.with_overrides({"station.camera.enabled": camera == "on"})
if kind == "full":
    from lapdrake.builder import build_diagram
    built = build_diagram(scenario, seed=seed)
    diagram, plant = built.diagram, built.station.plant
    setup = None
else:
    from bench_plant_floor import floor_diagram
    diagram, plant, setup = floor_diagram(scenario, seed, sys.argv[6])
simulator = Simulator(diagram)
if setup is not None:
    setup(simulator)
simulator.Initialize()
plant_context = plant.GetMyContextFromRoot(simulator.get_context())
timeline = []
def chunk(t, wall):
    timeline.append((round(t, 4), wall, *plant_contacts(plant, plant_context)))
end = duration if setup is None else min(duration, setup.end_s)
out = run_chunks(simulator, end, chunk_s=0.1, on_chunk=chunk)
print("RESULT " + json.dumps({"sim_s": out.time_s, "advance_wall_s": out.wall_s, "ended_by": out.ended_by,
                              "rtf": out.time_s / out.wall_s, "timeline": timeline}))
"""


def floor_diagram(scenario, seed: int, commands_path: str):
    """(diagram, plant, setup) of the plant alone fed the recorded commands in `commands_path` (npz)."""
    import numpy as np
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from lapdrake import contract
    from lapdrake.stations.rig import resolve_rig
    from lapdrake.stations.sim_station import add_sim_station

    data = np.load(commands_path)
    builder = DiagramBuilder()
    ports, handles = add_sim_station(builder, scenario.station, resolve_rig(scenario.rig), seed, plant_only=True)
    for arm in contract.ARMS:
        t, q, jaw = data[f"{arm}_t"], data[f"{arm}_q"], data[f"{arm}_jaw"]
        joints = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(t, q.T)))
        builder.Connect(joints.get_output_port(), ports[contract.position_command_port(arm)])
        jaws = builder.AddSystem(TrajectorySource(PiecewisePolynomial.ZeroOrderHold(t, jaw[None, :])))
        builder.Connect(jaws.get_output_port(), ports[contract.jaw_command_port(arm)])
    diagram = builder.Build()

    def setup(simulator):  # nothing to do: the station starts at its own q0, as the full diagram does
        pass
    setup.end_s = float(min(data[f"{arm}_t"][-1] for arm in contract.ARMS))
    return diagram, handles.plant, setup


def record_commands(seed: int, duration_s: float, path: Path) -> dict:
    """Runs the full diagram once with a recording and keeps its joint and jaw commands as an npz."""
    import numpy as np

    from bench_realtime import recorded_commands
    from lapdrake import contract
    from lapdrake.scenario import load_scenario

    with tempfile.TemporaryDirectory() as tmp:
        per_arm, _energy = recorded_commands(load_scenario(), seed, duration_s, Path(tmp) / "run.mcap")
    arrays = {}
    for arm in contract.ARMS:
        t, q, jaw = per_arm[arm]
        arrays.update({f"{arm}_t": t, f"{arm}_q": q, f"{arm}_jaw": jaw})
    np.savez(path, **arrays)
    return {arm: int(len(per_arm[arm][0])) for arm in contract.ARMS}


def _child(kind: str, seed: int, duration: float, camera: str, commands: Path) -> dict:
    load0, (total0, steal0) = _load(), _cpu_counters()
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, kind, str(seed), str(duration), camera,
                           str(Path(__file__).resolve().parent), str(commands)],
                          cwd=REPO, capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(REPO)))
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"{kind} seed {seed} failed:\n{proc.stderr[-2000:]}")
    total1, steal1 = _cpu_counters()
    out = json.loads(lines[-1][len("RESULT "):])
    out.update(kind=kind, seed=seed, process_s=time.perf_counter() - t0, load_before=load0, load_after=_load(),
               steal_share=(steal1 - steal0) / max(total1 - total0, 1.0))
    return out


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_rtf, ax_contact) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for row in rows:
        tl = row["timeline"]
        t = [c[0] for c in tl]
        style = "-" if row["kind"] == "full" else "--"
        ax_rtf.plot(t, [0.1 / max(c[1], 1e-9) for c in tl], style, lw=1, label=f"{row['kind']} seed {row['seed']}")
        ax_contact.plot(t, [c[2] for c in tl], style, lw=1)
    ax_rtf.set_ylabel("real-time factor per 0.1 s")
    ax_rtf.legend(fontsize=7)
    ax_contact.set_ylabel("deformable contact polygons")
    ax_contact.set_xlabel("simulated time (s)")
    fig.suptitle("The plant alone (floor, dashed) beside the full diagram (solid), same commands")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1])
    parser.add_argument("--duration", type=float, default=15.0)
    parser.add_argument("--repeats", type=int, default=2)
    camera = parser.add_mutually_exclusive_group()
    camera.add_argument("--camera", dest="camera", action="store_const", const="on", default="scenario")
    camera.add_argument("--no-camera", dest="camera", action="store_const", const="off")
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "plant_floor.json")
    args = parser.parse_args(argv)
    if args.repeats < 1 or not args.duration > 0:
        parser.error("--repeats must be at least 1 and --duration > 0")
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.touch()
    except OSError as e:
        parser.error(f"--out {args.out}: {e.strerror}")
    rows, recorded = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for seed in args.seeds:
            path = Path(tmp) / f"commands_{seed}.npz"
            recorded[seed] = record_commands(seed, args.duration, path)
            for _ in range(args.repeats):  # interleaved: full, floor, full, floor
                for kind in ("full", "floor"):
                    row = _child(kind, seed, args.duration, args.camera, path)
                    print(f"seed {seed} {kind:5s}: rtf {row['rtf']:.3f} ({row['advance_wall_s']:.1f} s wall), "
                          f"load {row['load_before'][0]:.2f}", flush=True)
                    rows.append(row)
    summary = {}
    for seed in args.seeds:
        full = statistics.median(r["advance_wall_s"] for r in rows if r["seed"] == seed and r["kind"] == "full")
        floor = statistics.median(r["advance_wall_s"] for r in rows if r["seed"] == seed and r["kind"] == "floor")
        summary[str(seed)] = {"full_wall_s": full, "floor_wall_s": floor, "full_over_floor": full / floor,
                              "commands_recorded": recorded[seed]}
    result = {"benchmark": "plant_floor", "duration_s": args.duration, "camera": args.camera,
              "cpu_count": os.cpu_count(), "summary": summary, "rows": rows}
    write_result(args.out, result, summary)
    plot(rows, args.out.with_name(args.out.stem + "_timeline.png"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
