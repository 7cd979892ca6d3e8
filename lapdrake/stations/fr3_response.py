"""The FR3's command response for the SimStation's `latency_faithful` option, in Drake's own systems.

The paper measured the FR3's response to position commands with swept sines as a pure delay L = 85 ms
plus a first-order lag T = 205 ms, `H(s) = e^(−sL) / (1 + sT)`. Without it the simulated arm follows a
command one interpolator period later, so an executor `j0` tuned in simulation never meets the arm's
real delay. `add_fr3_command_response` puts H in front of an arm's command interpolator:

    position command ─► lag (discrete, exact ZOH: x⁺ = a·x + (1 − a)·(u − q0), a = e^(−h/T))
                     ─► DiscreteTimeDelay (L / h − 1 steps of h) ─► + q0 ─► CommandInterpolator

Both run in deviations from the arm's initial position q0, so their zero initial state is "at q0" and
the arm does not move at the start (Drake's C++ systems take no initial state from Python). The period
h divides L exactly (h ≤ 5 ms: 85 ms = 17 × 5 ms). A non-finite command, which the interpolator alone
would hold over, would stay in the lag's state: the SafetyGovernor in front never emits one.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.primitives import AffineSystem, DiscreteTimeDelay

MAX_PERIOD_S = 0.005


def response_period_s(delay_s: float) -> float:
    """The update period h of the chain: the largest h ≤ 5 ms that divides the delay exactly."""
    return delay_s / max(1, int(np.ceil(delay_s / MAX_PERIOD_S - 1e-9))) if delay_s > 0 else MAX_PERIOD_S


def add_fr3_command_response(builder, name: str, q0, delay_s: float, lag_s: float):
    """Adds `{name}_lag`, `{name}_delay` and `{name}_offset` to `builder`; returns (input port,
    output port): joint position command in, delayed and lagged joint position command out."""
    q0 = np.asarray(q0, float).reshape(-1)
    n = len(q0)
    h = response_period_s(delay_s)
    a = float(np.exp(-h / lag_s)) if lag_s > 0 else 0.0
    eye = np.eye(n)
    lag = builder.AddNamedSystem(f"{name}_lag", AffineSystem(
        A=a * eye, B=(1.0 - a) * eye, f0=-(1.0 - a) * q0, C=eye, D=np.zeros((n, n)), y0=np.zeros(n),
        time_period=h))
    # The delay samples the lag's output at the lag's own update instants, i.e. before that update: one
    # step of h is already spent there, so L / h − 1 buffered steps give exactly L.
    steps = int(round(delay_s / h)) - 1
    offset = builder.AddNamedSystem(f"{name}_offset", AffineSystem(
        A=np.zeros((0, 0)), B=np.zeros((0, n)), f0=np.zeros(0), C=np.zeros((n, 0)), D=eye, y0=q0))
    if steps > 0:
        delay = builder.AddNamedSystem(f"{name}_delay", DiscreteTimeDelay(h, steps, n))
        builder.Connect(lag.get_output_port(), delay.get_input_port())
        builder.Connect(delay.get_output_port(), offset.get_input_port())
    else:
        builder.Connect(lag.get_output_port(), offset.get_input_port())
    return lag.get_input_port(), offset.get_output_port()
