"""InstrumentLoggerModel: the Drake system publishes what the offline firmware model produces."""

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from lapdrake.contract import LOGGER_CHANNELS, LoggerBuffer
from lapdrake.logger import firmware
from lapdrake.systems.sim.instrument_logger_model import InstrumentLoggerModel

T = np.arange(0.0, 4.0, 0.005)
X = np.vstack([0.3 * np.sin(2 * T), 0.6 + 0.1 * np.sin(3 * T), 0.1 * np.sin(T),
               0.12 + 0.02 * np.sin(2.5 * T), 0.5 + 0.3 * np.sin(4 * T)])


def _simulate(generation, until, seed=3, buffer_duration_s=2.0):
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(T, X)))
    model = builder.AddSystem(InstrumentLoggerModel(generation, seed=seed,
                                                    buffer_duration_s=buffer_duration_s))
    builder.Connect(source.get_output_port(), model.get_input_port())
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(until)
    context = model.GetMyContextFromRoot(simulator.get_context())
    return model, context


def test_ports_are_the_contract():
    model = InstrumentLoggerModel("exvivo")
    assert model.get_input_port().get_name() == "instrument_state"
    assert model.get_input_port().size() == 5
    assert model.GetOutputPort("logger").get_name() == "logger"
    context = model.CreateDefaultContext()
    model.get_input_port().FixValue(context, X[:, 0])
    buffer = model.GetOutputPort("logger").Eval(context)
    assert isinstance(buffer, LoggerBuffer) and buffer.generation == "exvivo"
    assert set(buffer.channels) == set(LOGGER_CHANNELS) and all(len(c) == 0 for c in buffer.channels.values())


def test_buffer_matches_the_offline_firmware_with_the_same_seed():
    model, context = _simulate("invivo", 3.0, buffer_duration_s=10.0)
    buffer = model.GetOutputPort("logger").Eval(context)
    _, packets = firmware.advance(model.params, firmware.initial_state(model.params, 3, 0.0),
                                  firmware.Truth(T, *X), 3.0)
    offline = packets.samples()
    for name in LOGGER_CHANNELS:
        online = buffer.channels[name]
        # Only packets that have arrived by t = 3 s are in the buffer; the offline run has them all.
        arrived = offline[name].host_time_s <= 3.0
        assert np.array_equal(online.board_time_s, offline[name].board_time_s[arrived])
        assert np.allclose(online.values, offline[name].values[arrived])
        assert np.all(online.host_time_s <= 3.0)


def test_buffer_keeps_only_the_newest_two_seconds():
    model, context = _simulate("exvivo", 3.5)
    imu = model.GetOutputPort("logger").Eval(context).channels["imu"]
    span = imu.host_time_s[-1] - imu.host_time_s[0]
    assert 1.9 < span <= 2.0 + 1 / model.params.link.rate_hz
    assert len(imu) <= 2.0 * model.params.link.rate_hz + 1


def test_state_lives_in_the_context():
    model, context = _simulate("exvivo", 1.0)
    fresh = model.CreateDefaultContext()
    model.get_input_port().FixValue(fresh, X[:, 0])
    assert len(model.GetOutputPort("logger").Eval(fresh).channels["imu"]) == 0
    assert len(model.GetOutputPort("logger").Eval(context).channels["imu"]) > 50
