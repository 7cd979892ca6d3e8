"""The hardware diagram and the simulated FR3 drivers in two processes over LCM's UDP multicast, inside a
private network namespace (`unshare -n`, loopback up, a multicast route on it) — never on a real
network. The drivers' process is killed mid-run: the hardware holds and disarms, and (issue 24, item 5)
ends the run: one line says what was lost and when, the summary is written, exit status 3, within
station.rig_lost_after_s of the last status. Slow: ~20 s."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from lapdrake.hardware.lcm_url import in_private_network
from lapdrake.hardware_run import RIG_LOST_EXIT_STATUS

SCENARIO = """scenario:
  duration_s: 3.0
  station: !HardwareStation
    lcm_url: "udpm://239.255.76.67:7667?ttl=0"
    logger_transport: simulated
    operator_input: scripted
    real_hardware: true
    expire_sec: 0.5     # a loaded two-core machine lags the wall clock (see test_hardware_station)
  control:
    driver: none
    phase_source: manual
"""


@pytest.mark.slow
def test_the_hardware_diagram_commands_a_driver_in_another_process_over_udp_in_a_private_namespace(tmp_path):
    assert shutil.which("unshare") and shutil.which("ip"), "the two-process test needs unshare and ip"
    scenario = tmp_path / "hw_udp.yaml"
    scenario.write_text(SCENARIO)
    lapdrake = Path(sys.executable).with_name("lapdrake")
    # The drivers start first (serving once they print so); the hardware would run 30 s after its
    # hand-over check; 2 s after that check the drivers' process is killed (SIGKILL: no goodbye).
    d_log, h_log = tmp_path / "drivers.log", tmp_path / "hardware.log"
    script = (f"({lapdrake} hardware --scenario {scenario} --serve-drivers --duration 120 > {d_log} 2>&1 & D=$!; "
              f"until grep -q serving {d_log}; do sleep 0.2; done; "
              f"{lapdrake} hardware --scenario {scenario} --real-hardware --duration 30 "
              f"--summary {tmp_path / 'hardware.json'} > {h_log} 2>&1 & H=$!; "
              f"until grep -q 'hand-over' {h_log}; do sleep 0.2; done; sleep 2; kill -KILL $D; wait $H)")
    done = subprocess.run(in_private_network(script), capture_output=True, text=True, timeout=120)
    assert done.returncode == RIG_LOST_EXIT_STATUS, (done.returncode, done.stderr[-2000:], h_log.read_text()[-2000:])
    hardware = json.loads((tmp_path / "hardware.json").read_text())
    lost = hardware["rig_lost"]
    lines = [line for line in h_log.read_text().splitlines() if "rig lost at t=" in line]
    assert len(lines) == 1 and "status on PANDA_STATUS_" in lines[0] and "held and disarmed" in lines[0], lines
    assert lost["held"] and lost["silent_s"] <= 1.5, lost  # the 1 s bound, plus a loop step on a loaded machine
    assert hardware["ran_s"] < 2.0 + 1.5 + 3.0, hardware["ran_s"]  # ended, not after its 30 s
    assert hardware["gate"]["published"] > 0, hardware["gate"]
    for arm in ("left", "right"):
        assert hardware["status_age_s"][arm]["n"] > 50
        assert hardware["status_age_s"][arm]["p99"] < 0.1
        # Killed mid-run: the status went silent, the arms hold, energy is disarmed.
        assert any(fault == "STALE" for _, fault in hardware["status_faults"][arm])
        assert hardware["governor"][arm]["mode"] == "HOLD"
    assert hardware["gate"]["hold_reason"].endswith("STATUS_UNHEALTHY")
    assert all(c["passed"] for c in hardware["handover"])
