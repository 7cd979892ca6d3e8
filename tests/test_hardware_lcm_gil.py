"""The segfault with the endoscope stream on (issue 24, item 1), reduced to its cause: a Python
DrakeLcm subscription dispatched by Drake's LcmInterfaceSystem inside `Simulator.AdvanceTo` (which
releases the GIL) allocates its message's bytes without the GIL, so beside any other running Python
thread (the sim-driver's MJPEG server, the station's capture) two threads share a pymalloc block and
the process crashes. lapdrake's LcmBusHandler handles the bus from Python, under the GIL. Each case runs
in its own process (a crash is a return code, not a dead test run)."""

import signal
import subprocess
import sys

import pytest

PROGRAM = r'''
import faulthandler, sys, threading, time
faulthandler.enable()
from drake import lcmt_header
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
seconds, handler_kind = float(sys.argv[1]), sys.argv[2]
lcm = DrakeLcm("memq://")
got = [0]
def handler(data):
    got[0] += 1
for i in range(4):
    lcm.Subscribe(f"CH{i}", handler)  # a Python subscription, as lapdrake's LcmTap and FollowedClock
builder = DiagramBuilder()
if handler_kind == "drake":
    from pydrake.systems.lcm import LcmInterfaceSystem
    builder.AddSystem(LcmInterfaceSystem(lcm))
else:
    from lapdrake.systems.hardware.lcm_bus_handler import LcmBusHandler
    builder.AddSystem(LcmBusHandler(lcm))
simulator = Simulator(builder.Build())
stop = False
def allocate():  # another Python thread, allocating objects of the messages' pymalloc size class
    while not stop:
        keep = [bytes(40 + (i % 8)) for i in range(64)]
threading.Thread(target=allocate, daemon=True).start()
message = lcmt_header()
message.frame_name = "lapdrake_hardware"
end, n = time.monotonic() + seconds, 0
while time.monotonic() < end:
    for i in range(4):
        message.utime = n
        n += 1
        lcm.Publish(f"CH{i}", message.encode())
    simulator.AdvanceTo(simulator.get_context().get_time() + 0.001)
stop = True
print("handled", got[0], "of", n)
'''


def _run(kind: str, seconds: float):
    return subprocess.run([sys.executable, "-c", PROGRAM, str(seconds), kind], capture_output=True, text=True,
                          timeout=seconds + 120)


def test_python_subscriptions_handled_by_the_lcm_bus_handler_survive_a_second_python_thread():
    done = _run("lapdrake", 20.0)
    assert done.returncode == 0, done.stderr[-2000:]
    handled, total = (int(w) for w in done.stdout.split()[1::2])
    # Every message published before a step is handled by that step (memq:// delivers at once).
    assert handled == total > 1000, done.stdout


@pytest.mark.slow
def test_drake_s_lcm_interface_system_crashes_with_python_subscriptions_beside_a_python_thread():
    """The cause, shown: the same program with LcmInterfaceSystem dies of SIGSEGV (here within seconds).
    If a pydrake release fixes its binding (the bytes built under the GIL), this test fails and says
    so; LcmBusHandler can then go."""
    done = _run("drake", 120.0)
    assert done.returncode == -signal.SIGSEGV, (done.returncode, done.stdout, done.stderr[-1500:])
    assert "Segmentation fault" in done.stderr
