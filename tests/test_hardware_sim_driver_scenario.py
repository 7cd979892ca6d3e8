"""The shipped scenario for the simulated rig (issue 24, item 6): diagrams/hardware_sim_driver.yaml is
package data, reaches `lapdrake sim-driver` over UDP multicast that stays on the host (ttl 0), follows
its clock, reads its loggers over the bus and its endoscope stream at the port the sim-driver serves."""

import tomllib
from pathlib import Path
from urllib.parse import urlsplit

from lapdrake.hardware.lcm_url import checked_lcm_url
from lapdrake.hardware.mjpeg_server import MjpegServer, loopback_port
from lapdrake.resources import diagram_file
from lapdrake.scenario import load_scenario
from lapdrake.stations.config import HardwareStation


def test_the_sim_driver_scenario_ships_and_says_what_the_two_process_run_needs():
    path = diagram_file("hardware_sim_driver.yaml")
    assert path.is_file()
    pyproject = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    assert "*.yaml" in pyproject["tool"]["setuptools"]["package-data"]["lapdrake.diagrams"]
    station = load_scenario(path).station
    assert isinstance(station, HardwareStation)
    assert urlsplit(station.lcm_url).scheme == "udpm" and "ttl=0" in station.lcm_url
    assert checked_lcm_url(station.lcm_url, False) == station.lcm_url and not station.lcm_open
    assert station.clock == "sim_driver" and station.logger_transport == "sim_driver"
    assert not station.real_hardware
    assert loopback_port(station.capture_device) == 8763


def test_the_sim_driver_serves_its_stream_where_the_scenario_s_capture_device_looks():
    station = load_scenario(diagram_file("hardware_sim_driver.yaml")).station
    server = MjpegServer(port=0)  # the port itself may be taken on a shared machine: its URL's form is the point
    try:
        assert loopback_port(server.url) == server._server.server_address[1]
        assert station.capture_device.replace(":8763", f":{loopback_port(server.url)}") == server.url
    finally:
        server.close()
    assert loopback_port("http://192.168.1.5:8763/endoscope.mjpg") is None  # never another host
    assert loopback_port("/dev/video0") is None and loopback_port("0") is None


def test_the_documented_two_process_example_and_the_slow_test_use_the_shipped_scenario():
    root = Path(__file__).resolve().parents[1]
    assert "hardware_sim_driver.yaml" in (root / "docs" / "hardware_rig.md").read_text()
    assert "hardware_sim_driver.yaml" in (root / "docs" / "hardware.md").read_text()
    assert 'diagram_file("hardware_sim_driver.yaml")' in (root / "tests" / "test_sim_driver_two_processes.py").read_text()
