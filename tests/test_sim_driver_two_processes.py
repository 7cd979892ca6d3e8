"""The whole wire: `lapdrake hardware --driver scripted` (the full hardware diagram, the scripted surgeon
driving it) against `lapdrake sim-driver` in a second process, over LCM's UDP multicast inside a private
network namespace (`unshare -n`, loopback up, a multicast route on it; never on a real network). The
endoscope stream is left out here: with it, either process segfaulted in about one run of three on this
machine (OpenCV's JPEG/FFmpeg beside pydrake's VTK is the suspect, not proven); the loopback MJPEG stream
through the station's capture is tests/test_sim_driver.py's. The sim-driver's StageMonitor scores it:
grasp and lift, no trocar violation. Slow: ~2 min (the simulated rig runs at a real-time factor of
0.05–0.27 here; the hardware diagram follows its clock)."""

import json
import os
import shutil
import subprocess
import sys

import pytest

from lapdrake.hardware.lcm_url import in_private_network

HARDWARE = """scenario:
  duration_s: 9.0
  station: !HardwareStation
    lcm_url: "udpm://239.255.76.67:7667?ttl=0"
    clock: sim_driver
    logger_transport: sim_driver
    operator_input: scripted
  control:
    driver: none
    phase_source: manual
"""


@pytest.mark.slow
def test_the_scripted_surgeon_grasps_and_lifts_through_the_hardware_diagram_against_the_sim_driver(tmp_path):
    assert shutil.which("unshare") and shutil.which("ip"), "the two-process test needs unshare and ip"
    scenario = tmp_path / "hw_sim_driver.yaml"
    scenario.write_text(HARDWARE)
    lapdrake = f"{sys.executable} -m lapdrake.cli"
    s_log, h_log = tmp_path / "sim_driver.log", tmp_path / "hardware.log"
    s_json, h_json = tmp_path / "sim_driver.json", tmp_path / "hardware.json"
    # The sim-driver serves first; the hardware runs 9 s of the sim-driver's time after its hand-over
    # check (the plan lifts by ~5 s); then the sim-driver is stopped (SIGTERM) and writes its summary.
    script = (f"({lapdrake} sim-driver --hardware-scenario {scenario} --seed 0 --duration 120 "
              f"--no-endoscope --summary {s_json} > {s_log} 2>&1 & S=$!; "
              f"until grep -q serving {s_log}; do kill -0 $S || exit 3; sleep 0.2; done; "
              f"{lapdrake} hardware --scenario {scenario} --driver scripted --seed 0 --auto-operator "
              f"--duration 9 --summary {h_json} > {h_log} 2>&1; H=$?; kill -TERM $S; wait $S; exit $H)")
    env = dict(os.environ, PYTHONFAULTHANDLER="1")  # a crash in either process leaves its traceback in its log
    done = subprocess.run(in_private_network(script), capture_output=True, text=True, timeout=900, env=env)
    logs = "\n".join([done.stderr[-2000:], "--- hardware:", h_log.read_text()[-3000:] if h_log.exists() else "",
                      "--- sim-driver:", s_log.read_text()[-2000:] if s_log.exists() else ""])
    assert done.returncode == 0, print(logs)
    hardware = json.loads(h_json.read_text())
    served = json.loads(s_json.read_text())
    episode, wire = served["episodes"][0], served["sim_driver"]
    assert episode["stages"]["grasp"] and episode["stages"]["lift"], (episode, logs)
    assert not episode["trocar_violation"], episode
    assert all(c["passed"] for c in hardware["handover"]), hardware["handover"]
    assert hardware["clock"]["messages"] > 1000 and not hardware["clock"]["lost"], hardware["clock"]
    assert hardware["gate"]["published"] > 500, hardware["gate"]
    # The rig waits for the hardware diagram (HardwarePacer), so the diagram keeps its followed clock.
    assert hardware["gate"]["late_skipped"] <= 0.02 * hardware["gate"]["published"], hardware["gate"]
    for arm in ("left", "right"):
        assert hardware["governor"][arm]["mode"] == "OK", hardware["governor"]
        # Ages on the followed clock (sim seconds): within the staleness bound the scenario sets.
        assert hardware["status_age_s"][arm]["p99"] < 0.05, hardware["status_age_s"]
        c = wire["commands"][f"{arm}_position"]
        assert c["accepted"] > 500 and c["expired"] <= 0.01 * c["accepted"], c
        assert wire["loggers"][arm]["notifications"] > 200, wire["loggers"]
    for stats in hardware["loggers"].values():
        assert stats["accepted"] > 200 and stats["connects"] >= 1, stats
