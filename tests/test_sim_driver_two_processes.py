"""The whole wire: `lapdrake hardware --driver scripted` (the full hardware diagram, the scripted surgeon
driving it) against `lapdrake sim-driver` in a second process, both on the shipped
diagrams/hardware_sim_driver.yaml, over LCM's UDP multicast inside a private network namespace
(`unshare -n`, loopback up, a multicast route on it; never on a real network), with the endoscope
stream on (the sim-driver's loopback MJPEG stream through the station's OpenCV capture). The
sim-driver's StageMonitor scores it: grasp and lift, no trocar violation. And the rig killed (`kill -9`)
mid-run: the hardware side holds, disarms, says so in one line and exits 3 with its summary. Slow: ~2 min
each (the simulated rig runs at a real-time factor of 0.05–0.27 here; the hardware diagram follows its
clock)."""

import json
import os
import shutil
import subprocess
import sys
import time

import pytest

from lapdrake.hardware.lcm_url import in_private_network
from lapdrake.hardware_run import RIG_LOST_EXIT_STATUS
from lapdrake.resources import diagram_file

SCENARIO = diagram_file("hardware_sim_driver.yaml")


def two_processes(tmp_path, hardware_duration_s: float = 9.0, kill_after_s: float | None = None,
                  stream: bool = True, timeout_s: float = 900.0):
    """Runs `lapdrake sim-driver` and then `lapdrake hardware --driver scripted` on the shipped scenario in
    one private network namespace. The sim-driver serves first; the hardware runs `hardware_duration_s` of
    the sim-driver's time after its hand-over check; then the sim-driver is stopped (SIGTERM) and writes
    its summary — or, with `kill_after_s`, killed with SIGKILL that long (host time) after the hand-over.
    Returns (completed process, hardware summary or None, sim-driver summary or None, logs, hardware's
    exit status, host seconds from the kill to the hardware's exit or None)."""
    assert shutil.which("unshare") and shutil.which("ip"), "the two-process test needs unshare and ip"
    lapdrake = f"{sys.executable} -m lapdrake.cli"
    s_log, h_log = tmp_path / "sim_driver.log", tmp_path / "hardware.log"
    s_json, h_json = tmp_path / "sim_driver.json", tmp_path / "hardware.json"
    kill_stamp = tmp_path / "killed_at"
    hardware = (f"{lapdrake} hardware --scenario {SCENARIO} --driver scripted --seed 0 --auto-operator "
                f"--duration {hardware_duration_s} --summary {h_json} > {h_log} 2>&1")
    if kill_after_s is None:
        run = f"{hardware}; H=$?; kill -TERM $S; wait $S"
    else:
        run = (f"({hardware}; echo $? > {tmp_path / 'h_status'}; date +%s.%N > {tmp_path / 'h_exit'}) & H=$!; "
               f"until grep -q 'hand-over' {h_log} 2>/dev/null; do sleep 0.2; done; sleep {kill_after_s}; "
               f"date +%s.%N > {kill_stamp}; kill -KILL $S; wait $H; H=$(cat {tmp_path / 'h_status'})")
    script = (f"(ulimit -c unlimited; cd {tmp_path}; "
              f"{lapdrake} sim-driver --hardware-scenario {SCENARIO} --seed 0 --duration 120 "
              f"{'' if stream else '--no-endoscope'} --summary {s_json} > {s_log} 2>&1 & S=$!; "
              f"until grep -q serving {s_log}; do kill -0 $S || exit 97; sleep 0.2; done; "
              f"{run}; exit $H)")
    env = dict(os.environ, PYTHONFAULTHANDLER="1")  # a crash in either process leaves its traceback in its log
    done = subprocess.run(in_private_network(script), capture_output=True, text=True, timeout=timeout_s, env=env)
    logs = "\n".join([done.stderr[-2000:], "--- hardware:", h_log.read_text()[-3000:] if h_log.exists() else "",
                      "--- sim-driver:", s_log.read_text()[-3000:] if s_log.exists() else ""])
    read = lambda p: json.loads(p.read_text()) if p.exists() else None  # noqa: E731
    kill_to_exit = None
    if kill_stamp.exists() and (tmp_path / "h_exit").exists():
        kill_to_exit = float((tmp_path / "h_exit").read_text()) - float(kill_stamp.read_text())
    return done, read(h_json), read(s_json), logs, done.returncode, kill_to_exit


@pytest.mark.slow
def test_the_scripted_surgeon_grasps_and_lifts_through_the_hardware_diagram_against_the_sim_driver(tmp_path):
    done, hardware, served, logs, status, _ = two_processes(tmp_path)
    assert status == 0, print(logs)
    assert not list(tmp_path.glob("core*")), "a process dumped core"
    episode, wire = served["episodes"][0], served["sim_driver"]
    assert episode["stages"]["grasp"] and episode["stages"]["lift"], (episode, logs)
    assert not episode["trocar_violation"], episode
    assert all(c["passed"] for c in hardware["handover"]), hardware["handover"]
    assert hardware["clock"]["messages"] > 1000 and not hardware["clock"]["lost"], hardware["clock"]
    assert hardware["gate"]["published"] > 500, hardware["gate"]
    # The rig waits for the hardware diagram (HardwarePacer), so the diagram keeps its followed clock.
    assert hardware["gate"]["late_skipped"] <= 0.02 * hardware["gate"]["published"], hardware["gate"]
    # The endoscope stream was on, and frames came through the station's capture all along.
    assert wire["endoscope_frames"] > 50 and wire["endoscope_url"].endswith(":8763/endoscope.mjpg"), wire
    assert hardware["endoscope"]["frames"] > 50, hardware.get("endoscope")
    for arm in ("left", "right"):
        assert hardware["governor"][arm]["mode"] == "OK", hardware["governor"]
        # Ages on the followed clock (sim seconds): within the staleness bound the scenario sets.
        assert hardware["status_age_s"][arm]["p99"] < 0.05, hardware["status_age_s"]
        c = wire["commands"][f"{arm}_position"]
        assert c["accepted"] > 500 and c["expired"] <= 0.01 * c["accepted"], c
        assert wire["loggers"][arm]["notifications"] > 200, wire["loggers"]
    for stats in hardware["loggers"].values():
        assert stats["accepted"] > 200 and stats["connects"] >= 1, stats


@pytest.mark.slow
def test_the_sim_driver_killed_mid_run_ends_the_hardware_run_held_disarmed_and_non_zero(tmp_path):
    start = time.monotonic()
    done, hardware, _, logs, status, kill_to_exit = two_processes(tmp_path, hardware_duration_s=60.0,
                                                                  kill_after_s=3.0)
    assert status == RIG_LOST_EXIT_STATUS, print(logs)
    assert time.monotonic() - start < 300.0, "the hardware run went on after the rig was gone"
    lost = hardware["rig_lost"]
    assert lost["held"], lost
    assert lost["what"].startswith("the sim-driver's clock"), lost
    line = [x for x in logs.splitlines() if "rig lost at t=" in x]
    assert len(line) == 1 and "held and disarmed" in line[0], logs
    # The followed clock is declared lost after clock_lost_after_s (2 s of host time); held once the
    # streams are stale on the clock running on; exited within the 5 s of the hold (the I/O
    # threads' shutdown and the process's own exit included).
    assert kill_to_exit is not None, logs
    killed_at = float((tmp_path / "killed_at").read_text())
    held_s = hardware["rig_lost"]["host_time_s"]["held"] - killed_at
    assert kill_to_exit - held_s < 5.0, (kill_to_exit, held_s, hardware["rig_lost"])
    assert held_s < 2.0 + 3.0, (held_s, hardware["rig_lost"])  # the clock's 2 s, then staleness at its rate
    assert hardware["gate"]["hold_reason"], hardware["gate"]
