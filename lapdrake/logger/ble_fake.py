"""A simulated BLE logger peripheral behind a transport at bleak's interface (no adapter needed).

`firmware_payloads` runs the firmware model (lapdrake.logger.firmware) over a ground truth and encodes
every delivered packet with the one packet layout (lapdrake.logger.ble_packet), keeping the model's
host arrival times as the send schedule, so arrival jitter, loss and the firmware's own latencies are
the model's. `FakePeripheral` replays those notifications in real time from its first subscription (the board clock runs on
through a disconnect, whose packets are lost) until they run out;
`FakeBleTransport` finds peripherals by address or name and makes clients for them. Fault injection
for tests: `drop_connection()` (an unsolicited disconnect: the client's disconnected_callback fires and
the stream stops until a new client connects), `available` (false: scans do not find it), and
`duplicate_after_reconnect` (each notification sent twice after a reconnect, as some bleak releases do).
"""

from __future__ import annotations

import asyncio
import dataclasses
import time

import numpy as np

from lapdrake.logger import firmware
from lapdrake.logger.ble_packet import encode_packet
from lapdrake.logger.params import load_logger_params


def firmware_payloads(generation: str = "invivo", duration_s: float = 10.0, seed: int = 0,
                      jaw=lambda t: 0.5 + 0.5 * np.sin(2 * np.pi * 0.5 * t), depth_m: float = 0.09, layout=None):
    """(send offsets (s, from the first packet), payloads) of a logger watching a slowly moving
    instrument (`jaw(t)` 0..1; the other coordinates fixed): one BLE notification per delivered packet,
    in `layout` (a firmware description's PacketLayout; None: lapdrake's own firmware)."""
    params = load_logger_params(generation=generation)
    t = np.arange(0.0, duration_s + 1.0, 0.005)
    truth = firmware.Truth(t, np.zeros_like(t), np.full_like(t, 0.8), np.zeros_like(t), np.full_like(t, depth_m),
                           np.clip(jaw(t), 0.0, 1.0))
    state = firmware.initial_state(params, seed, 0.0)
    _, packets = firmware.advance(params, state, truth, duration_s)
    period = 1.0 / params.link.rate_hz
    seq = np.round((packets.board_s - state.tick0_board_s) / period).astype(np.int64)
    payloads = [encode_packet(int(s), float(b), imu, float(tof[0]), hall, layout)
                for s, b, imu, tof, hall in zip(seq, packets.board_s, packets.imu, packets.tof, packets.hall)]
    return packets.host_s - packets.host_s[0], payloads


@dataclasses.dataclass(eq=False)
class FakeDevice:
    address: str
    name: str


class FakePeripheral:
    """One simulated logger: its advertised address/name and the notifications it sends when subscribed
    to its notify characteristic (`characteristic_uuid`: a client asking for another one is refused, as
    bleak refuses a characteristic the device does not have; "" accepts any)."""

    def __init__(self, address: str, name: str, offsets_s, payloads, characteristic_uuid: str = ""):
        self.device = FakeDevice(address, name)
        self.characteristic_uuid = characteristic_uuid.lower()
        self.available = True
        self.duplicate_after_reconnect = False
        self._offsets = np.asarray(offsets_s, float)
        self._payloads = list(payloads)
        self._index = 0
        self._t_start = None
        self._client = None
        self.subscriptions = 0
        self.sent = 0

    async def _stream(self, client, callback, duplicate: bool):
        # The board's clock runs on while nobody listens: packets of a disconnected stretch are lost.
        if self._t_start is None:
            self._t_start = time.monotonic()
        self._index = int(np.searchsorted(self._offsets, time.monotonic() - self._t_start))
        while client is self._client and self._index < len(self._payloads):
            delay = self._t_start + self._offsets[self._index] - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            if client is not self._client:
                return
            payload = bytearray(self._payloads[self._index])
            self._index += 1
            callback(self.device, payload)
            self.sent += 1
            if duplicate:
                callback(self.device, bytearray(payload))

    def drop_connection(self):
        """An unsolicited disconnect (call on the BLE thread's loop, e.g. BleLoggerThread.call)."""
        client, self._client = self._client, None
        if client is not None:
            client._disconnected_callback(client)


class FakeClient:
    def __init__(self, peripheral: FakePeripheral, disconnected_callback):
        self._peripheral = peripheral
        self._disconnected_callback = disconnected_callback
        self._task = None

    async def connect(self):
        await asyncio.sleep(0.005)
        if not self._peripheral.available:
            raise ConnectionError(f"{self._peripheral.device.address} did not answer")
        reconnect = self._peripheral.subscriptions > 0
        self._peripheral._client = self
        self._duplicate = reconnect and self._peripheral.duplicate_after_reconnect

    async def start_notify(self, characteristic_uuid, callback):
        if self._peripheral._client is not self:
            raise ConnectionError("not connected")
        if self._peripheral.characteristic_uuid and characteristic_uuid.lower() != self._peripheral.characteristic_uuid:
            raise ValueError(f"characteristic {characteristic_uuid} was not found")  # as BleakCharacteristicNotFoundError
        self._peripheral.subscriptions += 1
        self._task = asyncio.ensure_future(self._peripheral._stream(self, callback, self._duplicate))

    async def disconnect(self):
        if self._peripheral._client is self:
            self._peripheral._client = None
        if self._task is not None:
            self._task.cancel()


class FakeBleTransport:
    """Finds FakePeripherals by address (else by name) and makes FakeClients for them."""

    def __init__(self, peripherals):
        self.peripherals = list(peripherals)
        self.scans = 0

    async def find_device(self, address: str, name: str, timeout_s: float):
        self.scans += 1
        await asyncio.sleep(0.005)
        for p in self.peripherals:
            if p.available and ((address and p.device.address == address) or (not address and p.device.name == name)):
                return p.device
        return None

    def make_client(self, device, disconnected_callback):
        peripheral = next(p for p in self.peripherals if p.device is device)
        return FakeClient(peripheral, disconnected_callback)

    def peripheral(self, address: str) -> FakePeripheral:
        return next(p for p in self.peripherals if p.device.address == address)
