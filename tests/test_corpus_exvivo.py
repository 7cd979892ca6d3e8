"""The ex-vivo session layout: write → read round trip and each quirk."""

import json

import h5py
import numpy as np
import pytest

from lapdrake.contract import ARMS
from lapdrake.corpus.align import align_arm
from lapdrake.corpus.discover import episode_sources
from lapdrake.corpus.episode import CorpusError
from lapdrake.corpus.exvivo import DATASETS, ExvivoSession, read_exvivo_episode, write_exvivo_session
from lapdrake.corpus.quality import check_episode
from lapdrake.corpus.synthetic import EXVIVO_STANDIN, make_episode, synthetic_frames
from lapdrake.geometry import wrap_angle
from lapdrake.latency import EXVIVO


@pytest.fixture(scope="module")
def episodes():
    return [make_episode("exvivo", duration_s=4.0, seed=s, name=f"clip{s:03d}") for s in range(2)]


@pytest.fixture
def session(tmp_path, episodes):
    frames = {ep.name: synthetic_frames(4) for ep, _ in episodes}
    return write_exvivo_session(tmp_path / "day2", [ep for ep, _ in episodes], video_frames=frames)


def test_round_trip_reads_back_what_was_written(session, episodes):
    with h5py.File(session / "grasper.h5") as f:
        assert set(f) == set(DATASETS)
        assert f.attrs["side"] == "left"
        assert f["raw_quat"].shape[1] == 4 and f["rcm_position"].shape[1] == 3
    assert [json.loads(line)["episode"] for line in (session / "clips.jsonl").read_text().splitlines()] == \
        ["clip000", "clip001"]
    for ep, _ in episodes:
        back = read_exvivo_episode(session, ep.name)
        assert back.generation == "exvivo" and back.issues == ()
        np.testing.assert_allclose(back.frame_times_s, ep.frame_times_s, atol=1e-9)
        np.testing.assert_array_equal(back.phase_boundaries_s, ep.phase_boundaries_s)
        assert back.video_path == session / "video" / f"{ep.name}.mp4"
        for arm in ARMS:
            for channel in ("imu", "tof", "hall"):
                x, y = ep.loggers[arm][channel], back.loggers[arm][channel]
                np.testing.assert_array_equal(y.host_time_s, x.host_time_s)  # clips are far apart
                np.testing.assert_allclose(y.board_time_s, x.board_time_s, atol=1e-12)
            np.testing.assert_allclose(back.loggers[arm]["imu"].values[:, :4], ep.loggers[arm]["imu"].values[:, :4])
            np.testing.assert_allclose(back.loggers[arm]["tof"].values, ep.loggers[arm]["tof"].values, atol=1e-15)
            # grip is an integer ADC count: the aperture comes back through the fitted calibration.
            np.testing.assert_allclose(back.loggers[arm]["hall"].values, ep.loggers[arm]["hall"].values, atol=1e-6)
        assert check_episode(back).ok, check_episode(back)


def test_the_180_degree_imu_mount_is_undone_by_the_compensator(session, episodes):
    ep, truth = episodes[0]
    back = read_exvivo_episode(session, ep.name)
    assert back.imu_mount_roll_rad == pytest.approx(np.pi)
    t_img = back.frame_times_s
    capture = t_img - EXVIVO_STANDIN.endoscope_L_s
    track = align_arm(back.loggers["left"], t_img, EXVIVO, back.shaft_length_m("left"), back.imu_mount_roll_rad)
    roll_error = wrap_angle(track.tip_state[:, 0] - truth.tip_state(capture)[:, 0, 0])
    assert np.sqrt(np.mean(roll_error[track.valid] ** 2)) < np.radians(3.0)  # motion blur of a 60 Hz log
    ignoring_mount = align_arm(back.loggers["left"], t_img, EXVIVO, 0.3, 0.0)
    flipped = wrap_angle(ignoring_mount.tip_state[:, 0] - truth.tip_state(capture)[:, 0, 0])
    assert np.all(np.abs(np.abs(flipped[track.valid]) - np.pi) < np.radians(10.0))


def test_a_truncated_last_episode_is_reported(session, episodes):
    last = episodes[-1][0]
    cut_at = last.frame_times_s[len(last.frame_times_s) // 2]
    for name in ("grasper.h5", "cutter.h5"):
        with h5py.File(session / name, "a") as f:
            keep = f["timestamp"][:] <= cut_at
            for k in DATASETS:
                data = f[k][:][keep]
                del f[k]
                f[k] = data
    report = check_episode(read_exvivo_episode(session, last.name))
    assert not report.ok
    assert any(r.startswith("truncated: left imu ends") for r in report.reasons)
    assert check_episode(read_exvivo_episode(session, episodes[0][0].name)).ok


def test_datasets_of_unequal_length_are_cut_and_reported(session, episodes):
    with h5py.File(session / "cutter.h5", "a") as f:
        data = f["dist"][:-25]
        del f["dist"]
        f["dist"] = data
    ep = read_exvivo_episode(session, episodes[0][0].name)
    assert any("datasets of unequal length in cutter.h5" in r for r in ep.issues)
    assert not check_episode(ep).ok


def test_unreadable_board_file_is_a_clear_error(session, episodes):
    path = session / "grasper.h5"
    path.write_bytes(path.read_bytes()[:2048])
    with pytest.raises(CorpusError, match="unreadable grasper.h5"):
        read_exvivo_episode(session, episodes[0][0].name)


def test_missing_phase_line_and_cut_jsonl_line(session, episodes):
    lines = (session / "phases.jsonl").read_text().splitlines()
    (session / "phases.jsonl").write_text(lines[0] + "\n" + lines[1][:20])  # last line cut mid-write
    s = ExvivoSession(session)
    assert s.episode(episodes[1][0].name).phase_boundaries_s is None
    assert s.episode(episodes[0][0].name).phase_boundaries_s is not None


def test_discovery_lists_every_clip_of_a_session_in_a_tree(session, episodes, tmp_path):
    names = [s.name for s in episode_sources(tmp_path)]
    assert names == ["day2/clip000", "day2/clip001"]
    assert episode_sources(session)[1].load().name == "clip001"
