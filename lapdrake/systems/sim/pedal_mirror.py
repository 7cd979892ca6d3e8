"""PedalMirror: the `pedal` station output in simulation, mirroring the energy actually delivered."""

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lapdrake.contract import TimestampedPedal


class PedalMirror(LeafSystem):
    """Publishes the energy command as the demonstrations' pedal channel, stamped at each change.

    .. pydrake_system::

        name: PedalMirror
        input_ports:
        - energy_command
        output_ports:
        - pedal

    In the operating room the pedal channel mirrors the electrosurgical pedal; in simulation the energy
    that reaches the tissue is the interlock's command, sampled at `period_s` (default 10 ms).
    `pedal` is a contract.TimestampedPedal holding the state and the time of its last change.
    """

    def __init__(self, period_s: float = 0.01):
        super().__init__()
        self.DeclareVectorInputPort("energy_command", 1)
        self._state = self.DeclareAbstractState(AbstractValue.Make(TimestampedPedal()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareAbstractOutputPort(
            "pedal", lambda: AbstractValue.Make(TimestampedPedal()),
            lambda context, output: output.set_value(context.get_abstract_state(self._state).get_value()),
            prerequisites_of_calc={self.abstract_state_ticket(self._state)})

    def _update(self, context, state):
        pressed = bool(self.get_input_port().Eval(context)[0] >= 0.5)
        old = context.get_abstract_state(self._state).get_value()
        if pressed != old.pressed or old.host_time_s == float("-inf"):
            state.get_mutable_abstract_state(self._state).set_value(
                TimestampedPedal(host_time_s=context.get_time(), pressed=pressed))
