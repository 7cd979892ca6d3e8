"""EnergyTally: how long the electrosurgical unit was energised, and how long with the cutting jaw open."""

import numpy as np
from pydrake.systems.framework import LeafSystem


class EnergyTally(LeafSystem):
    """
    .. pydrake_system::

        name: EnergyTally
        input_ports:
        - energy_state
        - cutting_instrument_state
        output_ports:
        - tally

    Every `period_s` it adds `period_s` to `tally[0]` while `energy_state` ≥ 0.5, and to `tally[1]` while
    also the cutting instrument's true jaw aperture (`cutting_instrument_state[4]`, InstrumentStateSensor)
    is above `jaw_closed_max`: what the tissue received, measured where the energy is delivered (the
    sim-driver's side of the wire; the interlock's own log is on the hardware diagram's side).
    """

    def __init__(self, jaw_closed_max: float, period_s: float = 0.01):
        super().__init__()
        self._jaw_closed_max, self._period_s = float(jaw_closed_max), float(period_s)
        self._energy = self.DeclareVectorInputPort("energy_state", 1)
        self._jaw = self.DeclareVectorInputPort("cutting_instrument_state", 5)
        self._x = self.DeclareDiscreteState(2)
        self.DeclareStateOutputPort("tally", self._x)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)

    def _update(self, context, state):
        x = np.array(context.get_discrete_state(self._x).value())
        if float(self._energy.Eval(context)[0]) >= 0.5:
            x[0] += self._period_s
            if float(self._jaw.Eval(context)[4]) > self._jaw_closed_max:
                x[1] += self._period_s
        state.get_mutable_vector(self._x).SetFromVector(x)
