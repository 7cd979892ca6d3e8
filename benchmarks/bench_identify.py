"""Timing of the logger model and latency identification (run: python benchmarks/bench_identify.py).

Also usable with pytest-benchmark (`pytest benchmarks/bench_identify.py`) where it is installed.
"""

import time

import numpy as np

from lapdrake.logger.firmware import simulate_logger
from lapdrake.logger.identification import identify_logger
from lapdrake.logger.params import load_logger_params
from lapdrake.logger.protocol import swept_sine_ground_truth


def _logger_run(generation="exvivo"):
    t, c, j = swept_sine_ground_truth(generation, 0)
    params = load_logger_params(generation=generation)
    return simulate_logger(t, *c.T, j, params, np.random.default_rng(0))


def _drake_logger_second(generation="invivo"):
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from lapdrake.systems.sim.instrument_logger_model import InstrumentLoggerModel
    builder = DiagramBuilder()
    src = builder.AddSystem(ConstantVectorSource([0.1, 0.6, 0.0, 0.12, 0.5]))
    model = builder.AddSystem(InstrumentLoggerModel(generation))
    builder.Connect(src.get_output_port(), model.get_input_port())
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(1.0)


def test_bench_simulate_logger(benchmark):
    benchmark(_logger_run)


def test_bench_identify_kinematic(benchmark):
    benchmark.pedantic(identify_logger, args=("exvivo", 0), rounds=1, iterations=1)


def test_bench_drake_logger_one_second(benchmark):
    benchmark(_drake_logger_second)


if __name__ == "__main__":
    for name, fn in [("simulate_logger, 98 s sweep", _logger_run),
                     ("InstrumentLoggerModel, 1 simulated s", _drake_logger_second),
                     ("identify_logger exvivo (kinematic truth, endoscope)", lambda: identify_logger("exvivo", 0))]:
        t0 = time.perf_counter()
        fn()
        print(f"{name}: {time.perf_counter() - t0:.2f} s")
