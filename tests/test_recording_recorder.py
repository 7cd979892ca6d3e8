"""McapRecorder in a diagram: only connected inputs are recorded, each logger sample exactly once."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource

from lapdrake import contract
from lapdrake.recording import mcap_reader
from lapdrake.systems.control.energy_interlock import InterlockDecision
from lapdrake.systems.mcap_recorder import McapRecorder

LOGGER_PERIOD_S = 0.005  # 200 Hz, the in-vivo Hall rate.
CAMERA_PERIOD_S = 0.05  # 20 Hz camera under a 30 Hz recorder: frames must not be written twice.


class _LoggerSource(LeafSystem):
    """A LoggerBuffer holding the newest 8 Hall samples taken every 5 ms up to now (host = k·5 ms)."""

    def __init__(self):
        LeafSystem.__init__(self)
        self.DeclareAbstractOutputPort("buffer", lambda: AbstractValue.Make(contract.LoggerBuffer()),
                                       self._calc, prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, output):
        n = int(math.floor(context.get_time() / LOGGER_PERIOD_S + 1e-9)) + 1
        k = np.arange(max(n - 8, 0), n)
        hall = contract.LoggerChannelSamples(k * LOGGER_PERIOD_S, 100.0 + k * LOGGER_PERIOD_S,
                                             np.stack([k * 0.001, k * 1.0], axis=1))
        channels = dict(contract.LoggerBuffer().channels, hall=hall)
        output.set_value(contract.LoggerBuffer("invivo", channels))


class _CameraSource(LeafSystem):
    def __init__(self):
        LeafSystem.__init__(self)
        self.DeclareAbstractOutputPort("image", lambda: AbstractValue.Make(contract.TimestampedImage()),
                                       self._calc, prerequisites_of_calc={self.time_ticket()})

    def _calc(self, context, output):
        index = int(math.floor(context.get_time() / CAMERA_PERIOD_S + 1e-9))
        rgb = np.full((contract.IMAGE_HEIGHT, contract.IMAGE_WIDTH, 3), 10 * index % 256, np.uint8)
        output.set_value(contract.TimestampedImage(index * CAMERA_PERIOD_S, rgb, index))


def _record(path, duration_s=0.3):
    builder = DiagramBuilder()
    recorder = builder.AddSystem(McapRecorder(path, stage_names=("grasped", "lifted", "cut")))
    state = np.r_[np.linspace(-0.5, 0.5, 7), np.full(7, np.nan)]
    src = builder.AddSystem(ConstantVectorSource(state))
    builder.Connect(src.get_output_port(), recorder.GetInputPort("left_robot_state"))
    pose = builder.AddSystem(ConstantValueSource(AbstractValue.Make(RigidTransform([0.1, 0.2, 0.3]))))
    builder.Connect(pose.get_output_port(), recorder.GetInputPort("right_tip_pose"))
    jaw = builder.AddSystem(ConstantVectorSource([0.25]))
    builder.Connect(jaw.get_output_port(), recorder.GetInputPort("right_jaw_command"))
    logger = builder.AddSystem(_LoggerSource())
    builder.Connect(logger.get_output_port(), recorder.GetInputPort("right_logger"))
    camera = builder.AddSystem(_CameraSource())
    builder.Connect(camera.get_output_port(), recorder.GetInputPort("endoscope_image"))
    command = builder.AddSystem(ConstantVectorSource([0.0]))
    builder.Connect(command.get_output_port(), recorder.GetInputPort("energy_command"))
    decision = builder.AddSystem(ConstantValueSource(AbstractValue.Make(
        InterlockDecision(0.1, False, "JAW_OPEN"))))
    builder.Connect(decision.get_output_port(), recorder.GetInputPort("energy_decision"))
    stages = builder.AddSystem(ConstantVectorSource([1.0, 0.0, 0.0]))
    builder.Connect(stages.get_output_port(), recorder.GetInputPort("stages"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(duration_s)
    recorder.close()
    return recorder


def test_recorder_writes_only_connected_inputs(tmp_path):
    path = tmp_path / "rec.mcap"
    _record(path)
    assert mcap_reader.is_finished(path)
    topics = mcap_reader.read_topics(path)
    assert set(topics) == {"/left/robot_state", "/right/tip_pose", "/tf", "/right/command", "/energy",
                           "/log", "/stages", "/right/logger/hall", "/endoscope/image"}
    # 100 Hz over [0, 0.3]: ticks at 0, 0.01, ..., 0.3 (the publish at the final time included).
    states = topics["/left/robot_state"]
    assert len(states) == 31
    assert states[0].message["q"] == pytest.approx(list(np.linspace(-0.5, 0.5, 7)))
    assert states[0].message["v"] == [None] * 7
    assert topics["/right/command"][0].message["position"] is None
    assert topics["/right/command"][0].message["jaw"] == 0.25
    assert topics["/energy"][0].message["request"] is None
    assert topics["/energy"][0].message["reason"] == "JAW_OPEN"
    assert topics["/stages"][0].message["flags"] == {"grasped": True, "lifted": False, "cut": False}
    assert [m.message["child_frame_id"] for m in topics["/tf"]] == ["right_tip"] * 31


def test_each_logger_sample_and_frame_recorded_once(tmp_path):
    path = tmp_path / "rec.mcap"
    _record(path)
    topics = mcap_reader.read_topics(path)
    hall = topics["/right/logger/hall"]
    # Samples at k·5 ms for k = 0..60 over [0, 0.3] s: every one, once, in order.
    assert [m.message["raw_adc"] for m in hall] == list(range(61))
    assert [m.log_time_ns for m in hall] == [k * 5_000_000 for k in range(61)]
    assert hall[3].message["board_time_s"] == pytest.approx(100.015)
    frames = topics["/endoscope/image"]
    # 20 Hz frames at 0, 0.05, ..., 0.3: seven frames, none twice, log_time = capture time.
    assert [m.log_time_ns for m in frames] == [k * 50_000_000 for k in range(7)]
    assert mcap_reader.decode_image(frames[2].message).mean() == pytest.approx(20, abs=2)
    # The decision stays the same: logged once.
    assert [m.message["message"] for m in topics["/log"]] == ["energy denied: JAW_OPEN"]
