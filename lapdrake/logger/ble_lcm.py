"""BLE notifications carried over LCM: the sim-driver's simulated loggers, reached at bleak's interface.

`lapdrake sim-driver` runs the firmware model of both instrument loggers inside the simulated rig, in
another process. These machines have no Bluetooth adapter, so its peripherals speak over the bus that
already joins the two processes (LCM; UDP multicast only inside a private network namespace):

- `ADVERTISE_CHANNEL` carries a peripheral's advertisement, the UTF-8 text "address\\nname", a few
  times a second of the peripheral's clock;
- `notify_channel(address)` carries each notification of the notify characteristic as its raw value,
  byte for byte what the GATT notification would carry: the one packet layout of
  lapdrake.logger.ble_packet (no LCM type: LCM channels carry bytes).

`LcmBleTransport` is a transport at bleak's level (lapdrake.logger.ble_link.BleTransport), so the
station's LoggerLink — scan, connect, subscribe, decode, clock mapping, reconnect with backoff, duplicate
drop — runs unchanged on it: `find_device` waits for an advertisement by address (else by name),
`make_client` gives a client whose `start_notify` routes that peripheral's channel to the callback.
A radio link reports its own loss (the supervision timeout); here a peripheral silent for `silence_s`
on the station's clock counts as disconnected: the client calls `disconnected_callback` once and
delivers nothing more, and the link finds the peripheral again from its advertisements.

The transport subscribes on the station's own DrakeLcm and never handles it: its messages are handled
where the bus is (the diagram's LcmBusHandler, and the pacing loop while the diagram waits for
the sim-driver's clock), so the receive stamp is taken on the diagram's thread, within one handling of
the bus of the packet's arrival (a diagram step: ≤ 10 ms). A second DrakeLcm handled on the BLE
thread's loop crashed the process here (pydrake's DrakeLcm is handled from one thread only), and one
bus is what the rig has.
"""

from __future__ import annotations

import asyncio
import dataclasses
import re
import threading
import time

ADVERTISE_CHANNEL = "LAPDRAKE_BLE_ADVERTISE"
NOTIFY_PREFIX = "LAPDRAKE_BLE_NOTIFY_"


def notify_channel(address: str) -> str:
    """The channel of one peripheral's notifications (its address, letters and digits only)."""
    return NOTIFY_PREFIX + re.sub(r"[^A-Za-z0-9]", "_", address).upper()


def advertisement(address: str, name: str) -> bytes:
    return f"{address}\n{name}".encode()


def parse_advertisement(data: bytes) -> tuple[str, str] | None:
    try:
        address, name = bytes(data).decode().split("\n", 1)
    except (UnicodeDecodeError, ValueError):
        return None
    return address, name


@dataclasses.dataclass(eq=False)
class LcmDevice:
    address: str
    name: str


class LcmBleClient:
    def __init__(self, transport: "LcmBleTransport", device: LcmDevice, disconnected_callback):
        self._transport = transport
        self.device = device
        self._disconnected_callback = disconnected_callback
        self._callback = None
        self._watchdog = None
        self.last_notify_s = None
        self.connected = False

    async def connect(self):
        if not self._transport.advertising(self.device.address):
            raise ConnectionError(f"{self.device.address} did not answer")
        self.connected = True
        self.last_notify_s = self._transport.now()

    async def start_notify(self, characteristic_uuid, callback):
        if not self.connected:
            raise ConnectionError("not connected")
        self._callback = callback
        self._transport.route(self.device.address, self)
        self._watchdog = asyncio.ensure_future(self._watch())

    def _deliver(self, data: bytes):
        if self._callback is not None and self.connected:
            self.last_notify_s = self._transport.now()
            self._callback(self.device, bytearray(data))

    async def _watch(self):
        while self.connected:
            await asyncio.sleep(0.02)
            if self._transport.now() - self.last_notify_s > self._transport.silence_s:
                self._drop()
                self._disconnected_callback(self)
                return

    def _drop(self):
        self.connected = False
        self._callback = None
        self._transport.route(self.device.address, None)

    async def disconnect(self):
        self._drop()
        if self._watchdog is not None:
            self._watchdog.cancel()


class LcmBleTransport:
    """bleak's interface over LCM (see the module docstring). `now`: the station's clock (s), monotonic
    (the HostClock's or FollowedClock's `wall_s`)."""

    def __init__(self, lcm, silence_s: float = 0.5, now=time.monotonic, advertised_within_s: float = 1.0):
        self._lcm = lcm
        self.now, self.silence_s, self._within_s = now, float(silence_s), float(advertised_within_s)
        self._lock = threading.Lock()
        self._seen: dict[str, tuple[str, float]] = {}      # address -> (name, last advertisement)
        self._routes: dict[str, LcmBleClient | None] = {}   # notify channel -> the subscribed client
        # Both subscriptions now, on the caller's thread (a DrakeLcm is not subscribed to from two threads).
        self._subscriptions = [lcm.Subscribe(ADVERTISE_CHANNEL, self._on_advertisement),
                               lcm.SubscribeMultichannel(NOTIFY_PREFIX + ".*", self._on_notify)]
        self.scans = 0

    def _on_advertisement(self, data: bytes):
        parsed = parse_advertisement(data)
        if parsed is not None:
            with self._lock:
                self._seen[parsed[0]] = (parsed[1], self.now())

    def advertising(self, address: str) -> bool:
        with self._lock:
            seen = self._seen.get(address)
        return seen is not None and self.now() - seen[1] <= self._within_s

    def route(self, address: str, client: LcmBleClient | None):
        with self._lock:
            self._routes[notify_channel(address)] = client

    def _on_notify(self, channel: str, data: bytes):
        with self._lock:
            client = self._routes.get(channel)
        if client is not None:
            client._deliver(data)

    async def find_device(self, address: str, name: str, timeout_s: float):
        self.scans += 1
        end = time.monotonic() + timeout_s
        while True:
            with self._lock:
                seen = dict(self._seen)
            for a, (n, _) in seen.items():
                if ((address and a == address) or (not address and n == name)) and self.advertising(a):
                    return LcmDevice(a, n)
            if time.monotonic() >= end:
                return None
            await asyncio.sleep(0.01)

    def make_client(self, device, disconnected_callback):
        return LcmBleClient(self, device, disconnected_callback)
