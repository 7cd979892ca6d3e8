"""`lapdrake hardware`: refuses real robots without both switches; runs against simulated drivers."""

import json

from lapdrake.cli import main


def test_the_hardware_app_refuses_real_robots_without_the_explicit_flag(capsys):
    assert main(["hardware", "--duration", "0.5"]) == 2
    assert "refusing to command real robots" in capsys.readouterr().err


def test_the_hardware_app_runs_against_simulated_drivers(tmp_path, capsys):
    summary = tmp_path / "hw.json"
    assert main(["hardware", "--simulated-driver", "--auto-operator", "--duration", "1.0",
                 "--summary", str(summary)]) == 0
    out = capsys.readouterr().out
    assert "hand-over check:" in out and "[FAIL]" not in out and "hold=" in out
    s = json.loads(summary.read_text())
    assert all(c["passed"] for c in s["handover"])
    assert s["gate"]["published"] > 0 and s["drivers"]["left"]["accepted"] > 0
    assert s["drivers"]["left"]["expired"] <= 0.05 * s["drivers"]["left"]["accepted"]
    assert s["governor"]["left"]["mode"] == "OK" and s["interlock"]["granted_with_jaw_open_s"] == 0.0


def test_a_dry_run_measures_the_latency_budget_and_commands_nothing(tmp_path, capsys):
    summary = tmp_path / "dry.json"
    assert main(["hardware", "--simulated-driver", "--dry-run", "--summary", str(summary)]) == 0
    out = capsys.readouterr().out
    assert "latency budget" in out and "j0" in out
    s = json.loads(summary.read_text())
    assert s["drivers"]["left"]["accepted"] == 0 and s["drivers"]["right"]["accepted"] == 0
    j0 = s["latency_budget"]["j0"]
    assert set(j0) == {"tip", "roll", "jaw", "energy"} and all(v["j0"] >= 1 for v in j0.values())


def test_a_hardware_recording_carries_the_phase_labels_the_surgeon_pressed(tmp_path):
    from lapdrake.corpus.mcap_episode import read_mcap_episode
    from lapdrake.hardware.operator_input import ScriptedKeys
    from lapdrake.hardware_run import keypress_phase_boundaries, run_hardware
    from lapdrake.resources import diagram_file
    from lapdrake.scenario import load_scenario

    presses = [(0.0, "a")] + ScriptedKeys.held(" ", 0.0, 5.0) + [(0.3, "n"), (0.5, "n"), (0.7, "n"), (0.8, "n")]
    path = tmp_path / "session.mcap"
    summary = run_hardware(load_scenario(diagram_file("hardware.yaml")), simulated_driver=True, duration_s=1.0,
                           record_path=str(path), operator=ScriptedKeys(presses), out=None)
    episode = read_mcap_episode(path)
    # Phase 0 from the start, each `n` the next phase's start (a fourth press stays in the last phase),
    # the last phase to the end of the session: a complete labelling, replayable like a labelled episode.
    assert list(episode.phase_boundaries_s) == [0.0, 0.3, 0.5, 0.7, summary["ran_s"]]
    assert not episode.issues
    assert keypress_phase_boundaries([(0.4, "n")], 2.0) == [0.0, 0.4]  # incomplete: recorded as pressed


def _endoscope_file(path, seconds: float = 4.0, fps: int = 30):
    import cv2
    import numpy as np
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (320, 192))
    for i in range(int(seconds * fps)):
        writer.write(np.full((192, 320, 3), 40 + i % 100, np.uint8))
    writer.release()
    return path


def test_a_policy_run_reports_its_inference_time_on_this_machine(tiny_checkpoint, tmp_path):
    from lapdrake.resources import diagram_file
    video = _endoscope_file(tmp_path / "endoscope.mp4")
    scenario = tmp_path / "hardware.yaml"
    text = diagram_file("hardware.yaml").read_text()
    assert 'capture_device: ""' in text
    scenario.write_text(text.replace('capture_device: ""', f'capture_device: "{video}"'))
    summary = tmp_path / "hw.json"
    assert main(["hardware", "--scenario", str(scenario), "--simulated-driver", "--auto-operator", "--policy",
                 str(tiny_checkpoint), "--duration", "2.0", "--summary", str(summary)]) == 0
    policy = json.loads(summary.read_text())["policy"]
    # Asynchronous inference: each chunk the arms were given counted once, with its host seconds.
    assert policy["chunks_adopted"] >= 1 and policy["last_error"] == ""
    times = policy["inference_wall_s"]
    assert 0.0 < times["median"] <= times["p95"] <= times["max"] < 2.0


def test_a_policy_without_an_endoscope_is_refused_in_one_line(tiny_checkpoint, capsys):
    assert main(["hardware", "--simulated-driver", "--auto-operator", "--policy", str(tiny_checkpoint),
                 "--duration", "0.5"]) == 2
    err = capsys.readouterr().err
    assert "station.capture_device" in err and "Traceback" not in err
