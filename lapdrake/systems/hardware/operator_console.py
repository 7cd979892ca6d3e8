"""OperatorConsole: the console's keys as the station's `pedal`, `operator_enable` and operator state."""

from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from lapdrake.contract import OPERATOR_ENABLE, PEDAL, TimestampedPedal
from lapdrake.hardware.operator_input import OperatorState


class OperatorConsole(LeafSystem):
    """
    .. pydrake_system::

        name: OperatorConsole
        output_ports:
        - pedal
        - operator_enable
        - operator

    Every `period_s` it samples a lapdrake.hardware.operator_input.OperatorInput (keyboard or foot
    switch presented as keys) at the diagram's time: `operator_enable` is 1 while the dead-man key is
    held (and no e-stop), `pedal` the energy pedal with the time of its last change, `operator` the whole
    OperatorState (key switch, take-over, e-stop, phase presses) for the HardwareCommandGate.
    """

    def __init__(self, source, period_s: float = 0.01):
        super().__init__()
        self._source = source
        self._state = self.DeclareAbstractState(AbstractValue.Make(OperatorState()))
        ticket = {self.abstract_state_ticket(self._state)}

        def get(context) -> OperatorState:
            return context.get_abstract_state(self._state).get_value()

        self.DeclareAbstractOutputPort(
            PEDAL, lambda: AbstractValue.Make(TimestampedPedal()),
            lambda c, o: o.set_value(TimestampedPedal(get(c).pedal_changed_s, get(c).pedal)),
            prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort(OPERATOR_ENABLE, 1, lambda c, o: o.SetAtIndex(0, float(get(c).operator_enable)),
                                     prerequisites_of_calc=ticket)
        self.DeclareStateOutputPort("operator", self._state)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._update)

    def _update(self, context, state):
        state.get_mutable_abstract_state(self._state).set_value(self._source.state(float(context.get_time())))
