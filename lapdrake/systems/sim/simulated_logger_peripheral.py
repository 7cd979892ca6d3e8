"""SimulatedLoggerPeripheral: one simulated instrument logger advertising and notifying over the bus."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lapdrake.logger import firmware
from lapdrake.logger.ble_lcm import ADVERTISE_CHANNEL, advertisement, notify_channel
from lapdrake.logger.ble_packet import encode_packet


class SimulatedLoggerPeripheral(LeafSystem):
    """
    .. pydrake_system::

        name: SimulatedLoggerPeripheral
        input_ports:
        - arrived_packets

    The BLE side of an InstrumentLoggerModel in the sim-driver: every `period_s` (the model's update
    period, which it must be) a publish event sends each packet that reached the host in the model's newest update as one
    notification (lapdrake.logger.ble_packet's layout, the bytes a GATT notification carries) on
    `notify_channel(address)`, so the firmware model's loss, jitter and latencies are what the station
    receives; every `advertise_period_s` it advertises `address` and `name` (lapdrake.logger.ble_lcm).
    `connected=False` (fault injection) stops both: a logger out of range. `layout`: the firmware
    description's packet layout the packets are sent in (None: lapdrake's own firmware).
    """

    def __init__(self, lcm, address: str, name: str, period_s: float = 0.01, advertise_period_s: float = 0.05,
                 layout=None):
        super().__init__()
        self._layout = layout
        self._lcm, self._address, self._name = lcm, address, name
        self._channel = notify_channel(address)
        self._period_s = float(period_s)
        self.connected = True
        self.sent = 0  # counters of what went out (publish events only add to them)
        self._arrived = self.DeclareAbstractInputPort("arrived_packets", AbstractValue.Make(
            (-np.inf, np.zeros(0, np.int64), firmware.Packets(*(np.zeros((0,) + s) for s in ((), (), (10,), (1,), (2,)))))))
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._notify)
        self.DeclarePeriodicPublishEvent(advertise_period_s, 0.0, self._advertise)

    def _notify(self, context):
        t_update, seq, packets = self._arrived.Eval(context)
        t = context.get_time()
        # Drake publishes at t before the updates at t: this publish sees the model's update of the last
        # period (each update's packets are seen by exactly one publish; an older value was already sent).
        if not self.connected or not t - self._period_s - 1e-9 < t_update <= t + 1e-9:
            return
        for s, b, imu, tof, hall in zip(seq, packets.board_s, packets.imu, packets.tof, packets.hall):
            self._lcm.Publish(self._channel, encode_packet(int(s), float(b), imu, float(tof[0]), hall, self._layout))
            self.sent += 1

    def _advertise(self, context):
        if self.connected:
            self._lcm.Publish(ADVERTISE_CHANNEL, advertisement(self._address, self._name))
