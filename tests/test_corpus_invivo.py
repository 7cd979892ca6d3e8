"""The released in-vivo layout (CORPORA.md): write → read round trip and each known issue."""

import json

import h5py
import numpy as np
import pytest

from lapdrake.contract import ARMS
from lapdrake.corpus.discover import episode_sources
from lapdrake.corpus.episode import CorpusError
from lapdrake.corpus.invivo import read_invivo_episode, write_invivo_episode
from lapdrake.corpus.quality import check_episode
from lapdrake.corpus.synthetic import make_episode, synthetic_frames

NAME = "20260915_093000"


@pytest.fixture(scope="module")
def episode():
    return make_episode("invivo", duration_s=6.0, seed=2, name=NAME)[0]


@pytest.fixture
def folder(tmp_path, episode):
    return write_invivo_episode(tmp_path / "invivo" / "batch_0001" / NAME, episode)


def test_the_folder_is_written_and_read_exactly_as_published(tmp_path, episode):
    folder = write_invivo_episode(tmp_path / NAME, episode, fps=30,
                                  video_frames=synthetic_frames(len(episode.frame_times_s), 48, 80))
    assert {p.name for p in folder.iterdir()} == {
        "G7.h5", "D3.h5", "camera.h5", "camera.mp4", "energy.h5", "labels.json", "session.json"}
    with h5py.File(folder / "G7.h5") as f:
        assert {"timestamp", "device_ms", "dist", "grip", "raw_quat", "rcm_quat_rel", "rcm_position",
                "pc_recv", "imu", "tof", "hall", "batt", "clock", "timesync", "stats"} <= set(f)
        assert set(f["imu"]) == {"accel", "gyro", "mag", "rv"}
        assert set(f["tof"]) == {"range_mm", "range_status", "t", "mcu_us"}
        assert set(f["hall"]) == {"adc", "t"}
        assert 0 <= np.nanmin(f["grip"]) and np.nanmax(f["grip"]) <= 100  # 0 closed … 100 open
        assert np.nanmedian(f["dist"]) > 10  # insertion depth in mm
    with h5py.File(folder / "camera.h5") as f:
        assert set(f) == {"frame_index", "timestamp"}
    with h5py.File(folder / "energy.h5") as f:
        assert {"state", "timestamp", "event"} <= set(f) and set(f["event"]) == {"timestamp", "state", "latency_ms"}
    labels = json.loads((folder / "labels.json").read_text())
    assert [s["step"] for s in labels["steps"]] == ["grasper_approach", "appendix_lift", "cut_approach",
                                                    "appendix_cut"]

    back = read_invivo_episode(folder)
    assert back.name == NAME and back.generation == "invivo"
    assert back.metadata["board_ids"] == {"left": "G7", "right": "D3"}
    assert back.metadata["side_source"] == "session.json"
    assert back.video_path == folder / "camera.mp4"
    for arm in ARMS:
        for channel in ("imu", "tof"):
            x, y = episode.loggers[arm][channel], back.loggers[arm][channel]
            np.testing.assert_allclose(y.board_time_s, x.board_time_s, atol=1e-9)
            np.testing.assert_allclose(y.values[:, :4], x.values[:, :4], atol=1e-12)
            # Aligned on the mapped board clock, not the receive time: the stand-in's one-sided jitter
            # (mean 1 ms) is gone, the receive time is kept in extras.
            lag = x.host_time_s - y.host_time_s
            assert np.all(lag > -1e-4) and 0.0003 < np.median(lag) < 0.002
        np.testing.assert_array_equal(back.extras[arm]["pc_recv"], episode.loggers[arm]["imu"].host_time_s)
        hall_in, hall_out = episode.loggers[arm]["hall"], back.loggers[arm]["hall"]
        assert len(hall_in) - len(hall_out) <= 1  # a last sample after the last packet is not carried
        np.testing.assert_allclose(hall_out.values[:, 1], hall_in.values[: len(hall_out), 1])
        # The aperture is the carrying packet's grip: the stand-in's Hall and IMU run on separate clocks,
        # so a packet can carry the next Hall sample; within two samples of the jaw's 0.4 s closing.
        np.testing.assert_allclose(hall_out.values[:, 0], hall_in.values[: len(hall_out), 0], atol=0.06)
    np.testing.assert_array_equal(back.frame_times_s, episode.frame_times_s)
    np.testing.assert_array_equal(back.pedal_times_s, episode.pedal_times_s)
    np.testing.assert_array_equal(back.pedal_pressed, episode.pedal_pressed)
    np.testing.assert_allclose(back.phase_boundaries_s, episode.phase_boundaries_s)
    assert back.shaft_length_m("left") == pytest.approx(0.30)
    assert back.issues == () and check_episode(back).ok


def test_the_shaft_length_is_recovered_from_the_firmwares_depth_mapping(folder):
    for path in folder.glob("[DG]*.h5"):
        with h5py.File(path, "a") as f:
            del f.attrs["shaft_length_m"]
    back = read_invivo_episode(folder)
    assert back.shaft_length_m("left") == pytest.approx(0.30, abs=1e-9)


@pytest.mark.parametrize("session_sides, source", [
    ({"left": "D3", "right": "G7"}, "jaw statistics (session.json disagreed)"),
    ({}, "jaw statistics (no session.json sides)"),
])
def test_sides_come_from_jaw_statistics_when_session_json_is_wrong_or_silent(tmp_path, episode,
                                                                              session_sides, source):
    back = read_invivo_episode(write_invivo_episode(tmp_path / NAME, episode, session_sides=session_sides))
    assert back.metadata["board_ids"] == {"left": "G7", "right": "D3"}
    assert back.metadata["side_source"] == source
    assert back.metadata["sides_jaw"] == {"left": "G7", "right": "D3"}
    np.testing.assert_allclose(back.loggers["left"]["imu"].values[:, :4], episode.loggers["left"]["imu"].values[:, :4])


def test_sides_without_labels_use_which_jaw_closes_first(tmp_path, episode):
    folder = write_invivo_episode(tmp_path / NAME, episode, session_sides={"left": "D3", "right": "G7"})
    (folder / "labels.json").unlink()
    back = read_invivo_episode(folder)
    assert back.metadata["board_ids"] == {"left": "G7", "right": "D3"}
    assert back.phase_boundaries_s is None
    assert "missing phase labels" in check_episode(back).reasons


def test_a_saturated_hall_channel_that_reads_open_at_full_closure_is_recovered_from_the_adc(folder):
    with h5py.File(folder / "G7.h5", "a") as f:
        grip = f["grip"][()]
        closed = grip < 10.0
        assert closed.sum() > 50
        truth = grip.copy()
        grip[closed] = 100.0  # the saturated board reads full closure as open
        f["grip"][...] = grip
    back = read_invivo_episode(folder)
    assert any("G7" in r and "hall saturation" in r for r in back.metadata["repairs"])
    hall = back.loggers["left"]["hall"]
    with h5py.File(folder / "G7.h5") as f:
        row_t = f["timestamp"][()]
    i = np.searchsorted(row_t, hall.host_time_s - 1e-6)
    was_closed = truth[i] < 10.0
    # The monotone ADC → aperture map's bins are 1/64 of the samples wide: within 2 % of the travel.
    np.testing.assert_allclose(hall.values[was_closed, 0], truth[i][was_closed] / 100.0, atol=0.02)
    assert np.all(hall.values[was_closed, 0] < 0.12)


def test_a_clean_episode_reports_no_repair(folder):
    assert read_invivo_episode(folder).metadata["repairs"] == []


def test_datasets_of_unequal_length_are_cut_and_reported_truncated(folder):
    with h5py.File(folder / "D3.h5", "a") as f:
        n = len(f["tof/range_mm"])
        data = f["tof/range_mm"][: n - 40]
        del f["tof/range_mm"]
        f["tof/range_mm"] = data
    back = read_invivo_episode(folder)
    assert len(back.loggers["right"]["tof"]) == n - 40
    assert any(r.startswith("truncated: datasets of unequal length in D3.h5:tof/") for r in check_episode(back).reasons)


def test_a_logger_file_cut_short_is_a_clear_error_not_a_crash(folder):
    path = folder / "G7.h5"
    path.write_bytes(path.read_bytes()[:3000])
    with pytest.raises(CorpusError, match="unreadable G7.h5"):
        read_invivo_episode(folder)


def test_missing_group_and_missing_logger_file_are_reported(folder):
    with h5py.File(folder / "G7.h5", "a") as f:
        del f["hall"]
    with pytest.raises(CorpusError, match="G7.h5 has no hall/ group"):
        read_invivo_episode(folder)
    (folder / "G7.h5").unlink()
    with pytest.raises(CorpusError, match="expected 2 logger files"):
        read_invivo_episode(folder)


def test_invalid_tof_ranges_are_dropped_and_counted(folder):
    with h5py.File(folder / "G7.h5", "a") as f:
        status = f["tof/range_status"][()]
        status[10:20] = 4  # VL53L1X: out of bounds
        f["tof/range_status"][...] = status
        n = len(status)
    back = read_invivo_episode(folder)
    assert len(back.loggers["left"]["tof"]) == n - 10
    assert back.metadata["board_facts"]["G7"]["tof_invalid_samples"] == 10


def test_labels_from_marks_alone_and_a_review_that_excluded_the_episode(folder, episode):
    labels = json.loads((folder / "labels.json").read_text())
    (folder / "labels.json").write_text(json.dumps({"marks": labels["marks"], "excluded": True,
                                                     "note": "sensor test", "reviewed": True}))
    back = read_invivo_episode(folder)
    frame_times = episode.frame_times_s
    expected = [frame_times[np.searchsorted(frame_times, b)] for b in episode.phase_boundaries_s[:4]]
    np.testing.assert_allclose(back.phase_boundaries_s[:4], expected)
    assert "excluded by the manual review: sensor test" in check_episode(back).reasons


def test_a_missing_phase_is_reported_and_leaves_the_episode_unlabelled(folder):
    labels = json.loads((folder / "labels.json").read_text())
    labels["steps"] = [s for s in labels["steps"] if s["step"] != "appendix_lift"]
    labels["marks"] = []
    (folder / "labels.json").write_text(json.dumps(labels))
    back = read_invivo_episode(folder)
    assert back.phase_boundaries_s is None
    assert any("missing phases ['lift']" in r for r in back.issues)


def test_pedal_changes_come_from_the_exact_events_else_from_the_100_hz_state(folder, episode):
    with h5py.File(folder / "energy.h5", "a") as f:
        del f["event"]
    back = read_invivo_episode(folder)
    # From the 100 Hz samples: each change within one sample period after the exact event.
    assert np.all(back.pedal_pressed == episode.pedal_pressed)
    assert np.all((back.pedal_times_s >= episode.pedal_times_s - 1e-9) & (back.pedal_times_s - episode.pedal_times_s <= 0.0101))


def test_discovery_finds_batch_and_episode_folders(folder, tmp_path):
    assert [s.name for s in episode_sources(tmp_path / "invivo")] == [f"batch_0001/{NAME}"]


def test_an_episode_whose_streams_stop_before_the_labelled_cut_ends_early(folder):
    labels = json.loads((folder / "labels.json").read_text())
    labels["steps"][-1]["t1"] += 3.0
    (folder / "labels.json").write_text(json.dumps(labels))
    reasons = check_episode(read_invivo_episode(folder)).reasons
    assert any(r.startswith("ends early: the streams stop 3.") for r in reasons)


def test_a_video_shorter_than_its_stamps_or_corrupt_is_reported(tmp_path, episode):
    folder = write_invivo_episode(tmp_path / NAME, episode, video_frames=synthetic_frames(30, 48, 80))
    reasons = check_episode(read_invivo_episode(folder)).reasons
    assert f"truncated: camera.mp4 has 30 of the {len(episode.frame_times_s)} frames camera.h5 stamps" in reasons
    (folder / "camera.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42 cut short")
    reasons = check_episode(read_invivo_episode(folder)).reasons
    assert any(r.startswith("unreadable video: cannot open video") and "camera.mp4" in r for r in reasons)


def test_a_camera_mp4_that_is_not_a_regular_file_is_not_opened(folder):
    (folder / "camera.mp4").mkdir()
    back = read_invivo_episode(folder)
    assert back.video_path is None
    assert "camera.mp4 is a folder, not a regular file; not read" in back.issues
    assert back.metadata["video_problem"] == "camera.mp4 is not a regular file"  # as the ex-vivo reader says
    (folder / "camera.mp4").rmdir()
    assert read_invivo_episode(folder).metadata["video_problem"] == "no camera.mp4 (the policy's image)"


@pytest.mark.parametrize("dataset, change, message", [
    ("raw_quat", lambda q: q[:, :3], r"D3.h5:raw_quat: shape \(\d+, 3\), expected 4 columns"),
    ("pc_recv", lambda t: np.stack([t, t], 1), r"D3.h5:pc_recv: shape \(\d+, 2\), expected \(N,\)"),
    ("rcm_position", lambda p: p[:, 0], r"D3.h5:rcm_position: shape \(\d+,\), expected \(N, 3\)")])
def test_a_logger_row_dataset_of_the_wrong_shape_is_refused_naming_it(folder, dataset, change, message):
    with h5py.File(folder / "D3.h5", "a") as f:
        value = change(f[dataset][()])
        del f[dataset]
        f[dataset] = value
    with pytest.raises(CorpusError, match=message):
        read_invivo_episode(folder)
