"""ReplayStation: the station port contract, played at the recorded times."""

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from lapdrake import contract
from lapdrake.contract import ARMS, LoggerBuffer, TimestampedImage, TimestampedPedal
from lapdrake.corpus.invivo import read_invivo_episode, write_invivo_episode
from lapdrake.corpus.synthetic import make_episode, synthetic_frames
from lapdrake.stations.config import ReplayStation as ReplayStationConfig
from lapdrake.stations.replay_station import ReplayStation, make_replay_station


@pytest.fixture(scope="module")
def episode():
    return make_episode("invivo", duration_s=3.0, seed=11)[0]


@pytest.fixture(scope="module")
def station_and_context(episode):
    station = ReplayStation(episode, video=False)
    context = station.CreateDefaultContext()
    for i in range(station.num_input_ports()):
        station.get_input_port(i).FixValue(context, np.zeros(station.get_input_port(i).size()))
    return station, context


def test_ports_are_the_station_contract(station_and_context):
    station, _ = station_and_context
    outputs = {station.get_output_port(i).get_name() for i in range(station.num_output_ports())}
    # The closed contract, plus the recording's phase labels (the replay's oracle, not a contract port).
    assert outputs == set(contract.station_outputs()) | {"oracle_phase"}
    inputs = {station.get_input_port(i).get_name(): station.get_input_port(i).size()
              for i in range(station.num_input_ports())}
    assert inputs == {contract.ENERGY_COMMAND: 1} | {
        contract.position_command_port(arm): contract.NUM_JOINTS for arm in ARMS} | {
        contract.jaw_command_port(arm): 1 for arm in ARMS}
    assert station.GetOutputPort(contract.robot_state_port("left")).size() == 2 * contract.NUM_JOINTS


def test_samples_become_visible_at_their_rebased_host_time(station_and_context, episode):
    station, context = station_and_context
    imu = episode.loggers["left"]["imu"]
    k = len(imu) // 2
    t_k = imu.host_time_s[k] - station.t0_s
    port = station.GetOutputPort(contract.logger_port("left"))
    context.SetTime(t_k - 1e-9)
    before: LoggerBuffer = port.Eval(context)
    context.SetTime(t_k)
    at: LoggerBuffer = port.Eval(context)
    assert len(at.channels["imu"]) == len(before.channels["imu"]) + 1
    assert at.channels["imu"].host_time_s[-1] == pytest.approx(t_k)
    np.testing.assert_array_equal(at.channels["imu"].values[-1], imu.values[k])
    assert at.generation == "invivo"
    # Bounded: the last logger_buffer_s (2 s) of each channel.
    assert at.channels["imu"].host_time_s[0] >= t_k - 2.0


def test_image_pedal_and_robot_state_at_recorded_times(station_and_context, episode):
    station, context = station_and_context
    frames = episode.frame_times_s - station.t0_s
    context.SetTime(0.5 * (frames[10] + frames[11]))
    image: TimestampedImage = station.GetOutputPort(contract.ENDOSCOPE_IMAGE).Eval(context)
    assert image.frame_index == 10 and image.capture_time_s == pytest.approx(frames[10])
    assert image.rgb.shape == (contract.IMAGE_HEIGHT, contract.IMAGE_WIDTH, 3)
    assert np.all(np.isnan(station.GetOutputPort("right_robot_state").Eval(context)))
    press = episode.pedal_times_s[0] - station.t0_s
    context.SetTime(press - 1e-6)
    assert not station.GetOutputPort(contract.PEDAL).Eval(context).pressed
    context.SetTime(press + 1e-6)
    pedal: TimestampedPedal = station.GetOutputPort(contract.PEDAL).Eval(context)
    assert pedal.pressed and pedal.host_time_s == pytest.approx(press)
    context.SetTime(0.0)
    assert station.GetOutputPort(contract.ENDOSCOPE_IMAGE).Eval(context).frame_index in (-1, 0)


def test_video_frames_are_decoded_lazily_and_resized(tmp_path, episode):
    folder = write_invivo_episode(tmp_path / "ep", episode,
                                  video_frames=synthetic_frames(len(episode.frame_times_s), 96, 160))
    station, rig = make_replay_station(ReplayStationConfig(episode_path=str(folder)))
    assert rig.logger_generation == episode.generation
    context = station.CreateDefaultContext()
    frames = station.frame_times_s()
    for i in (3, 20, 7):  # forward, then back (a seek)
        context.SetTime(frames[i] + 1e-6)
        image = station.GetOutputPort(contract.ENDOSCOPE_IMAGE).Eval(context)
        assert image.frame_index == i
        assert image.rgb.shape == (contract.IMAGE_HEIGHT, contract.IMAGE_WIDTH, 3)
        # Brightness encodes the index (8 levels apart); mp4v is lossy by a few levels.
        assert abs(float(image.rgb.mean()) - (8 * i) % 256) < 4.0
    no_video = ReplayStation(read_invivo_episode(folder), video=False)
    context = no_video.CreateDefaultContext()
    context.SetTime(frames[5] + 1e-6)
    assert no_video.GetOutputPort(contract.ENDOSCOPE_IMAGE).Eval(context).rgb.max() == 0


def test_station_connects_in_a_diagram_with_unconnected_inputs_exported(episode):
    builder = DiagramBuilder()
    station = builder.AddSystem(ReplayStation(episode, video=False))
    for i in range(station.num_input_ports()):
        builder.ExportInput(station.get_input_port(i), station.get_input_port(i).get_name())
    diagram = builder.Build()
    assert diagram.num_input_ports() == 5


def test_replay_scenario_loads_with_a_tagged_replay_station():
    from lapdrake.resources import diagram_file
    from lapdrake.scenario import load_scenario
    from lapdrake.stations.config import ReplayStation as ReplayStationConfig
    scenario = load_scenario(diagram_file("replay.yaml"))
    assert isinstance(scenario.station, ReplayStationConfig)
    assert scenario.control.driver == "none" and not scenario.station.operator.armed
    # The rig and the control stack are the shared ones, as in the simulated scenario.
    sim = load_scenario(diagram_file("sim.yaml"))
    assert scenario.rig == sim.rig
    assert scenario.control.rcm_ik == sim.control.rcm_ik and scenario.control.governor == sim.control.governor
