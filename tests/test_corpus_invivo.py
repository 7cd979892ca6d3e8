"""The in-vivo episode-folder layout: write → read round trip and each quirk."""

import json

import h5py
import numpy as np
import pytest

from lapdrake.contract import ARMS, LoggerChannelSamples
from lapdrake.corpus.episode import CorpusError
from lapdrake.corpus.invivo import read_invivo_episode, write_invivo_episode
from lapdrake.corpus.quality import check_episode
from lapdrake.corpus.synthetic import make_episode, synthetic_frames


@pytest.fixture(scope="module")
def episode():
    return make_episode("invivo", duration_s=6.0, seed=2, name="rabbit1_ep007")[0]


def _assert_same_channels(a, b):
    for arm in ARMS:
        for channel in ("imu", "tof", "hall"):
            x, y = a.loggers[arm][channel], b.loggers[arm][channel]
            np.testing.assert_array_equal(x.host_time_s, y.host_time_s)
            np.testing.assert_array_equal(x.board_time_s, y.board_time_s)
            np.testing.assert_array_equal(x.values, y.values)


def test_round_trip_reads_back_what_was_written(tmp_path, episode):
    folder = write_invivo_episode(tmp_path / "ep", episode, video_frames=synthetic_frames(5), fps=30)
    assert {p.name for p in folder.iterdir()} == {
        "board_G7.h5", "board_D3.h5", "camera.h5", "camera.mp4", "energy.h5", "labels.json", "session.json"}
    with h5py.File(folder / "board_G7.h5") as f:
        assert set(f) == {"imu", "tof", "hall"}
        assert set(f["imu"]) == {"host_time_s", "board_time_s", "quat_wxyz", "gyro_rad_s", "accel_m_s2"}
        assert set(f["hall"]) == {"host_time_s", "board_time_s", "aperture", "raw_adc"}
    back = read_invivo_episode(folder)
    _assert_same_channels(episode, back)
    np.testing.assert_array_equal(back.frame_times_s, episode.frame_times_s)
    np.testing.assert_array_equal(back.pedal_times_s, episode.pedal_times_s)
    np.testing.assert_array_equal(back.pedal_pressed, episode.pedal_pressed)
    np.testing.assert_array_equal(back.phase_boundaries_s, episode.phase_boundaries_s)
    assert back.name == "rabbit1_ep007" and back.generation == "invivo"
    assert back.metadata["board_ids"] == {"left": "G7", "right": "D3"}
    assert back.metadata["side_source"] == "session.json"
    assert back.video_path == folder / "camera.mp4"
    assert back.issues == () and check_episode(back).ok
    # Writing what was read gives the same files' contents again.
    again = read_invivo_episode(write_invivo_episode(tmp_path / "again", back))
    _assert_same_channels(back, again)


@pytest.mark.parametrize("session_sides, source", [
    ({"left": "D3", "right": "G7"}, "jaw statistics (session.json disagreed)"),
    ({}, "jaw statistics (no session.json sides)"),
])
def test_sides_come_from_jaw_statistics_when_session_json_is_wrong_or_silent(tmp_path, episode,
                                                                              session_sides, source):
    back = read_invivo_episode(write_invivo_episode(tmp_path / "ep", episode, session_sides=session_sides))
    assert back.metadata["board_ids"] == {"left": "G7", "right": "D3"}
    assert back.metadata["side_source"] == source
    _assert_same_channels(episode, back)


def test_sides_without_labels_use_which_jaw_closes_first(tmp_path, episode):
    folder = write_invivo_episode(tmp_path / "ep", episode, session_sides={"left": "D3", "right": "G7"})
    (folder / "labels.json").unlink()
    back = read_invivo_episode(folder)
    assert back.metadata["board_ids"] == {"left": "G7", "right": "D3"}
    assert back.phase_boundaries_s is None
    assert "missing phase labels" in check_episode(back).reasons


def test_hall_saturation_at_full_closure_is_recovered_from_the_raw_adc(tmp_path, episode):
    hall = episode.loggers["left"]["hall"]
    saturated = hall.values.copy()
    floor = 0.3
    saturated[:, 0] = np.maximum(saturated[:, 0], floor)  # the firmware's aperture clips at 0.3
    loggers = {arm: dict(episode.loggers[arm]) for arm in ARMS}
    loggers["left"]["hall"] = LoggerChannelSamples(hall.host_time_s, hall.board_time_s, saturated)
    broken = type(episode)(**{**episode.__dict__, "loggers": loggers})
    back = read_invivo_episode(write_invivo_episode(tmp_path / "ep", broken))
    recovered = back.loggers["left"]["hall"].values[:, 0]
    closed = hall.values[:, 0] < floor
    assert closed.sum() > 50
    # Hall ADC noise (σ 3 counts over a 1700-count span) bounds the recovered aperture error.
    np.testing.assert_allclose(recovered[closed], hall.values[closed, 0], atol=0.01)
    assert any("hall saturation" in r for r in back.metadata["repairs"])
    assert not any("hall saturation" in r for r in read_invivo_episode(
        write_invivo_episode(tmp_path / "clean", episode)).metadata["repairs"])


def test_datasets_of_unequal_length_are_cut_and_reported_truncated(tmp_path, episode):
    folder = write_invivo_episode(tmp_path / "ep", episode)
    with h5py.File(folder / "board_D3.h5", "a") as f:
        n = len(f["tof/range_m"])
        data = f["tof/range_m"][: n - 40]
        del f["tof/range_m"]
        f["tof/range_m"] = data
    back = read_invivo_episode(folder)
    assert len(back.loggers["right"]["tof"]) == n - 40
    reasons = check_episode(back).reasons
    assert any(r.startswith("truncated: datasets of unequal length in board_D3.h5:tof/") for r in reasons)


def test_a_board_file_cut_short_is_a_clear_error_not_a_crash(tmp_path, episode):
    folder = write_invivo_episode(tmp_path / "ep", episode)
    path = folder / "board_G7.h5"
    path.write_bytes(path.read_bytes()[:3000])
    with pytest.raises(CorpusError, match="unreadable board_G7.h5"):
        read_invivo_episode(folder)


def test_missing_group_and_missing_board_are_reported(tmp_path, episode):
    folder = write_invivo_episode(tmp_path / "ep", episode)
    with h5py.File(folder / "board_G7.h5", "a") as f:
        del f["hall"]
    with pytest.raises(CorpusError, match="no hall/ group"):
        read_invivo_episode(folder)
    (folder / "board_G7.h5").unlink()
    with pytest.raises(CorpusError, match="expected 2 board"):
        read_invivo_episode(folder)


def test_session_json_is_written_as_documented(tmp_path, episode):
    folder = write_invivo_episode(tmp_path / "ep", episode)
    assert json.loads((folder / "session.json").read_text()) == {
        "generation": "invivo", "episode": "rabbit1_ep007", "left_board": "G7", "right_board": "D3"}
    labels = json.loads((folder / "labels.json").read_text())
    assert labels["phases"] == ["grasp_approach", "lift", "cut_approach", "cut"]
    assert len(labels["boundaries_s"]) == 5
