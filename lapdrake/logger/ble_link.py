"""The loggers over BLE on the host: one asyncio thread, one connection loop per logger (docs/design.md §8).

The transport is an interface at bleak's own level, so the same loop runs on a real adapter
(`BleakTransport`, bleak's `BleakScanner` / `BleakClient`) and on these machines, which have none
(`lapdrake.logger.ble_fake.FakeBleTransport`, the firmware model's packets through the same bytes):

- `find_device(address, name, timeout_s)` → a device (bleak: `BLEDevice`) or None: scan by address when
  the scenario gives one, else by advertised name;
- `make_client(device, disconnected_callback)` → a client with `await connect()`,
  `await start_notify(characteristic_uuid, callback(sender, data))`, `await disconnect()`.

Each logger's loop (`LoggerLink.run`): find → new client → connect → subscribe → wait for the
disconnect event → back off (doubling, capped) → find again. After an unsolicited disconnect BlueZ may
forget the device, so every reconnect scans for it again and makes a fresh client; bleak calls
`disconnected_callback` synchronously, so it only sets an `asyncio.Event`. The notification callback
stamps host time first thing (the earliest receive point on the host), decodes the packet
(lapdrake.logger.ble_packet, in the layout of the logger's firmware description — LinkParams.layout,
lapdrake.logger.firmware_description — whose notify characteristic it subscribes to; bad and duplicated
packets are counted, never raised), maps the board clock
to host time by the lower envelope of recent (board, receive) stamps (lapdrake.logger.clock, refit
every `refit_every` packets; a mapped stamp is never later than its receive stamp) and appends the
sample to a bounded queue that the station drains without blocking (`drain`). The gap of every
reconnect (last packet before the loss → first after) is kept in `gaps_s`.
"""

from __future__ import annotations

import asyncio
import collections
import dataclasses
import threading
import time
from typing import Callable, Protocol

import numpy as np

from lapdrake.logger.ble_packet import DROP_REASONS, LoggerPacket, PacketDecoder
from lapdrake.logger.clock import lower_envelope_fit

# lapdrake's own firmware's notify characteristic (diagrams/logger_firmware_lapdrake_v1.yaml says so too).
DEFAULT_CHARACTERISTIC_UUID = "6e400003-b5a3-f393-e0a9-e50e24dcca9e"


class BleClient(Protocol):
    async def connect(self) -> None: ...
    async def start_notify(self, characteristic_uuid: str, callback) -> None: ...
    async def disconnect(self) -> None: ...


class BleTransport(Protocol):
    async def find_device(self, address: str, name: str, timeout_s: float): ...
    def make_client(self, device, disconnected_callback: Callable) -> BleClient: ...


class BleakTransport:
    """The real adapter through bleak (imported only when used: tests never touch it). `service_uuid`:
    the firmware's GATT service; scanning by name then takes only a device that advertises it (or
    advertises no service list at all)."""

    def __init__(self, service_uuid: str = ""):
        self.service_uuid = service_uuid.lower()

    async def find_device(self, address: str, name: str, timeout_s: float):
        from bleak import BleakScanner
        if address:
            return await BleakScanner.find_device_by_address(address, timeout=timeout_s)
        if not self.service_uuid:
            return await BleakScanner.find_device_by_name(name, timeout=timeout_s)
        return await BleakScanner.find_device_by_filter(
            lambda device, adv: (adv.local_name or device.name) == name and
            (not adv.service_uuids or self.service_uuid in [u.lower() for u in adv.service_uuids]),
            timeout=timeout_s)

    def make_client(self, device, disconnected_callback):
        from bleak import BleakClient
        return BleakClient(device, disconnected_callback=disconnected_callback)


@dataclasses.dataclass(frozen=True)
class LinkSample:
    """One received packet: receive stamp and mapped stamp (host clock, s) and the packet."""

    receive_s: float
    host_s: float
    packet: LoggerPacket


@dataclasses.dataclass
class LinkParams:
    address: str = ""
    name: str = ""
    characteristic_uuid: str = ""   # "": the firmware description's
    layout: object = None           # firmware_description.PacketLayout; None: lapdrake's own firmware
    scan_timeout_s: float = 5.0
    backoff_initial_s: float = 0.1
    backoff_max_s: float = 2.0
    queue_size: int = 4000          # 20 s at 200 Hz: the station drains every few ms
    clock_window: int = 2000        # (board, receive) pairs the lower envelope is fitted to
    refit_every: int = 100
    min_fit_points: int = 20


class LoggerLink:
    """One logger's connection loop and its thread-safe output queue (see the module docstring)."""

    def __init__(self, params: LinkParams, transport: BleTransport, clock: Callable[[], float]):
        if not (params.address or params.name):
            raise ValueError("a BLE logger needs an address or a name to scan for")
        self.params = params
        self._transport = transport
        self._clock = clock
        self.decoder = PacketDecoder(params.layout)
        self.characteristic_uuid = params.characteristic_uuid or self.decoder.layout.firmware.characteristic_uuid
        self._queue: collections.deque = collections.deque(maxlen=params.queue_size)
        self._lock = threading.Lock()
        self.connected = False
        self.connects = 0
        self.overflowed = 0
        self.gaps_s: list[float] = []
        self.last_error = ""
        self.callback_errors = 0
        self._lost_at_s: float | None = None
        self._last_receive_s = -np.inf
        self._board = collections.deque(maxlen=params.clock_window)
        self._receive = collections.deque(maxlen=params.clock_window)
        self._since_fit = 0
        self._map = None

    # -- what the station reads (any thread) --
    def drain(self) -> list[LinkSample]:
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
        return out

    def stats(self) -> dict:
        return {"connected": self.connected, "connects": self.connects, "accepted": self.decoder.accepted,
                "dropped": dict(self.decoder.dropped), "overflowed": self.overflowed,
                "gaps_s": list(self.gaps_s), "last_error": self.last_error,
                "callback_errors": self.callback_errors,
                "clock_drift_ppm": None if self._map is None else self._map.drift_ppm}

    # -- the BLE thread --
    def _on_notify(self, sender, data):
        receive_s = self._clock()  # first: the earliest receive point on the host
        try:
            packet = self.decoder.decode(data)
            if packet is None:
                return
            if self._lost_at_s is not None:
                self.gaps_s.append(receive_s - self._last_receive_s)
                self._lost_at_s = None
            self._last_receive_s = receive_s
            host_s = self._map_clock(packet.board_time_s, receive_s)
            with self._lock:
                if len(self._queue) == self._queue.maxlen:
                    self.overflowed += 1
                self._queue.append(LinkSample(receive_s, host_s, packet))
        except Exception as e:  # noqa: BLE001 — nothing may escape into bleak's callback
            self.callback_errors += 1
            self.last_error = f"notification: {type(e).__name__}: {e}"

    def _map_clock(self, board_s: float, receive_s: float) -> float:
        p = self.params
        if self._board and (board_s < self._board[-1] - 1.0 or
                            (self._map is not None and self._map.to_host(board_s) > receive_s + 0.05)):
            self._board.clear(), self._receive.clear()  # the board rebooted: a new clock
            self._map = None
        self._board.append(board_s)
        self._receive.append(receive_s)
        self._since_fit += 1
        if len(self._board) >= p.min_fit_points and (self._map is None or self._since_fit >= p.refit_every):
            try:
                self._map = lower_envelope_fit(np.array(self._board), np.array(self._receive))
                self._since_fit = 0
            except (ValueError, RuntimeError) as e:
                self.last_error = f"clock fit: {e}"
        if self._map is None:
            return receive_s
        return float(min(self._map.to_host(board_s), receive_s))

    async def run(self, stop: asyncio.Event):
        p = self.params
        backoff = p.backoff_initial_s
        while not stop.is_set():
            lost = asyncio.Event()
            client = None
            try:
                device = await self._transport.find_device(p.address, p.name, p.scan_timeout_s)
                if device is None:
                    raise ConnectionError(f"logger {p.address or p.name} not found")
                client = self._transport.make_client(device, lambda _client: lost.set())
                await client.connect()
                await client.start_notify(self.characteristic_uuid, self._on_notify)
                self.connected = True
                self.connects += 1
                backoff = p.backoff_initial_s
                stop_task = asyncio.ensure_future(stop.wait())
                lost_task = asyncio.ensure_future(lost.wait())
                await asyncio.wait({stop_task, lost_task}, return_when=asyncio.FIRST_COMPLETED)
                stop_task.cancel(), lost_task.cancel()
            except Exception as e:  # noqa: BLE001 — a failed attempt is retried, never fatal
                self.last_error = f"{type(e).__name__}: {e}"
            finally:
                if self.connected:
                    self._lost_at_s = self._clock()
                self.connected = False
            if stop.is_set():
                if client is not None:
                    try:
                        await client.disconnect()
                    except Exception:  # noqa: BLE001
                        pass
                return
            await asyncio.sleep(backoff)
            backoff = min(2 * backoff, p.backoff_max_s)


class BleLoggerThread:
    """Runs every LoggerLink on one asyncio event loop in one daemon thread."""

    def __init__(self, links: dict):
        self.links = links
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None
        self._started = threading.Event()

    def start(self):
        self._thread = threading.Thread(target=self._main, name="lapdrake-ble", daemon=True)
        self._thread.start()
        self._started.wait(5.0)
        return self

    def _main(self):
        self._loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self._loop)
        self._stop = asyncio.Event()
        self._started.set()
        self._loop.run_until_complete(asyncio.gather(*(link.run(self._stop) for link in self.links.values())))
        self._loop.close()

    def call(self, fn, *args):
        """Runs fn(*args) on the BLE thread's loop (e.g. a fake peripheral's fault injection)."""
        self._loop.call_soon_threadsafe(fn, *args)

    def stop(self, timeout_s: float = 5.0):
        if self._loop is not None and self._thread is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(timeout_s)


def wait_until(predicate, timeout_s: float, poll_s: float = 0.01) -> bool:
    """Polls predicate() until true or timeout (a helper for start-up checks and tests)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll_s)
    return bool(predicate())


__all__ = ["BleClient", "BleTransport", "BleakTransport", "BleLoggerThread", "DROP_REASONS", "LinkParams",
           "LinkSample", "LoggerLink", "wait_until"]
