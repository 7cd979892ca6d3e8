"""A lost rig ends the run: the arms hold, energy is disarmed, one line says what was lost and when,
the summary is written and `lapdrake hardware` exits non-zero, within station.rig_lost_after_s of the
loss (issue 24, item 5). In one process against simulated drivers; the two-process kill -9 of the
sim-driver is tests/test_hardware_two_processes.py's (slow)."""

import json

import pytest

from lapdrake.hardware.operator_input import ScriptedKeys
from lapdrake.hardware_run import RIG_LOST_EXIT_STATUS, run_hardware
from lapdrake.resources import diagram_file
from lapdrake.scenario import ScenarioError, load_scenario, validate_scenario


def _operator():
    return ScriptedKeys([(0.0, "a")] + ScriptedKeys.held(" ", 0.0, 60.0))


def test_a_driver_gone_silent_mid_run_ends_the_run_held_and_disarmed_within_its_bound():
    scenario = load_scenario(diagram_file("hardware.yaml"))
    bound = scenario.station.rig_lost_after_s
    silent_from = 1.5  # the left driver stops publishing for good (diagram time)
    summary = run_hardware(scenario, simulated_driver=True, duration_s=30.0, operator=_operator(), out=None,
                           driver_faults={"left": [(silent_from, 1e9, "silent")]})
    lost = summary["rig_lost"]
    assert "left arm's status on PANDA_STATUS_LEFT" in lost["line"] and "rig lost at t=" in lost["line"]
    assert "\n" not in lost["line"]
    # Ended within the bound (plus one 0.1 s loop step and a status period), not after 30 s.
    assert bound < lost["at_s"] - lost["last_heard_s"] <= bound + 0.1 + 0.02, lost
    assert summary["ran_s"] < silent_from + bound + 1.0, summary["ran_s"]
    assert lost["held"] and lost["hold_reason"] == "LEFT_STATUS_UNHEALTHY", lost
    # It held at the staleness bound, long before the run ended.
    held_after = lost["held_since_s"] - lost["last_heard_s"]
    assert held_after <= scenario.station.status_stale_after_s + 2 * scenario.station.status_period_s, lost
    assert summary["governor"]["left"]["mode"] == "HOLD"
    assert summary["gate"]["hold_reason"] == "LEFT_STATUS_UNHEALTHY"


def test_the_hardware_app_says_one_line_writes_its_summary_and_exits_non_zero(tmp_path, capsys, monkeypatch):
    import lapdrake.hardware_run
    from lapdrake.cli import main

    # The app's own run, with the right driver going silent at t = 1 s (the fault a test can inject).
    real = lapdrake.hardware_run.run_hardware
    monkeypatch.setattr(lapdrake.hardware_run, "run_hardware", lambda *a, **k: real(
        *a, **dict(k, driver_faults={"right": [(1.0, 1e9, "silent")]})))
    summary = tmp_path / "hw.json"
    status = main(["hardware", "--simulated-driver", "--auto-operator", "--duration", "30",
                   "--summary", str(summary)])
    err = capsys.readouterr().err
    assert status == RIG_LOST_EXIT_STATUS != 0
    lines = [line for line in err.splitlines() if "rig lost" in line]
    assert len(lines) == 1 and "right arm's status" in lines[0] and str(summary) in lines[0], err
    s = json.loads(summary.read_text())
    assert s["rig_lost"]["held"] and s["ran_s"] < 1.0 + s["rig_lost"]["silent_s"] + 1.0


@pytest.mark.parametrize("value", [0.01, 0.05, 11.0])
def test_a_rig_lost_bound_at_or_below_the_staleness_bound_is_refused(value):
    scenario = load_scenario(diagram_file("hardware.yaml"))
    scenario.station.rig_lost_after_s = value
    with pytest.raises(ScenarioError, match="station.rig_lost_after_s"):
        validate_scenario(scenario)
