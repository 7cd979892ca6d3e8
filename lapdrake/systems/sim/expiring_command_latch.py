"""ExpiringCommandLatch: the sim-driver's side of command expiry, as drake-franka-driver does it."""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem
from lapdrake.contract import ImmutableValue


@dataclasses.dataclass(frozen=True)
class LatchReport(ImmutableValue):
    last_utime: int = 0
    last_count: int = 0             # the tap's count of the newest message taken (accepted or expired)
    skipped: int = 0                # messages passed over to catch up with a backlog (in_order)
    accepted: int = 0
    expired: int = 0
    accepted_s: float = -np.inf     # diagram time of the newest accepted command
    ages_s: tuple = ()              # diagram time − utime of the last accepted commands (last 2000)


class ExpiringCommandLatch(LeafSystem):
    """
    .. pydrake_system::

        name: ExpiringCommandLatch
        input_ports:
        - value (optional)
        output_ports:
        - command
        - report

    `tap` (lapdrake.hardware.lcm_tap.LcmTap) holds the newest command message on one channel. Every
    `period_s` a message with a new `utime` is accepted only if its utime lies within `expire_sec` of
    this diagram's time (the sim-driver's clock, which it publishes and the hardware diagram follows),
    as drake-franka-driver drops a command older than `--expire_sec` on its wall clock; an expired one
    is dropped and `command` keeps the last accepted value (before any, `initial`). The value of an
    accepted message is the `value` input (e.g. PandaCommandReceiver's `position`, decoded from the same
    message) or, with `extract`, `extract(message)`. With `fallback_after_s`, `command` returns to
    `initial` once no command has been accepted for that long (the energy command: off unless renewed).
    `report` counts accepted and expired messages and keeps their ages.

    `in_order` (with `extract`, and a tap that keeps a few messages: `LcmTap(keep=...)`): each period
    takes the *oldest* message not yet taken instead of the newest, so two commands that arrive between
    two samples (a burst: the hardware diagram advanced two command periods at once, or the bus
    delivered late) are applied one period apart instead of the older being skipped and the arm then
    holding for a period — drake-franka-driver sees every message at 1 kHz and skips none, and a skipped
    command made the sim-driver's arm stop and jump (the RCM spikes of issue 24, benchmarks/
    trace_wire_rcm.py). A backlog of more than `max_backlog` messages is caught up by taking the newest
    (`skipped` counts what was passed over), so a lag never builds up.
    """

    def __init__(self, tap, size: int, initial, expire_sec: float = 0.1, period_s: float = 0.01,
                 extract=None, fallback_after_s: float | None = None, in_order: bool = False,
                 max_backlog: int = 2):
        super().__init__()
        if in_order and extract is None:
            raise ValueError("in_order needs `extract`: the value input decodes only the newest message")
        self._in_order, self._max_backlog = bool(in_order), int(max_backlog)
        self._tap, self._extract = tap, extract
        self._expire_s = float(expire_sec)
        self._initial = np.asarray(initial, float).reshape(size)
        self._fallback_s = fallback_after_s
        self._value = None if extract is not None else self.DeclareVectorInputPort("value", size)
        self._x = self.DeclareDiscreteState(self._initial.copy())
        self._report = self.DeclareAbstractState(AbstractValue.Make(LatchReport()))
        self.DeclareStateOutputPort("command", self._x)
        self.DeclareStateOutputPort("report", self._report)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)

    def _update(self, context, state):
        t = float(context.get_time())
        r: LatchReport = context.get_abstract_state(self._report).get_value()
        x = np.array(context.get_discrete_state(self._x).value())
        skipped = 0
        if self._in_order:
            pending = self._tap.since(r.last_count)
            if len(pending) > self._max_backlog:
                skipped, pending = len(pending) - 1, pending[-1:]
            newest = pending[0] if pending else None
        else:
            newest = self._tap.newest()
        msg = newest[2] if newest is not None else None
        if newest is not None:
            r = dataclasses.replace(r, last_count=int(newest[0]), skipped=r.skipped + skipped)
        if msg is not None and msg.utime != r.last_utime and msg.utime != 0:
            age = t - msg.utime * 1e-6
            value = (np.asarray(self._extract(msg), float) if self._extract is not None
                     else np.asarray(self._value.Eval(context), float))
            if abs(age) <= self._expire_s and value.shape == x.shape and np.all(np.isfinite(value)):
                x = value
                r = dataclasses.replace(r, last_utime=int(msg.utime), accepted=r.accepted + 1, accepted_s=t,
                                        ages_s=(r.ages_s + (age,))[-2000:])
            else:
                r = dataclasses.replace(r, last_utime=int(msg.utime), expired=r.expired + 1)
        if self._fallback_s is not None and t - r.accepted_s > self._fallback_s:
            x = self._initial.copy()
        state.get_mutable_discrete_state(self._x).SetFromVector(x)
        state.get_mutable_abstract_state(self._report).set_value(r)
