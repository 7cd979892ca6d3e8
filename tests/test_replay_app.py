"""`lapdrake replay`: batch export of training pairs, skipping bad episodes, Meshcat playback."""

import argparse

import numpy as np
import pytest

from lapdrake import contract
from lapdrake.apps import replay
from lapdrake.cli import main
from lapdrake.corpus.exvivo import write_exvivo_session
from lapdrake.corpus.invivo import write_invivo_episode
from lapdrake.corpus.synthetic import make_episode, synthetic_frames


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("corpus")
    good, _ = make_episode("invivo", duration_s=4.0, seed=1, name="ep_good")
    write_invivo_episode(root / "invivo" / "ep_good", good, video_frames=synthetic_frames(120, 48, 80))
    unlabelled, _ = make_episode("invivo", duration_s=3.0, seed=2, name="ep_unlabelled")
    folder = write_invivo_episode(root / "invivo" / "ep_unlabelled", unlabelled)
    (folder / "labels.json").unlink()
    broken, _ = make_episode("invivo", duration_s=3.0, seed=3, name="ep_broken")
    folder = write_invivo_episode(root / "invivo" / "ep_broken", broken)
    (folder / "G7.h5").write_bytes(b"not an hdf5 file")
    clips = [make_episode("exvivo", duration_s=3.0, seed=s, name=name)[0]
             for s, name in ((4, "20260712_101500"), (5, "20260712_101600"))]
    write_exvivo_session(root / "exvivo_day2", clips)
    return root


def test_batch_exports_good_episodes_and_reports_bad_ones(corpus, tmp_path, capsys):
    out = tmp_path / "pairs"
    assert main(["replay", str(corpus), "--export", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "skipped invivo/ep_unlabelled: missing phase labels" in printed
    assert "skipped invivo/ep_broken: unreadable G7.h5" in printed
    assert "replayed 3 of 5 episodes" in printed
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*.npz")) == [
        "exvivo_day2/20260712_101500.npz", "exvivo_day2/20260712_101600.npz", "invivo/ep_good.npz"]


def test_export_npz_keys_and_shapes(corpus, tmp_path):
    out = tmp_path / "pairs"
    assert main(["replay", str(corpus / "invivo" / "ep_good"), "--export", str(out)]) == 0
    data = np.load(out / "ep_good.npz")
    n = len(data["t"])
    assert n == 120  # 4 s at 30 fps
    assert {"t", "frame_index", "obs", "obs_names", "actions", "action_names", "phase", "phase_fraction",
            "time_to_boundary", "valid", "video"} <= set(data.files)
    assert data["obs"].shape == (n, len(contract.OBS_NAMES))
    assert data["actions"].shape == (n, contract.CHUNK_LENGTH, len(contract.ACTION_NAMES))
    assert tuple(data["obs_names"]) == contract.OBS_NAMES
    assert tuple(data["action_names"]) == contract.ACTION_NAMES
    assert data["phase"].shape == data["phase_fraction"].shape == data["time_to_boundary"].shape == (n,)
    assert data["phase"][0] == 0 and data["phase"][-1] == len(contract.PHASES) - 1
    assert np.all(np.diff(data["phase"]) >= 0)
    assert (out / str(data["video"])).resolve() == (corpus / "invivo" / "ep_good" / "camera.mp4").resolve()
    actions = data["actions"]
    np.testing.assert_array_equal(actions[:, 0, [0, 1, 2, 3, 5, 6, 7, 8]], 0.0)  # deltas from the anchor
    jaw_left = actions[:, :, contract.ACTION_NAMES.index("left.jaw")]
    assert jaw_left.max() > 0.9 and jaw_left.min() < 0.1  # the grasper closes
    energy = actions[:, :, contract.ACTION_NAMES.index("right.energy")]
    assert set(np.unique(energy)) == {0.0, 1.0}
    assert data["valid"].mean() > 0.9


def test_the_exported_chunks_load_in_the_training_dataset(corpus, tmp_path):
    from lapdrake.learning.dataset import load_episode
    out = tmp_path / "pairs"
    main(["replay", str(corpus / "invivo" / "ep_good"), "--export", str(out)])
    loaded = load_episode(out / "ep_good.npz", 48, 80)
    assert loaded.frames.shape[1:] == (48, 80, 3) and len(loaded) == 120


def test_a_path_that_is_not_a_folder_fails_cleanly(tmp_path, capsys):
    assert main(["replay", str(tmp_path / "nothing")]) == 2   # an input error (lapdrake.cli exit-status policy)
    assert "is neither a folder nor an MCAP recording" in capsys.readouterr().err


def test_meshcat_playback_draws_both_shafts(corpus):
    from pydrake.geometry import Meshcat
    from lapdrake.corpus.discover import load_episode
    from lapdrake.latency import INVIVO
    meshcat = Meshcat()
    episode = load_episode(corpus / "invivo" / "ep_good")
    shown = replay.replay_in_meshcat(episode, INVIVO, meshcat, realtime_rate=0.0, video=False)
    # The compensator emits the newest frame whose depth samples have arrived; when two become ready at
    # one 60 Hz update the older is not drawn. Most of the 120 frames are.
    assert shown > 0.6 * len(episode.frame_times_s)
    for arm in contract.ARMS:
        assert meshcat.HasPath(f"/replay/{arm}/shaft") and meshcat.HasPath(f"/replay/{arm}/trocar")
    parser = argparse.ArgumentParser()
    replay.add_arguments(parser)
    assert parser.parse_args(["x", "--meshcat"]).meshcat
