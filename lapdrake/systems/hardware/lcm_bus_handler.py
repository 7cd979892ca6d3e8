"""LcmBusHandler: handles a DrakeLcm's subscriptions once per simulator step, holding the GIL.

Why not Drake's LcmInterfaceSystem: pydrake's `Simulator.AdvanceTo` releases the GIL, and an
LcmInterfaceSystem handles the bus inside it (`DoCalcNextUpdateTime` → `DrakeLcm::HandleSubscriptions`).
A *Python* subscription (`DrakeLcm.Subscribe(channel, handler)`: lapdrake's LcmTap, FollowedClock,
the BLE-over-LCM transport) is then dispatched by pydrake's binding, which builds the message's
`py::bytes` before its function wrapper takes the GIL back — a Python allocation without the GIL. With
any other Python thread running (the sim-driver's MJPEG server, the station's capture, BLE and key
threads) the two threads can get the same pymalloc block, and a live object is overwritten: the
segfault of issue 24 (a core dump showed the MJPEG thread calling an "object" that held a 42-byte
lcmt_header `lapdrake_hardware` message, while the main thread, in AdvanceTo → LcmInterfaceSystem →
HandleSubscriptions → lcm.so, waited to re-take the GIL; tests/test_hardware_lcm_gil.py reproduces
it in a few lines and shows this system does not). `DrakeLcm.HandleSubscriptions` called from Python
keeps the GIL, so this system calls it from a per-step publish event: every Python handler then runs,
and its bytes are built, under the GIL. The C++ LcmSubscriberSystems need no interface system: each
schedules its own update when its message count changed, on the step after the bus was handled.

.. pydrake_system::

    name: LcmBusHandler

No ports. `handled` counts the messages dispatched (HandleSubscriptions' return values summed).
"""

from pydrake.systems.framework import EventStatus, LeafSystem


class LcmBusHandler(LeafSystem):
    def __init__(self, lcm):
        super().__init__()
        self._lcm = lcm
        self.handled = 0  # a counter of side effects only (what the bus delivered), never read by a calc
        self.DeclarePerStepPublishEvent(self._handle)
        self.DeclareInitializationPublishEvent(self._handle)

    def _handle(self, context):
        self.handled += self._lcm.HandleSubscriptions(0)
        return EventStatus.Succeeded()
