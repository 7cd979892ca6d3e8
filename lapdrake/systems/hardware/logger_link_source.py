"""LoggerLinkSource: the BLE loggers' received packets as the station's `{arm}_logger` buffers."""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lapdrake.contract import ARMS, ImmutableValue, LOGGER_CHANNELS, LoggerBuffer, logger_port


@dataclasses.dataclass(frozen=True)
class _State(ImmutableValue):
    buffers: tuple                    # per arm LoggerBuffer
    last_receive_s: tuple = (-np.inf, -np.inf)
    stats: tuple = ({}, {})          # per arm LoggerLink.stats() at the last update


class LoggerLinkSource(LeafSystem):
    """
    .. pydrake_system::

        name: LoggerLinkSource
        output_ports:
        - left_logger
        - right_logger
        - logger_healthy
        - logger_report

    Every `period_s` it drains each arm's lapdrake.logger.ble_link.LoggerLink (filled by the BLE thread,
    never waited for) into that arm's bounded contract.LoggerBuffer (`buffer_s` of samples): host stamps
    are the link's board clock mapped by the lower envelope (never later than receipt), on the diagram's
    clock (the link stamps with the station's HostClock). A packet's ToF or Hall value that does not
    exist yet (before the first range or ADC sample) is left out of that channel. `logger_healthy` is
    [left, right], 1 while the arm's newest packet arrived within `stale_after_s` of `now()` (the
    station clock's wall reading; default the diagram's time); `logger_report` is
    each link's counters (connects, decoded, dropped by reason, reconnect gaps).
    """

    def __init__(self, links: dict, generation: str = "invivo", period_s: float = 0.005,
                 buffer_s: float = 2.0, stale_after_s: float = 0.1, rate_hz: float = 200.0, now=None):
        super().__init__()
        self._links = links
        self._now = now
        self._stale_after_s = float(stale_after_s)
        self._capacity = int(np.ceil(buffer_s * rate_hz)) + 1
        initial = _State(buffers=tuple(LoggerBuffer(generation) for _ in ARMS))
        self._state = self.DeclareAbstractState(AbstractValue.Make(initial))
        ticket = {self.abstract_state_ticket(self._state)}
        for i, arm in enumerate(ARMS):
            self.DeclareAbstractOutputPort(
                logger_port(arm), lambda: AbstractValue.Make(LoggerBuffer(generation)),
                lambda context, output, i=i: output.set_value(self._get(context).buffers[i]),
                prerequisites_of_calc=ticket)
        self._healthy = self.DeclareDiscreteState(2)
        self.DeclareStateOutputPort("logger_healthy", self._healthy)
        self.DeclareAbstractOutputPort("logger_report", lambda: AbstractValue.Make(({}, {})),
                                       lambda context, output: output.set_value(self._get(context).stats),
                                       prerequisites_of_calc=ticket)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)

    def _get(self, context) -> _State:
        return context.get_abstract_state(self._state).get_value()

    def _update(self, context, state):
        t = float(context.get_time())
        s = self._get(context)
        buffers, last, stats, healthy = list(s.buffers), list(s.last_receive_s), [], []
        for i, arm in enumerate(ARMS):
            link = self._links[arm]
            samples = link.drain()
            if samples:
                host = np.array([x.host_s for x in samples])
                board = np.array([x.packet.board_time_s for x in samples])
                imu = np.array([x.packet.imu for x in samples])
                tof = np.array([[x.packet.range_m] for x in samples])
                hall = np.array([x.packet.hall for x in samples])
                values = {"imu": (np.ones(len(samples), bool), imu),
                          "tof": (np.isfinite(tof[:, 0]), tof),
                          "hall": (np.all(np.isfinite(hall), axis=1), hall)}
                channels = {}
                for name in LOGGER_CHANNELS:
                    ok, v = values[name]
                    channels[name] = buffers[i].channels[name].appended(host[ok], board[ok], v[ok], self._capacity)
                buffers[i] = LoggerBuffer(buffers[i].generation, channels)
                last[i] = max(last[i], max(x.receive_s for x in samples))
            stats.append(link.stats())
            now = self._now() if self._now is not None else t
            healthy.append(1.0 if now - last[i] <= self._stale_after_s else 0.0)
        state.get_mutable_abstract_state(self._state).set_value(_State(tuple(buffers), tuple(last), tuple(stats)))
        state.get_mutable_discrete_state(self._healthy).SetFromVector(healthy)
