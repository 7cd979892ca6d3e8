"""lapdrake's own MCAP recordings replay exactly like the HDF5 layouts (logger issue, item 8)."""

import dataclasses

import numpy as np
import pytest

from lapdrake.contract import ARMS, LOGGER_CHANNELS
from lapdrake.corpus.discover import episode_sources, load_episode
from lapdrake.corpus.episode import CorpusError
from lapdrake.corpus.export import export_arrays, params_for_episode
from lapdrake.corpus.invivo import read_invivo_episode, write_invivo_episode
from lapdrake.corpus.mcap_episode import read_mcap_episode, write_mcap_episode
from lapdrake.corpus.quality import check_episode
from lapdrake.corpus.synthetic import make_episode, synthetic_frames
from lapdrake.corpus.video import open_frames
from lapdrake.latency import default_latency_table


@pytest.fixture(scope="module")
def episode():
    episode = make_episode("invivo", duration_s=6.0, seed=3, name="rabbit2_ep011")[0]
    # The synthetic pedal changes fall exactly on the action grid (frame time + k · step); off the
    # grid, as real presses are, the nanosecond log times cannot flip which side of a change a step is on.
    return dataclasses.replace(episode, pedal_times_s=episode.pedal_times_s + 1.234567e-4)


@pytest.fixture(scope="module")
def both_layouts(tmp_path_factory, episode):
    root = tmp_path_factory.mktemp("layouts")
    n = len(episode.frame_times_s)
    folder = write_invivo_episode(root / "folder_ep", episode, video_frames=synthetic_frames(n, 48, 80), fps=30)
    # The folder's times are the boards' mapped clocks, the episode's the receive times: record what the
    # folder holds, so that both paths see the same samples.
    as_released = dataclasses.replace(read_invivo_episode(folder), name=episode.name)
    recording = write_mcap_episode(root / "recorded_ep.mcap", as_released,
                                   video_frames=list(synthetic_frames(n, 48, 80)))
    return folder, recording


@pytest.fixture(scope="module")
def released(both_layouts, episode):
    return dataclasses.replace(read_invivo_episode(both_layouts[0]), name=episode.name)


def test_recording_round_trip_keeps_every_sample_frame_pedal_and_label(both_layouts, released):
    _, recording = both_layouts
    episode = released
    back = read_mcap_episode(recording)
    assert back.generation == "invivo" and back.name == episode.name
    for arm in ARMS:
        for channel in LOGGER_CHANNELS:
            a, b = episode.loggers[arm][channel], back.loggers[arm][channel]
            # log times are integer nanoseconds
            np.testing.assert_allclose(b.host_time_s, a.host_time_s, rtol=0, atol=1e-9)
            np.testing.assert_array_equal(b.board_time_s, a.board_time_s)
            np.testing.assert_array_equal(b.values, a.values)
    np.testing.assert_allclose(back.frame_times_s, episode.frame_times_s, rtol=0, atol=1e-9)
    np.testing.assert_allclose(back.pedal_times_s, episode.pedal_times_s, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(back.pedal_pressed, episode.pedal_pressed)
    np.testing.assert_array_equal(back.phase_boundaries_s, episode.phase_boundaries_s)
    assert back.metadata["board_ids"] == episode.metadata["board_ids"]
    assert back.shaft_length_m("left") == episode.shaft_length_m("left")
    frames = open_frames(recording)
    assert len(frames) == len(episode.frame_times_s)
    # synthetic_frames encodes the index in the brightness; JPEG keeps it to within a level or two
    assert abs(float(frames.frame(7).mean()) - 56) < 3
    assert frames.frame(len(frames)) is None


def test_recording_exports_the_same_training_pairs_as_the_episode_folder(both_layouts):
    folder, recording = both_layouts
    from_folder, from_recording = read_invivo_episode(folder), read_mcap_episode(recording)
    assert check_episode(from_folder).ok and check_episode(from_recording).ok
    table = default_latency_table("invivo")
    a = export_arrays(from_folder, table, params_for_episode(from_folder))
    b = export_arrays(from_recording, table, params_for_episode(from_recording))
    assert set(a) == set(b)
    for key in a:
        if key in ("video", "reading"):  # where each was read from, and how (lapdrake.corpus.export.reading_record)
            continue
        if a[key].dtype.kind in "fc":
            np.testing.assert_allclose(b[key], a[key], rtol=0, atol=1e-6, err_msg=key)
        else:
            np.testing.assert_array_equal(b[key], a[key], err_msg=key)
    assert np.count_nonzero(a["valid"]) > 0.8 * len(a["valid"])


def test_a_directory_mixes_recordings_and_episode_folders(both_layouts):
    folder, recording = both_layouts
    sources = episode_sources(folder.parent)
    assert [s.name for s in sources] == ["folder_ep", "recorded_ep"]
    assert load_episode(recording).name == "rabbit2_ep011"


def test_a_killed_writer_is_reported_truncated_not_crashed_on(tmp_path, both_layouts):
    _, recording = both_layouts
    data = recording.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(0.8 * len(data))])
    try:
        back = read_mcap_episode(cut)
    except CorpusError as e:  # cut before a channel's first chunk: a clear reason, still no crash
        assert "missing" in str(e) or "unreadable" in str(e)
        return
    report = check_episode(back)
    assert not report.ok and "truncated" in str(report)


def test_not_an_episode_recording_is_a_clear_error(tmp_path):
    from lapdrake.recording.mcap_writer import McapWriter
    plain = tmp_path / "plain.mcap"
    with McapWriter(plain) as w:
        w.write_log("hello", 1.0)
    with pytest.raises(CorpusError, match="metadata"):
        read_mcap_episode(plain)
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap at all")
    with pytest.raises(CorpusError):
        read_mcap_episode(garbage)


def test_a_missing_logger_channel_is_named(tmp_path, episode):
    loggers = {arm: dict(ch) for arm, ch in episode.loggers.items()}
    del loggers["right"]["tof"]
    broken = dataclasses.replace(episode, loggers=loggers)
    path = write_mcap_episode(tmp_path / "no_tof.mcap", broken,
                              video_frames=list(synthetic_frames(len(episode.frame_times_s), 24, 40)))
    with pytest.raises(CorpusError, match="/right/logger/tof"):
        read_mcap_episode(path)


def test_a_simulated_run_recorded_live_replays_as_an_episode(tmp_path):
    from lapdrake.scenario import load_scenario
    from lapdrake.simulation import run_episode

    scenario = load_scenario()
    path = tmp_path / "run.mcap"
    run_episode(scenario, seed=2, duration_s=1.2, record_path=str(path))
    episode = read_mcap_episode(path)
    assert episode.generation == scenario.rig.logger_generation
    assert episode.phase_boundaries_s is not None and len(episode.phase_boundaries_s) == 5
    # every frame of the 30 Hz camera, each once and in order
    frames = episode.frame_times_s
    assert np.all(np.diff(frames) > 0.5 / scenario.station.camera.rate_hz)
    assert len(frames) >= int(1.0 * scenario.station.camera.rate_hz) - 3
    for arm in ARMS:
        imu = episode.loggers[arm]["imu"]
        assert len(imu.host_time_s) > 50 and np.all(np.diff(imu.host_time_s) >= 0)
    arrays = export_arrays(episode, default_latency_table(episode.generation), params_for_episode(episode))
    assert len(arrays["t"]) == len(frames)
    assert np.all(np.isfinite(arrays["obs"][arrays["valid"]]))


def test_a_recording_stopped_before_its_episode_ended_replays_as_truncated(tmp_path, released, monkeypatch):
    from lapdrake.corpus.synthetic import synthetic_frames
    from lapdrake.recording import schemas
    from lapdrake.recording.mcap_writer import McapWriter
    frames = list(synthetic_frames(len(released.frame_times_s), 24, 40))
    complete = write_mcap_episode(tmp_path / "complete.mcap", released, video_frames=frames)
    assert not any("stopped before" in r for r in check_episode(read_mcap_episode(complete)).reasons)
    write = McapWriter.write_metadata
    # Ctrl-C: the writer's finaliser still finishes the file, but the episode's end is never recorded.
    monkeypatch.setattr(McapWriter, "write_metadata", lambda self, name, data: None
                        if name == schemas.EPISODE_END_METADATA else write(self, name, data))
    stopped = write_mcap_episode(tmp_path / "stopped.mcap", released, video_frames=frames)
    reasons = check_episode(read_mcap_episode(stopped)).reasons
    assert any(r.startswith("truncated: the recording was stopped before its episode ended") for r in reasons)
