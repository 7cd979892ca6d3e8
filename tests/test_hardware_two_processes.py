"""The hardware diagram and the simulated FR3 drivers in two processes over LCM's UDP multicast, inside a
private network namespace (`unshare -n`, loopback up) — never on a real network. Slow: ~15 s."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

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
    script = (f"ip link set lo up && ip route add 224.0.0.0/4 dev lo && ({lapdrake} hardware --scenario {scenario} --serve-drivers --duration 14 "
              f"--summary {tmp_path / 'drivers.json'} & sleep 4; {lapdrake} hardware --scenario {scenario} "
              f"--real-hardware --duration 3 --summary {tmp_path / 'hardware.json'}; wait)")
    done = subprocess.run(["unshare", "-n", "sh", "-c", script], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    drivers = json.loads((tmp_path / "drivers.json").read_text())
    hardware = json.loads((tmp_path / "hardware.json").read_text())
    assert hardware["gate"]["published"] > 0, hardware["gate"]
    for arm in ("left", "right"):
        assert drivers[arm]["accepted"] > 10 and drivers[arm]["expired"] <= 0.05 * drivers[arm]["accepted"]
        assert drivers[arm]["command_age_p99_s"] < 0.5                 # the drivers' expire_sec
        assert hardware["status_age_s"][arm]["n"] > 50
        assert hardware["governor"][arm]["mode"] == "OK"
    assert all(c["passed"] for c in hardware["handover"])
