"""The hardware diagram and the simulated FR3 drivers in two processes over LCM's UDP multicast, inside a
private network namespace (`unshare -n`, loopback up, a multicast route on it) — never on a real
network. The drivers' process is killed mid-run: the hardware holds and disarms. Slow: ~20 s."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from lapdrake.hardware.lcm_url import in_private_network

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
    # The drivers start first (serving once they print so); the hardware runs 6 s after its hand-over
    # check; 2 s after that check the drivers' process is killed.
    d_log, h_log = tmp_path / "drivers.log", tmp_path / "hardware.log"
    script = (f"({lapdrake} hardware --scenario {scenario} --serve-drivers --duration 120 > {d_log} 2>&1 & D=$!; "
              f"until grep -q serving {d_log}; do sleep 0.2; done; "
              f"{lapdrake} hardware --scenario {scenario} --real-hardware --duration 6 "
              f"--summary {tmp_path / 'hardware.json'} > {h_log} 2>&1 & H=$!; "
              f"until grep -q 'hand-over' {h_log}; do sleep 0.2; done; sleep 2; kill $D; wait $H)")
    done = subprocess.run(in_private_network(script), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, (done.stderr[-2000:], h_log.read_text()[-2000:])
    hardware = json.loads((tmp_path / "hardware.json").read_text())
    assert hardware["gate"]["published"] > 0, hardware["gate"]
    for arm in ("left", "right"):
        assert hardware["status_age_s"][arm]["n"] > 50
        assert hardware["status_age_s"][arm]["p99"] < 0.1
        # Killed mid-run: the status went silent, the arms hold, energy is disarmed.
        assert any(fault == "STALE" for _, fault in hardware["status_faults"][arm])
        assert hardware["governor"][arm]["mode"] == "HOLD"
    assert hardware["gate"]["hold_reason"].endswith("STATUS_UNHEALTHY")
    assert all(c["passed"] for c in hardware["handover"])
