"""InstrumentLoggerModel: the simulated instrument-state logger of one arm (docs/design.md §3)."""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lapdrake.contract import ImmutableValue, LOGGER_CHANNELS, LoggerBuffer
from lapdrake.logger import firmware
from lapdrake.logger.params import LoggerParams, load_logger_params


@dataclasses.dataclass(frozen=True)
class _ModelState(ImmutableValue):
    """The whole abstract state: firmware and link, recent truth, packets in flight, the host buffer."""

    firmware: firmware.FirmwareState
    truth: firmware.Truth
    in_flight: firmware.Packets
    buffer: LoggerBuffer
    arrived: tuple = ()   # (update time, sequence numbers, firmware.Packets) that reached the host then


def _concatenate(a: firmware.Packets, b: firmware.Packets) -> firmware.Packets:
    return firmware.Packets(*[np.concatenate([getattr(a, f.name), getattr(b, f.name)])
                              for f in dataclasses.fields(firmware.Packets)])


def _take(p: firmware.Packets, mask) -> firmware.Packets:
    return firmware.Packets(*[getattr(p, f.name)[mask] for f in dataclasses.fields(firmware.Packets)])


_EMPTY_PACKETS = firmware.empty_packets()


class InstrumentLoggerModel(LeafSystem):
    """The logger on one instrument: IMU, ToF and Hall sensors, their firmware, the link and host stamps.

    .. pydrake_system::

        name: InstrumentLoggerModel
        input_ports:
        - instrument_state
        - episode_seed (optional)
        output_ports:
        - logger
        - arrived_packets

    `instrument_state` is the true [roll, depression, heading, depth_m, jaw_aperture] of the instrument
    (trocar coordinates about its trocar, jaw 0..1; InstrumentStateSensor). `logger` is the
    contract.LoggerBuffer a station publishes as `{arm}_logger`: per channel ("imu", "tof", "hall") the
    samples that have *arrived at the host* by the context time, with host and board stamps, the newest
    `buffer_duration_s` of them.

    A periodic unrestricted update at `update_period_s` (default 5 ms, the 200 Hz Hall ADC rate) samples
    the input into a short truth history and runs `lapdrake.logger.firmware.advance` over the firmware
    events since the last update: the main loop, ToF ranging and its filter, IMU reports, ADC samples and
    the link. So every latency (ToF filter lag, jaw averaging, IMU fusion, link) emerges from the firmware
    model exactly as in the offline `simulate_logger`; noise is a function of the seed and the event
    index, so the same seed gives the same samples in both. Packets whose host arrival lies after the
    context time wait in the state until it comes. Everything lives in one abstract state value; the
    output depends on that state only. `arrived_packets` is (update time, sequence numbers,
    firmware.Packets) of the packets that reached the host in the newest update (a sequence number counts
    main-loop iterations from the firmware's first): what a simulated BLE peripheral sends as
    notifications (SimulatedLoggerPeripheral, the sim-driver's).

    The noise seed is part of that state: `seed` by default, or, when `seed_stream` is given and
    `episode_seed` (a uniform draw in [0, 1): a RandomSource that `Diagram.SetRandomContext` reseeds) is
    connected, `int(episode_seed · 2³¹) · 2 + seed_stream`, set at initialization (one built diagram,
    many seeded episodes).
    """

    def __init__(self, params: LoggerParams | str = "invivo", seed: int = 0,
                 buffer_duration_s: float = 2.0, update_period_s: float = 0.005,
                 start_time_s: float = 0.0, seed_stream: int | None = None):
        super().__init__()
        if isinstance(params, str):
            params = load_logger_params(generation=params)
        self._params = params
        self._update_period_s = float(update_period_s)
        self._capacity = int(np.ceil(buffer_duration_s * params.link.rate_hz)) + 1
        self._history_s = firmware.lookback_s(params) + 2 * update_period_s
        initial = _ModelState(
            firmware=firmware.initial_state(params, seed, start_time_s),
            truth=firmware.Truth.empty(),
            in_flight=firmware.empty_packets(),
            buffer=LoggerBuffer(generation=params.generation))
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(initial))
        self.DeclareVectorInputPort("instrument_state", 5)
        self._start_time_s, self._seed_stream, self._seed = float(start_time_s), seed_stream, None
        if seed_stream is not None:
            self._seed = self.DeclareVectorInputPort("episode_seed", 1)
            self.DeclareInitializationUnrestrictedUpdateEvent(self._reseed)
        self.DeclareAbstractOutputPort(
            "logger", lambda: AbstractValue.Make(LoggerBuffer(generation=params.generation)),
            self._calc_logger, prerequisites_of_calc={self.abstract_state_ticket(self._state_index)})
        self.DeclareAbstractOutputPort(
            "arrived_packets", lambda: AbstractValue.Make((-np.inf, np.zeros(0, np.int64), firmware.empty_packets())),
            self._calc_arrived, prerequisites_of_calc={self.abstract_state_ticket(self._state_index)})
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._update_period_s, 0.0, self._update)

    @property
    def params(self) -> LoggerParams:
        return self._params

    def _reseed(self, context, state):
        if not self._seed.HasValue(context):
            return
        seed = int(self._seed.Eval(context)[0] * 2**31) * 2 + self._seed_stream
        s: _ModelState = context.get_abstract_state(self._state_index).get_value()
        state.get_mutable_abstract_state(self._state_index).set_value(dataclasses.replace(
            s, firmware=firmware.initial_state(self._params, seed, self._start_time_s)))

    def _update(self, context, state):
        s: _ModelState = context.get_abstract_state(self._state_index).get_value()
        now = context.get_time()
        x = self.get_input_port(0).Eval(context)
        truth = s.truth.appended(now, x, self._history_s)
        fw, packets = firmware.advance(self._params, s.firmware, truth, now)
        # Most updates send one packet or none and deliver one or none: skip the empty array work.
        in_flight = _concatenate(s.in_flight, packets) if len(packets) else s.in_flight
        arrived = in_flight.host_s <= now
        buffer = s.buffer
        delivered = ()
        if arrived.any():
            everything = bool(arrived.all())
            packets = in_flight if everything else _take(in_flight, arrived)
            seq = np.round((packets.board_s - fw.tick0_board_s) * self._params.link.rate_hz).astype(np.int64)
            delivered = (float(now), seq, packets)
            new = packets.samples()
            buffer = LoggerBuffer(generation=buffer.generation, channels={
                name: buffer.channels[name].appended(new[name].host_time_s, new[name].board_time_s,
                                                     new[name].values, self._capacity)
                for name in LOGGER_CHANNELS})
            in_flight = _EMPTY_PACKETS if everything else _take(in_flight, ~arrived)
        state.get_mutable_abstract_state(self._state_index).set_value(
            _ModelState(fw, truth, in_flight, buffer, delivered))

    def _calc_logger(self, context, output):
        output.set_value(context.get_abstract_state(self._state_index).get_value().buffer)

    def _calc_arrived(self, context, output):
        arrived = context.get_abstract_state(self._state_index).get_value().arrived
        output.set_value(arrived if arrived else (-np.inf, np.zeros(0, np.int64), firmware.empty_packets()))
