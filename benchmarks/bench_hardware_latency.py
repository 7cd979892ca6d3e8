"""Latency of the hardware path, measured (issue 9): LCM, BLE, camera, and the j0 they imply.

Runs the hardware diagram (diagrams/hardware.yaml) on the wall clock against the simulated FR3
drivers, the simulated BLE loggers (the firmware model's packets through a transport at bleak's
interface) and a 30 Hz video file as the endoscope, with the console armed and the dead-man held:

- LCM, one way each: command publish → driver acceptance (wall clock at acceptance − the command's
  utime) and status publish → the monitor's first sight (wall clock − status utime); their sum is the
  command → status round trip through the bus (the FR3's own response, 85 ms + 205 ms, comes on top).
  `--udp` runs the drivers in a second process over UDP multicast inside `unshare -n` (loopback only);
  the default is one process on memq://.
- BLE: notification → station buffer: the station clock when a drain at the LoggerLinkSource's 5 ms
  period takes the sample − its host receive stamp (the buffer keeps mapped stamps, so measured on the
  link, in a pass of its own).
- Camera: grab → port (the station clock − the grab stamp of the frame on `endoscope_image`, at the end
  of each chunk: up to a frame period of waiting plus the 10 ms port update).
- The latency budget and j0 per channel group (observation age + inference (`--inference-ms`, default the
  paper's 23.5 ms median) + the arm's pure delay, at the executor's 0.1 s action period) beside the paper's in vivo j0 = {2, 2, 1, 1} at 5 Hz.

Also prints the load (/proc/loadavg, CPU steal): on these shared two-core machines the diagram lags the
wall clock under load, and the gate then sends nothing (counted as late).

`--sim-driver` runs the hardware diagram (the scripted surgeon driving) against `lapdrake sim-driver` in
a second process over UDP inside `unshare -n`, following its clock: the same one-way ages, on the
simulated clock (what the bounds are measured on there), with the sim-driver's real-time factor.

Usage: python benchmarks/bench_hardware_latency.py [--duration 5] [--udp | --sim-driver]
"""

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from lapdrake.hardware.lcm_url import in_private_network


def _steal():
    fields = open("/proc/stat").readline().split()[1:]
    values = list(map(int, fields))
    return values[7], sum(values)


def _video(path: Path):
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (640, 384))
    for i in range(900):
        writer.write(np.full((384, 640, 3), i % 255, np.uint8))
    writer.release()


def in_process(duration_s: float, inference_s: float) -> dict:
    from pydrake.lcm import DrakeLcm
    from lapdrake import contract
    from lapdrake.builder import build_diagram
    from lapdrake.hardware.operator_input import ScriptedKeys
    from lapdrake.hardware_run import latency_budget
    from lapdrake.resources import diagram_file
    from lapdrake.scenario import load_scenario
    from lapdrake.stations.hardware_station import make_hardware_io, start_on_wall_clock
    from lapdrake.stations.rig import resolve_rig

    tmp = Path(tempfile.mkdtemp())
    _video(tmp / "endoscope.avi")
    scenario = load_scenario(diagram_file("hardware.yaml"))
    scenario.station.operator_input = "scripted"
    scenario.station.capture_device = str(tmp / "endoscope.avi")
    keys = ScriptedKeys([(0.0, "a")] + ScriptedKeys.held(" ", 0.0, duration_s + 5))
    io = make_hardware_io(scenario.station, resolve_rig(scenario.rig), duration_s=duration_s + 5,
                          lcm=DrakeLcm("memq://"), operator=keys)
    built = build_diagram(scenario, hardware_io=io, simulated_drivers={})
    station = built.systems["station"]
    simulator = start_on_wall_clock(built.diagram, io)
    context = simulator.get_context()

    def port(name, system=station):
        return system.GetOutputPort(name).Eval(system.GetMyContextFromRoot(context))

    camera, lag = [], []
    try:
        t = 0.0
        while t < duration_s:
            t = min(duration_s, context.get_time() + 0.1)
            simulator.AdvanceTo(t)
            lag.append(io.clock.now() - t)
            image = port(contract.ENDOSCOPE_IMAGE)
            if np.isfinite(image.capture_time_s):
                camera.append(io.clock.now() - image.capture_time_s)  # the frame on the port, aged on the wall
        budget = latency_budget(built, context, scenario, inference_s=inference_s)
        drivers = {}
        for arm, d in built.simulated_drivers.items():
            r = port("driver_report", d)
            drivers[arm] = np.asarray(r.ages_s, float)
        status = {arm: np.asarray(port(f"{arm}_status_report").ages_s, float) for arm in contract.ARMS}
        gate = port("hardware_report")
        links = {arm: io.links[arm].stats() for arm in contract.ARMS}
    finally:
        io.close()
    # BLE notification → buffer is measured on the link itself (ble_to_buffer): the buffer keeps only the
    # mapped stamps, not the receive stamps.
    return {"drivers": drivers, "status": status, "camera": np.asarray(camera), "lag": np.asarray(lag),
            "budget": budget, "gate": gate, "links": links}


def ble_to_buffer(duration_s: float = 3.0) -> np.ndarray:
    """Notification (host receive stamp) → drained by a LoggerLinkSource update, on one logger."""
    from pydrake.systems.analysis import Simulator
    from lapdrake.hardware.clock import HostClock
    from lapdrake.logger.ble_fake import FakeBleTransport, FakePeripheral, firmware_payloads
    from lapdrake.logger.ble_link import BleLoggerThread, LinkParams, LoggerLink

    clock = HostClock()
    offsets, payloads = firmware_payloads("invivo", duration_s + 1)
    p = FakePeripheral("SIM", "sim", offsets, payloads)
    link = LoggerLink(LinkParams(address="SIM"), FakeBleTransport([p]), clock.now)
    thread = BleLoggerThread({"left": link}).start()
    delays = []
    end = time.monotonic() + duration_s
    try:
        while time.monotonic() < end:
            time.sleep(0.005)  # the LoggerLinkSource's drain period
            now = clock.now()
            delays += [now - s.receive_s for s in link.drain()]
    finally:
        thread.stop()
    return np.asarray(delays)


def udp_two_processes(duration_s: float) -> dict:
    tmp = Path(tempfile.mkdtemp())
    scenario = tmp / "hw_udp.yaml"
    scenario.write_text(f"""scenario:
  duration_s: {duration_s}
  station: !HardwareStation
    lcm_url: "udpm://239.255.76.67:7667?ttl=0"
    logger_transport: simulated
    operator_input: scripted
    real_hardware: true
  control:
    driver: none
""")
    lapdrake = Path(sys.executable).with_name("lapdrake")
    script = (f"({lapdrake} hardware --scenario {scenario} --serve-drivers --duration "
              f"{duration_s + 12} --summary {tmp / 'd.json'} & sleep 4; {lapdrake} hardware --scenario {scenario} "
              f"--real-hardware --duration {duration_s} --summary {tmp / 'h.json'} > /dev/null; wait)")
    subprocess.run(in_private_network(script), check=True, timeout=300)
    return {"drivers": json.loads((tmp / "d.json").read_text()), "hardware": json.loads((tmp / "h.json").read_text())}


def udp_sim_driver(duration_s: float) -> dict:
    """The hardware diagram against `lapdrake sim-driver` (the simulated rig, its clock followed) in two
    processes over UDP multicast inside `unshare -n`; the scripted surgeon drives. Ages are on the
    sim-driver's clock (simulated seconds)."""
    tmp = Path(tempfile.mkdtemp())
    scenario = tmp / "hw_sim_driver.yaml"
    scenario.write_text(f"""scenario:
  duration_s: {duration_s}
  station: !HardwareStation
    lcm_url: "udpm://239.255.76.67:7667?ttl=0"
    clock: sim_driver
    logger_transport: sim_driver
    capture_device: "http://127.0.0.1:8765/endoscope.mjpg"
    operator_input: scripted
  control:
    driver: none
    phase_source: manual
""")
    lapdrake = f"{sys.executable} -m lapdrake.cli"
    log = tmp / "s.log"
    script = (f"({lapdrake} sim-driver --hardware-scenario "
              f"{scenario} --duration 600 --endoscope-port 8765 --summary {tmp / 's.json'} > {log} 2>&1 & S=$!; "
              f"until grep -q serving {log}; do sleep 0.2; done; {lapdrake} hardware --scenario {scenario} "
              f"--driver scripted --auto-operator --duration {duration_s} --summary {tmp / 'h.json'} > /dev/null; "
              f"kill -TERM $S; wait $S)")
    subprocess.run(in_private_network(script), check=True, timeout=900)
    return {"sim_driver": json.loads((tmp / "s.json").read_text()), "hardware": json.loads((tmp / "h.json").read_text())}


def _ms(x):
    x = np.asarray(x, float)
    return f"median {1e3 * np.median(x):6.1f} ms, p99 {1e3 * np.percentile(x, 99):6.1f} ms (n {x.size})"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--udp", action="store_true")
    ap.add_argument("--sim-driver", action="store_true",
                    help="against `lapdrake sim-driver` in a second process (UDP, unshare -n), on its clock")
    ap.add_argument("--inference-ms", type=float, default=23.5,
                    help="policy inference in the budget (default: the paper's median on an RTX 4090)")
    args = ap.parse_args()
    s0 = _steal()
    print(f"load {open('/proc/loadavg').read().strip()}")
    if args.sim_driver:
        r = udp_sim_driver(args.duration)
        wire, h = r["sim_driver"]["sim_driver"], r["hardware"]
        episode = r["sim_driver"]["episodes"][0]
        print(f"sim-driver real-time factor {episode['realtime_factor']:.3f} (followed rate {h['clock']['rate']:.3f}); "
              f"ages below are in simulated ms")
        for arm in ("left", "right"):
            c, st = wire["commands"][f"{arm}_position"], h["status_age_s"][arm]
            print(f"{arm}: command → sim-driver median {1e3 * c['age_median_s']:.1f} ms p99 {1e3 * c['age_p99_s']:.1f} ms "
                  f"(accepted {c['accepted']}, expired {c['expired']}); status → monitor median "
                  f"{1e3 * st['median']:.1f} ms p99 {1e3 * st['p99']:.1f} ms; round trip (medians) "
                  f"{1e3 * (c['age_median_s'] + st['median']):.1f} ms")
        print(f"loggers over the bus: " + ", ".join(f"{arm} {s['accepted']} decoded, {sum(s['dropped'].values())} dropped"
                                                    for arm, s in h["loggers"].items())
              + f"; endoscope frames streamed {wire['endoscope_frames']}")
        print(f"the rig waited {wire['waited_for_hardware_s']:.1f} s of host time for the hardware diagram")
        print(f"hardware gate: published {h['gate']['published']}, late-skipped {h['gate']['late_skipped']}; "
              f"stages {[k for k, v in episode['stages'].items() if v]}, trocar violation {episode['trocar_violation']}")
    elif args.udp:
        r = udp_two_processes(args.duration)
        for arm in ("left", "right"):
            d, h = r["drivers"][arm], r["hardware"]["status_age_s"][arm]
            print(f"{arm}: command → driver median {1e3 * d['command_age_median_s']:.1f} ms p99 "
                  f"{1e3 * d['command_age_p99_s']:.1f} ms (accepted {d['accepted']}, expired {d['expired']}); "
                  f"status → monitor median {1e3 * h['median']:.1f} ms p99 {1e3 * h['p99']:.1f} ms")
        print(f"hardware process lagged the wall clock by {r['hardware']['wall_lag_s']:.3f} s at the end; "
              f"late-skipped {r['hardware']['gate']['late_skipped']} of "
              f"{r['hardware']['gate']['late_skipped'] + r['hardware']['gate']['published'] // 2} ticks")
    else:
        r = in_process(args.duration, args.inference_ms * 1e-3)
        for arm in ("left", "right"):
            rt = np.median(r["drivers"][arm]) + np.median(r["status"][arm])
            print(f"{arm}: command → driver {_ms(r['drivers'][arm])}; status → monitor {_ms(r['status'][arm])}; "
                  f"round trip (medians) {1e3 * rt:.1f} ms")
        print(f"camera grab → port: {_ms(r['camera'])}")
        print(f"diagram lag behind the wall clock: {_ms(r['lag'])}; late-skipped ticks {r['gate'].late_skipped}, "
              f"published {r['gate'].published}")
        print("latency budget → j0 (action period 0.1 s; paper in vivo j0 = {2, 2, 1, 1} at 5 Hz):")
        for group, b in r["budget"]["j0"].items():
            print(f"  {group:6s} age {1e3 * b['observation_age_s']:6.1f} ms + inference {1e3 * b['inference_s']:.0f} ms"
                  f" + arm {1e3 * b['arm_delay_s']:.0f} ms → j0 {b['j0']} (paper {r['budget']['paper_j0'][group]})")
        print(f"BLE notification → buffer: {_ms(ble_to_buffer())}")
    s1 = _steal()
    steal = (s1[0] - s0[0]) / max(s1[1] - s0[1], 1)
    print(f"CPU steal during the run {100 * steal:.1f} %; load {open('/proc/loadavg').read().strip()}")


if __name__ == "__main__":
    main()
