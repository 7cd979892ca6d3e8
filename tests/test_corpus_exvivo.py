"""The released ex-vivo layout (CORPORA.md): write → read round trip and each known issue."""

import json

import h5py
import numpy as np
import pytest

from lapdrake.contract import ARMS
from lapdrake.corpus.align import align_arm
from lapdrake.corpus.discover import episode_sources
from lapdrake.corpus.episode import CorpusError
from lapdrake.corpus.exvivo import DATASETS, ExvivoCorpus, read_exvivo_episode, write_exvivo_session
from lapdrake.corpus.quality import check_episode
from lapdrake.corpus.synthetic import EXVIVO_STANDIN, make_episode, synthetic_frames
from lapdrake.geometry import wrap_angle
from lapdrake.latency import EXVIVO

NAMES = ["20260712_101500", "20260712_101700"]


@pytest.fixture(scope="module")
def episodes():
    return [make_episode("exvivo", duration_s=4.0, seed=s, name=NAMES[s]) for s in range(2)]


@pytest.fixture
def corpus(tmp_path, episodes):
    frames = {ep.name: synthetic_frames(len(ep.frame_times_s), 48, 80) for ep, _ in episodes}
    return write_exvivo_session(tmp_path / "exvivo", [ep for ep, _ in episodes], video_frames=frames)


def _logger(corpus, arm, name):
    return corpus / "MCU" / {"left": "4_left_gripper", "right": "5_right_cutter"}[arm] / f"episode_{name}.h5"


def test_the_corpus_is_written_and_read_exactly_as_published(corpus, episodes):
    for name in NAMES:
        for arm in ARMS:
            with h5py.File(_logger(corpus, arm, name)) as f:
                assert set(f) == set(DATASETS)
                assert f["raw_quat"].shape[1] == 4 and f["rcm_position"].shape[1] == 3
                assert 0 <= f["grip"][()].min() and f["grip"][()].max() <= 100
                assert np.median(f["dist"][()]) > 10  # insertion depth in mm
        assert (corpus / "Blackmagic" / f"episode_hyperdeck_{name}.mp4").exists()
        assert (corpus / "Blackmagic" / f"episode_hyperdeck_{name}.h5").exists()
    [labels] = list((corpus / "labels").glob("*_step_labels_final.jsonl"))
    assert labels.name == "260712_step_labels_final.jsonl"
    records = [json.loads(line) for line in labels.read_text().splitlines()]
    assert [r["episode"] for r in records] == [f"episode_{n}" for n in NAMES]
    assert [s["step"] for s in records[0]["steps"]] == ["grasp_approach", "lift", "cut_approach", "cut"]
    assert ExvivoCorpus(corpus).episode_names == NAMES
    for ep, _ in episodes:
        back = read_exvivo_episode(corpus, ep.name)
        assert back.generation == "exvivo" and back.issues == ()
        np.testing.assert_allclose(back.frame_times_s, ep.frame_times_s, atol=1e-6)
        np.testing.assert_allclose(back.phase_boundaries_s, ep.phase_boundaries_s)
        assert back.video_path == corpus / "Blackmagic" / f"episode_hyperdeck_{ep.name}.mp4"
        for arm in ARMS:
            for channel in ("imu", "tof", "hall"):
                x, y = ep.loggers[arm][channel], back.loggers[arm][channel]
                np.testing.assert_array_equal(y.host_time_s, x.host_time_s)
                np.testing.assert_allclose(y.board_time_s, x.board_time_s, atol=1e-12)
            np.testing.assert_allclose(back.loggers[arm]["imu"].values[:, :4], ep.loggers[arm]["imu"].values[:, :4])
            np.testing.assert_allclose(back.loggers[arm]["tof"].values, ep.loggers[arm]["tof"].values, atol=1e-12)
            np.testing.assert_allclose(back.loggers[arm]["hall"].values[:, 0], ep.loggers[arm]["hall"].values[:, 0],
                                       atol=1e-12)
        assert check_episode(back).ok, check_episode(back)


def test_the_180_degree_imu_mount_is_undone_by_the_compensator(corpus, episodes):
    ep, truth = episodes[0]
    back = read_exvivo_episode(corpus, ep.name)
    assert back.imu_mount_roll_rad == pytest.approx(np.pi)
    t_img = back.frame_times_s
    capture = t_img - EXVIVO_STANDIN.endoscope_L_s
    track = align_arm(back.loggers["left"], t_img, EXVIVO, back.shaft_length_m("left"), back.imu_mount_roll_rad)
    roll_error = wrap_angle(track.tip_state[:, 0] - truth.tip_state(capture)[:, 0, 0])
    assert np.sqrt(np.mean(roll_error[track.valid] ** 2)) < np.radians(3.0)  # motion blur of a 60 Hz log
    ignoring_mount = align_arm(back.loggers["left"], t_img, EXVIVO, 0.3, 0.0)
    flipped = wrap_angle(ignoring_mount.tip_state[:, 0] - truth.tip_state(capture)[:, 0, 0])
    assert np.all(np.abs(np.abs(flipped[track.valid]) - np.pi) < np.radians(10.0))


def test_an_episode_truncated_in_every_stream_is_reported(corpus, episodes):
    last = episodes[-1][0]
    cut_at = last.frame_times_s[len(last.frame_times_s) // 2]
    for arm in ARMS:
        with h5py.File(_logger(corpus, arm, last.name), "a") as f:
            keep = f["timestamp"][:] <= cut_at
            for k in DATASETS:
                data = f[k][:][keep]
                del f[k]
                f[k] = data
    report = check_episode(read_exvivo_episode(corpus, last.name))
    assert not report.ok
    assert any(r.startswith("truncated: left imu ends") for r in report.reasons)
    assert check_episode(read_exvivo_episode(corpus, episodes[0][0].name)).ok


def test_a_clip_shorter_than_its_labels_is_reported_truncated(corpus, episodes):
    ep = episodes[0][0]
    from lapdrake.corpus.video import write_mp4
    write_mp4(corpus / "Blackmagic" / f"episode_hyperdeck_{ep.name}.mp4", synthetic_frames(30, 48, 80), 30)
    back = read_exvivo_episode(corpus, ep.name)
    assert len(back.frame_times_s) == 30
    assert any(r.startswith("truncated: Blackmagic/") for r in check_episode(back).reasons)


def test_the_releases_listed_truncated_episodes_are_named(tmp_path, episodes):
    ep = episodes[0][0]
    import dataclasses
    listed = dataclasses.replace(ep, name="20260712_164329")
    root = write_exvivo_session(tmp_path / "x", [listed])
    reasons = check_episode(read_exvivo_episode(root, "20260712_164329")).reasons
    assert any("listed as truncated in every stream by the release" in r for r in reasons)


def test_datasets_of_unequal_length_are_cut_and_reported(corpus, episodes):
    name = episodes[0][0].name
    with h5py.File(_logger(corpus, "right", name), "a") as f:
        data = f["dist"][:-25]
        del f["dist"]
        f["dist"] = data
    ep = read_exvivo_episode(corpus, name)
    assert any(f"datasets of unequal length in 5_right_cutter/episode_{name}.h5" in r for r in ep.issues)
    assert not check_episode(ep).ok


def test_an_unreadable_or_missing_logger_file_is_a_clear_error(corpus, episodes):
    name = episodes[0][0].name
    path = _logger(corpus, "left", name)
    path.write_bytes(path.read_bytes()[:2048])
    with pytest.raises(CorpusError, match=f"unreadable 4_left_gripper/episode_{name}.h5"):
        read_exvivo_episode(corpus, name)
    path.unlink()
    with pytest.raises(CorpusError, match="no left logger file"):
        read_exvivo_episode(corpus, name)


def test_labels_preparing_is_dropped_and_a_line_cut_mid_write_is_skipped(corpus, episodes):
    [labels] = list((corpus / "labels").glob("*.jsonl"))
    first, second = labels.read_text().splitlines()
    record = json.loads(first)
    t0 = record["steps"][0]["t0"]
    record["steps"].insert(0, {"step": "preparing", "f0": 0, "f1": 0, "t0": t0 - 1.0, "t1": t0})
    labels.write_text(json.dumps(record) + "\n" + second[:40])
    corpus_ = ExvivoCorpus(corpus)
    np.testing.assert_allclose(corpus_.episode(NAMES[0]).phase_boundaries_s, episodes[0][0].phase_boundaries_s)
    unlabelled = corpus_.episode(NAMES[1])
    assert unlabelled.phase_boundaries_s is None and "no labels line" in unlabelled.issues
    # Without its labels line the clip's frame count comes from the video itself.
    assert len(unlabelled.frame_times_s) == len(episodes[1][0].frame_times_s)


def test_discovery_lists_every_episode_of_a_corpus_in_a_tree(corpus, episodes, tmp_path):
    assert [s.name for s in episode_sources(tmp_path)] == [f"exvivo/{n}" for n in NAMES]
    assert episode_sources(corpus)[1].load().name == NAMES[1]


def test_a_clip_that_is_not_a_regular_file_is_not_opened(corpus, episodes):
    name = episodes[0][0].name
    clip = corpus / "Blackmagic" / f"episode_hyperdeck_{name}.mp4"
    clip.unlink()
    clip.mkdir()
    ep = read_exvivo_episode(corpus, name)
    assert ep.video_path is None
    assert f"Blackmagic/{clip.name} is a folder, not a regular file; not read" in ep.issues
    assert ep.metadata["video_problem"] == f"Blackmagic/{clip.name} is not a regular file"
    clip.rmdir()
    assert read_exvivo_episode(corpus, name).metadata["video_problem"] == f"no clip Blackmagic/{clip.name} (the policy's image)"


@pytest.mark.parametrize("dataset, change, message", [
    ("raw_quat", lambda q: q[:, :3], r":raw_quat: shape \(\d+, 3\), expected 4 columns"),
    ("grip", lambda t: np.stack([t, t], 1), r":grip: shape \(\d+, 2\), expected \(N,\)"),
    ("rcm_position", lambda p: p[:, 0], r":rcm_position: shape \(\d+,\), expected \(N, 3\)")])
def test_a_logger_row_dataset_of_the_wrong_shape_is_refused_naming_it(corpus, episodes, dataset, change, message):
    name = episodes[0][0].name
    with h5py.File(_logger(corpus, "left", name), "a") as f:
        value = change(f[dataset][()])
        del f[dataset]
        f[dataset] = value
    with pytest.raises(CorpusError, match=f"4_left_gripper/episode_{name}.h5" + message):
        read_exvivo_episode(corpus, name)
