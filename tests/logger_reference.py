"""The reference run of InstrumentLoggerModel that tests/test_logger_model_reference.py compares against.

    python tests/logger_reference.py     # rewrites tests/data/logger_model_reference.npz

The arrays were written by the logger model as of 0f4e03c (before the per-update fast path), so a change
that makes the model cheaper must reproduce them: every packet that reached the host (the
`arrived_packets` port at every update) and the `logger` buffer every 0.5 s, for both generations.
"""

from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from lapdrake.contract import LOGGER_CHANNELS
from lapdrake.systems.sim.instrument_logger_model import InstrumentLoggerModel

REFERENCE = Path(__file__).parent / "data" / "logger_model_reference.npz"
GENERATIONS = ("invivo", "exvivo")
DURATION_S = 3.0
_T = np.arange(0.0, 4.0, 0.005)
# Roll sweeps across ±π (the unwrapping), the jaw opens and closes, depth and angles move.
_X = np.vstack([2.0 * np.pi * np.sin(0.7 * _T) + 0.3 * np.sin(9 * _T), 0.6 + 0.1 * np.sin(3 * _T),
                0.1 * np.sin(_T), 0.12 + 0.02 * np.sin(2.5 * _T), 0.5 + 0.5 * np.sin(4 * _T)])


def run(generation: str, seed: int = 5) -> dict:
    """{key: array} of one run: arrived packets concatenated over all updates, and buffer snapshots."""
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.CubicShapePreserving(_T, _X)))
    model = builder.AddSystem(InstrumentLoggerModel(generation, seed=seed))
    builder.Connect(source.get_output_port(), model.GetInputPort("instrument_state"))
    simulator = Simulator(builder.Build())
    context = model.GetMyContextFromRoot(simulator.get_context())
    period = 0.005
    arrived = {k: [] for k in ("update_s", "seq", "host_s", "board_s", "imu", "tof", "hall")}
    out = {}
    last = -np.inf
    for k in range(int(round(DURATION_S / period)) + 1):
        simulator.AdvanceTo(k * period + period / 2)  # just after the update at k · period
        t_update, seq, packets = model.GetOutputPort("arrived_packets").Eval(context)
        if t_update > last:
            last = t_update
            arrived["update_s"].append(np.full(len(seq), t_update))
            arrived["seq"].append(seq)
            for name in ("host_s", "board_s", "imu", "tof", "hall"):
                arrived[name].append(getattr(packets, name))
        if k % 100 == 0:
            buffer = model.GetOutputPort("logger").Eval(context)
            for name in LOGGER_CHANNELS:
                c = buffer.channels[name]
                for field in ("host_time_s", "board_time_s", "values"):
                    out[f"buffer_{k}_{name}_{field}"] = getattr(c, field)
    out.update({f"arrived_{k}": np.concatenate(v) for k, v in arrived.items()})
    return out


def main():
    arrays = {f"{g}/{k}": v for g in GENERATIONS for k, v in run(g).items()}
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(REFERENCE, **arrays)
    print(f"wrote {REFERENCE}: {len(arrays)} arrays")


if __name__ == "__main__":
    main()
