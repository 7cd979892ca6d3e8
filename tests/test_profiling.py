"""SystemProfiler: exclusive time per Python system callback, the rest attributed to C++."""

import time

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from lapdrake.profiling import SystemProfiler


class Slow(LeafSystem):
    """An output that sleeps `calc_s` and a 10 Hz update that sleeps `update_s`."""

    def __init__(self, calc_s, update_s, upstream=False):
        LeafSystem.__init__(self)
        self.calc_s, self.update_s = calc_s, update_s
        self.u = self.DeclareVectorInputPort("u", 1) if upstream else None
        self.DeclareVectorOutputPort("y", 1, self._calc)
        state = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(0.1, 0.0, self._update)
        self.state = state

    def _calc(self, context, output):
        if self.u is not None:
            self.u.Eval(context)   # pulls the upstream calc: not charged to this system
        time.sleep(self.calc_s)
        output.SetFromVector([0.0])

    def _update(self, context, state):
        time.sleep(self.update_s)
        y = self.GetOutputPort("y").Eval(context)
        state.get_mutable_vector().SetFromVector(np.asarray(y))


def test_times_are_exclusive_and_attributed_per_system_and_kind():
    with SystemProfiler() as profiler:
        builder = DiagramBuilder()
        a = builder.AddNamedSystem("upstream", Slow(0.010, 0.0))
        b = builder.AddNamedSystem("downstream", Slow(0.001, 0.002, upstream=True))
        builder.Connect(a.get_output_port(), b.GetInputPort("u"))
        simulator = Simulator(builder.Build())
        simulator.AdvanceTo(1.0)
    r = {(row["system"], row["kind"]): row for row in profiler.report()["systems"]}
    down_calc, up_calc = r[("downstream", "calc")], r[("upstream", "calc")]
    assert r[("downstream", "update")]["calls"] == 10   # 10 Hz over [0, 1): t = 0, 0.1, …, 0.9
    assert down_calc["calls"] == up_calc["calls"]         # each downstream calc pulled the upstream one
    # Sleeps only ever overrun, so they bound each share from below; and downstream's calc, which pulls
    # upstream's 10 ms inside its own 1 ms, is charged less than upstream (inclusive timing would not be).
    assert up_calc["seconds"] >= 0.010 * up_calc["calls"] and down_calc["seconds"] >= 0.001 * down_calc["calls"]
    assert down_calc["seconds"] < up_calc["seconds"]
    assert r[("downstream", "update")]["seconds"] >= 0.002 * 10
    report = profiler.report()
    assert abs(report["python_systems_s"] + report["remainder_s"] - report["wall_s"]) < 1e-9
    assert "downstream" in profiler.table()


def test_systems_built_outside_the_profiler_are_untouched():
    from pydrake.systems.framework import LeafSystem as L
    before = {name: getattr(L, name) for name in ("DeclareVectorOutputPort", "DeclarePeriodicDiscreteUpdateEvent")}
    with SystemProfiler():
        assert L.DeclareVectorOutputPort is not before["DeclareVectorOutputPort"]
    assert all(getattr(L, name) is method for name, method in before.items())
    Simulator(Slow(0.0, 0.0)).AdvanceTo(0.2)


def test_simulate_profile_prints_and_writes_the_shares(tmp_path, capsys):
    import json

    from lapdrake.cli import main
    assert main(["simulate", "--duration", "0.2", "--profile-json", str(tmp_path / "p.json")]) == 0
    printed = capsys.readouterr().out
    assert "remainder (plant discrete update" in printed
    report = json.loads((tmp_path / "p.json").read_text())
    names = {row["system"] for row in report["systems"]}
    assert any(name.endswith("rcm_ik") for name in names) and any("logger" in name for name in names)
    assert 0 < report["python_share"] < 1 and report["wall_s"] > 0
    # The wall-time timeline: one row per 0.1 s chunk of simulation (the profile's wall includes the build).
    timeline = report["timeline"]
    assert [row["t_s"] for row in timeline] == pytest.approx([0.1, 0.2])
    assert 0 < sum(row["wall_s"] for row in timeline) < report["wall_s"]
    # The appendix rests on the tissue bed from the first step: deformable contact from the start.
    assert all(row["deformable_polygons"] > 0 and row["rigid_contacts"] == 0 for row in timeline)
    assert (tmp_path / "p_timeline.png").stat().st_size > 1000 and "wall-time timeline" in printed


def test_evaluate_and_demos_profile_their_episodes_and_merge_them(tmp_path, capsys):
    import json

    import pytest

    from lapdrake.cli import main
    assert main(["evaluate", "--episodes", "2", "--duration", "0.2", "--no-progress", "--profile",
                 "--out", str(tmp_path / "eval")]) == 0
    printed = capsys.readouterr().out
    assert "profile of the 2 episode(s) run" in printed and "remainder (plant discrete update" in printed
    merged = json.loads((tmp_path / "eval" / "profile.json").read_text())
    episodes = [json.loads(p.read_text())["task"]["profile"]
                for p in sorted((tmp_path / "eval" / "episodes").glob("*.json"))]
    assert len(episodes) == 2
    # The merged profile is the sum of the episodes' own: calls and wall add up.
    assert merged["wall_s"] == pytest.approx(sum(e["wall_s"] for e in episodes))
    calls = lambda report, name: sum(r["calls"] for r in report["systems"] if r["system"] == name)
    assert calls(merged, "stage_monitor") == sum(calls(e, "stage_monitor") for e in episodes) > 0
    assert sorted({row["seed"] for row in merged["timeline"]}) == [0, 1] and len(merged["timeline"]) == 4
    assert (tmp_path / "eval" / "profile_timeline.png").exists()

    assert main(["demos", "--episodes", "1", "--duration", "0.3", "--layout", "invivo", "--no-progress",
                 "--out", str(tmp_path / "demos"), "--profile-json", str(tmp_path / "demos.json")]) == 0
    assert "profile of the 1 demonstration(s) simulated" in capsys.readouterr().out
    report = json.loads((tmp_path / "demos.json").read_text())
    assert any("logger" in row["system"] for row in report["systems"]) and 0 < report["python_share"] < 1
