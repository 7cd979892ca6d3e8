"""Demonstrations are collected inside the diagram (DemonstrationCollector), and `lapdrake demos` writes
exactly what it wrote when it polled the station's ports from outside the diagram."""

import json

import h5py
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from lapdrake import contract, demos
from lapdrake.builder import build_diagram
from lapdrake.contract import (ARMS, LOGGER_CHANNELS, LoggerBuffer, LoggerChannelSamples, TimestampedImage,
                               TimestampedPedal)
from lapdrake.corpus.video import VideoFrames
from lapdrake.episode_runner import run_chunks
from lapdrake.logger.params import load_logger_params
from lapdrake.scenario import load_scenario
from lapdrake.systems.sim.demonstration_collector import (DemonstrationCollector, DemonstrationStreams,
                                                          SamplesLost)
from lapdrake.systems.sim.stage_monitor import STAGES

SEED = 5
DURATION_S = 2.5


def _record_by_polling(scenario, seed: int, layout: str, duration_s: float) -> demos.DemoRecording:
    """The pre-change record_demo (lapdrake/demos.py at e2ea25a), kept here as the reference: the diagram
    without a collector, the station's ports polled from outside at every chunk end (half a camera
    period), then the episode assembled by record_demo's own code."""
    scenario = demos._station_scenario(scenario, layout, duration_s)
    params = load_logger_params(generation=layout)
    built = build_diagram(scenario, seed=seed)
    station = built.station_system
    simulator = Simulator(built.diagram)
    context = simulator.get_mutable_context()
    station_context = station.GetMyContextFromRoot(context)
    violation = STAGES.index("trocar_violation")
    parts = {(arm, ch): [] for arm in ARMS for ch in LOGGER_CHANNELS}
    last = {key: -np.inf for key in parts}
    frames, frame_times, last_frame = [], [], -1
    pedal_t, pedal_p, pressed = [], [], False
    truth_t, truth = [], {arm: [] for arm in ARMS}

    def collect(t, _wall_s):
        nonlocal pressed, last_frame
        for arm in ARMS:
            buffer = station.GetOutputPort(contract.logger_port(arm)).Eval(station_context)
            for ch in LOGGER_CHANNELS:
                samples = buffer.channels[ch]
                if len(samples) == 0:
                    continue
                host = np.asarray(samples.host_time_s, float)
                assert not (np.isfinite(last[arm, ch]) and host[0] > last[arm, ch]), "samples lost"
                new = host > last[arm, ch]
                if new.any():
                    parts[arm, ch].append(LoggerChannelSamples(host[new], np.asarray(samples.board_time_s, float)[new],
                                                               np.asarray(samples.values, float)[new]))
                    last[arm, ch] = float(host[new][-1])
            truth[arm].append(np.array(station.GetOutputPort(f"{arm}_instrument_state").Eval(station_context), float))
        truth_t.append(t)
        pedal = station.GetOutputPort(contract.PEDAL).Eval(station_context)
        if bool(pedal.pressed) != pressed:
            pressed = bool(pedal.pressed)
            pedal_t.append(float(pedal.host_time_s))
            pedal_p.append(pressed)
        image = station.GetOutputPort(contract.ENDOSCOPE_IMAGE).Eval(station_context)
        if image.frame_index > last_frame:
            assert image.frame_index == last_frame + 1, "frames missed"
            frames.append(np.array(image.rgb, np.uint8, copy=True))
            frame_times.append(float(image.capture_time_s))
            last_frame = image.frame_index
        if built.output(context, "stages")[violation] > 0.5:
            return "trocar violation"
        return None

    simulator.Initialize()
    ended_by = run_chunks(simulator, scenario.duration_s, chunk_s=0.5 / scenario.station.camera.rate_hz,
                          on_chunk=collect, catch_interrupt=False).ended_by

    def joined(arm, ch):
        p = parts[arm, ch]
        if not p:
            return LoggerChannelSamples.empty(ch)
        return LoggerChannelSamples(*(np.concatenate([getattr(s, k) for s in p])
                                      for k in ("host_time_s", "board_time_s", "values")))

    streams = DemonstrationStreams(
        logger={arm: {ch: joined(arm, ch) for ch in LOGGER_CHANNELS} for arm in ARMS},
        truth_time_s=np.asarray(truth_t), truth_state={arm: np.asarray(v) for arm, v in truth.items()},
        frames=tuple(frames), frame_times_s=np.asarray(frame_times, float),
        pedal_times_s=np.asarray(pedal_t, float), pedal_pressed=np.asarray(pedal_p, bool))
    return demos._demo_recording(built, scenario, params, seed, layout, streams, ended_by,
                                 sim_s=float(context.get_time()), wall_s=0.0)


def _assert_same_recording(got: demos.DemoRecording, want: demos.DemoRecording):
    assert (got.ended_by, got.sim_s, got.fps) == (want.ended_by, want.sim_s, want.fps)
    a, b = got.episode, want.episode
    assert a.metadata == b.metadata and a.generation == b.generation
    for arm in ARMS:
        for ch in LOGGER_CHANNELS:
            assert len(b.loggers[arm][ch]) > 0.9 * DURATION_S * 50, (arm, ch)   # a whole episode's samples
            for key in ("host_time_s", "board_time_s", "values"):
                np.testing.assert_array_equal(getattr(a.loggers[arm][ch], key), getattr(b.loggers[arm][ch], key),
                                              err_msg=f"{arm} {ch} {key}")
        np.testing.assert_array_equal(got.truth_state[arm], want.truth_state[arm], err_msg=arm)
    for key in ("frame_times_s", "pedal_times_s", "pedal_pressed", "phase_boundaries_s"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key), err_msg=key)
    np.testing.assert_array_equal(got.truth_time_s, want.truth_time_s)
    assert len(got.frames) == len(want.frames) == len(a.frame_times_s) > 0.9 * DURATION_S * want.fps
    for i, (f, g) in enumerate(zip(got.frames, want.frames)):
        np.testing.assert_array_equal(f, g, err_msg=f"frame {i}")


def _assert_same_files(got_dir, want_dir):
    """Every file of the two corpora: HDF5 datasets and attributes, JSON, the decoded video frames."""
    got = sorted(p.relative_to(got_dir) for p in got_dir.rglob("*") if p.is_file())
    want = sorted(p.relative_to(want_dir) for p in want_dir.rglob("*") if p.is_file())
    assert got == want and got
    for rel in got:
        a, b = got_dir / rel, want_dir / rel
        if rel.suffix == ".h5":
            with h5py.File(a) as x, h5py.File(b) as y:
                names, others = [], []
                x.visit(names.append)
                y.visit(others.append)
                assert names == others, rel
                for name in names:
                    if isinstance(x[name], h5py.Dataset):
                        np.testing.assert_array_equal(x[name][()], y[name][()], err_msg=f"{rel} {name}")
                    assert sorted(x[name].attrs) == sorted(y[name].attrs), (rel, name)
                    for attr in x[name].attrs:
                        np.testing.assert_array_equal(x[name].attrs[attr], y[name].attrs[attr])
        elif rel.suffix == ".json":
            assert json.loads(a.read_text()) == json.loads(b.read_text()), rel
        elif rel.suffix == ".mp4":
            x, y = VideoFrames(a), VideoFrames(b)
            assert len(x) == len(y) > 0
            for i in range(len(x)):
                np.testing.assert_array_equal(x.frame(i), y.frame(i), err_msg=f"{rel} frame {i}")
        else:
            assert a.read_bytes() == b.read_bytes(), rel


def test_a_demo_collected_in_the_diagram_writes_what_polling_the_station_wrote(tmp_path, monkeypatch):
    scenario = load_scenario()
    collected = demos.record_demo(scenario, SEED, "invivo", DURATION_S)
    polled = _record_by_polling(scenario, SEED, "invivo", DURATION_S)
    assert collected.ended_by == "duration"
    _assert_same_recording(collected, polled)
    # Written through the layout's writer, as `lapdrake demos` writes them (the writer takes the
    # recording as record_demo returns it).
    for name, recording in (("collected", collected), ("polled", polled)):
        monkeypatch.setattr(demos, "record_demo", lambda *args, recording=recording, **kwargs: recording)
        assert demos.demo_task(scenario, tmp_path / name, "invivo", SEED, DURATION_S).written is not None
    _assert_same_files(tmp_path / "collected", tmp_path / "polled")


def _buffer(*host_s: float) -> LoggerBuffer:
    imu = LoggerChannelSamples(np.array(host_s), np.array(host_s) + 100.0,
                               np.outer(host_s, np.ones(len(LOGGER_CHANNELS["imu"]))))
    return LoggerBuffer(channels={ch: imu if ch == "imu" else LoggerChannelSamples.empty(ch) for ch in LOGGER_CHANNELS})


def _frame(index: int) -> TimestampedImage:
    return TimestampedImage(capture_time_s=0.1 * index + 0.05, rgb=np.full((2, 3, 3), index, np.uint8),
                            frame_index=index)


def test_the_collector_gathers_each_sample_once_and_raises_when_a_stream_outran_it():
    period_s = 0.1
    collector = DemonstrationCollector(period_s, arms=("left",))
    simulator = Simulator(collector)
    context = simulator.get_mutable_context()
    logger, truth = collector.GetInputPort("left_logger"), collector.GetInputPort("left_instrument_state")
    pedal, image = collector.GetInputPort(contract.PEDAL), collector.GetInputPort(contract.ENDOSCOPE_IMAGE)
    output = collector.GetOutputPort("demonstration")

    # What the inputs hold when AdvanceTo(t) returns is what the collection at t gathers (it runs as the
    # next step begins, as a caller reading the ports at t would see them); nothing is gathered at 0.
    logger.FixValue(context, _buffer(0.0))
    truth.FixValue(context, np.full(5, 0.0))
    pedal.FixValue(context, TimestampedPedal())
    image.FixValue(context, TimestampedImage())
    simulator.AdvanceTo(period_s)
    logger.FixValue(context, _buffer(0.0, 0.05))
    truth.FixValue(context, np.full(5, 1.0))
    simulator.AdvanceTo(2 * period_s)
    logger.FixValue(context, _buffer(0.05, 0.15, 0.18))   # overlaps what was gathered
    truth.FixValue(context, np.full(5, 2.0))
    pedal.FixValue(context, TimestampedPedal(host_time_s=0.17, pressed=True))
    image.FixValue(context, _frame(0))
    simulator.AdvanceTo(3 * period_s)
    logger.FixValue(context, _buffer(0.18, 0.25))
    truth.FixValue(context, np.full(5, 3.0))
    image.FixValue(context, _frame(1))

    # Read at 0.3 s: the collections at 0.1 and 0.2 s, and what the inputs hold now (the one at 0.3 s).
    streams = output.Eval(context)
    imu = streams.logger["left"]["imu"]
    np.testing.assert_array_equal(imu.host_time_s, [0.0, 0.05, 0.15, 0.18, 0.25])
    np.testing.assert_array_equal(imu.board_time_s, imu.host_time_s + 100.0)
    assert len(streams.logger["left"]["tof"]) == 0
    np.testing.assert_allclose(streams.truth_time_s, [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(streams.truth_state["left"][:, 0], [1.0, 2.0, 3.0])
    np.testing.assert_array_equal(streams.frame_times_s, [_frame(0).capture_time_s, _frame(1).capture_time_s])
    assert [int(f[0, 0, 0]) for f in streams.frames] == [0, 1]
    np.testing.assert_array_equal(streams.pedal_times_s, [0.17])
    np.testing.assert_array_equal(streams.pedal_pressed, [True])

    image.FixValue(context, _frame(3))   # frames 1 and 2 came and went since the collection at 0.2 s
    with pytest.raises(SamplesLost, match="endoscope frames 1..2"):
        output.Eval(context)
    image.FixValue(context, _frame(1))
    logger.FixValue(context, _buffer(0.26, 0.29))   # 0.18 (the newest gathered) and 0.25 were evicted
    # Out of the simulator as itself, not a RuntimeError (which the episode runner takes for Drake
    # stopping the plant).
    with pytest.raises(SamplesLost, match="left logger imu: the port buffer no longer holds"):
        simulator.AdvanceTo(4 * period_s)
