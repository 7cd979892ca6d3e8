"""LoggerJawAperture: the measured jaw aperture, read from an instrument logger's Hall channel."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from lapdrake.contract import LOGGER_CHANNELS, LoggerBuffer

_APERTURE = LOGGER_CHANNELS["hall"].index("aperture")


class LoggerJawAperture(LeafSystem):
    """The newest Hall-channel jaw aperture in a `{arm}_logger` buffer: what a station can measure.

    .. pydrake_system::

        name: LoggerJawAperture
        input_ports:
        - logger
        output_ports:
        - aperture

    `aperture` (BasicVector(1), 0 closed … 1 open) is the aperture of the newest Hall sample, NaN while
    the buffer holds none (a consumer must treat that as unknown: the energy interlock reads it as open).
    This is what exists on hardware, in replay and in simulation alike, unlike the simulator's
    ground-truth jaw state; it lags the jaw by the Hall channel's latency (docs/design.md §3). Direct feedthrough,
    no state.
    """

    def __init__(self):
        super().__init__()
        self._logger = self.DeclareAbstractInputPort("logger", AbstractValue.Make(LoggerBuffer()))
        self.DeclareVectorOutputPort("aperture", 1, self._calc, prerequisites_of_calc={self._logger.ticket()})

    def _calc(self, context, output: BasicVector):
        hall = self._logger.Eval(context).channels["hall"]
        output.SetAtIndex(0, float(hall.values[-1, _APERTURE]) if len(hall) else np.nan)
