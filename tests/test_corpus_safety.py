"""Corpus input is distrusted and exports are never lost or half-written (issue: bad input)."""

import os

import numpy as np
import pytest

from lapdrake.cli import main
from lapdrake.corpus.discover import episode_sources
from lapdrake.corpus.episode import CorpusError
from lapdrake.corpus.export import export_path, write_npz_atomically
from lapdrake.corpus.invivo import write_invivo_episode
from lapdrake.corpus.mcap_episode import read_mcap_episode, write_mcap_episode
from lapdrake.corpus.synthetic import make_episode


@pytest.fixture(scope="module")
def episode():
    return make_episode("invivo", duration_s=3.0, seed=1, name="20260915_091500")[0]


@pytest.mark.parametrize("name", ["../../../x", "/etc/passwd", "a/../../b", ".", ""])
def test_an_episode_name_never_escapes_the_export_folder(tmp_path, name):
    with pytest.raises(CorpusError, match="export folder"):
        export_path(tmp_path / "out", name)
    assert export_path(tmp_path / "out", "batch_0001/20260915_091500") == \
        tmp_path / "out" / "batch_0001" / "20260915_091500.npz"


def test_a_stopped_write_leaves_no_half_written_export(tmp_path):
    class Unsaveable:
        def __array__(self, *args, **kwargs):
            raise KeyboardInterrupt  # the user stops the export mid-write
    out = tmp_path / "ep.npz"
    write_npz_atomically(out, {"a": np.arange(3)})
    with pytest.raises(KeyboardInterrupt):
        write_npz_atomically(out, {"a": np.arange(5), "b": Unsaveable()})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.npz"]
    np.testing.assert_array_equal(np.load(out)["a"], np.arange(3))  # the earlier export is intact


def test_a_symlink_loop_lists_each_episode_once(tmp_path, episode):
    write_invivo_episode(tmp_path / "corpus" / "batch_0001" / episode.name, episode)
    os.symlink(tmp_path / "corpus", tmp_path / "corpus" / "batch_0001" / "loop")
    os.symlink(tmp_path / "corpus" / "batch_0001", tmp_path / "corpus" / "again")
    assert [s.name for s in episode_sources(tmp_path / "corpus")] == [f"batch_0001/{episode.name}"]


def test_reexport_removes_the_pairs_of_an_episode_now_skipped(tmp_path, episode, capsys):
    folder = write_invivo_episode(tmp_path / "corpus" / episode.name, episode)
    out = tmp_path / "pairs"
    assert main(["replay", str(tmp_path / "corpus"), "--export", str(out)]) == 0
    assert (out / f"{episode.name}.npz").exists()
    (out / "notes.npz").write_bytes(b"a user's own file")
    (folder / "labels.json").unlink()   # now unfit for training
    assert main(["replay", str(tmp_path / "corpus"), "--export", str(out)]) == 1   # nothing replayed
    printed = capsys.readouterr().out
    assert f"removed stale {out / (episode.name + '.npz')}" in printed
    assert sorted(p.name for p in out.iterdir()) == ["notes.npz"]


def test_an_export_folder_that_cannot_be_written_fails_before_any_work(tmp_path, episode, capsys):
    write_invivo_episode(tmp_path / "corpus" / episode.name, episode)
    (tmp_path / "file").write_text("not a folder")
    assert main(["replay", str(tmp_path / "corpus"), "--export", str(tmp_path / "file" / "pairs")]) == 2
    assert "cannot write --export" in capsys.readouterr().err


def test_a_flipped_byte_in_a_recording_is_an_error_not_packet_loss(tmp_path, episode):
    from lapdrake.corpus.synthetic import synthetic_frames
    recording = write_mcap_episode(tmp_path / "ep.mcap", episode,
                                   video_frames=list(synthetic_frames(len(episode.frame_times_s), 24, 40)))
    data = bytearray(recording.read_bytes())
    data[len(data) // 2] ^= 0xFF
    recording.write_bytes(bytes(data))
    with pytest.raises(CorpusError):
        read_mcap_episode(recording)


def test_an_episode_without_one_valid_frame_is_not_replayed(tmp_path, episode, capsys):
    import dataclasses
    # The endoscope clip starts after the loggers stop: no frame has samples around it.
    late = dataclasses.replace(episode, frame_times_s=episode.frame_times_s + 100.0,
                               phase_boundaries_s=episode.phase_boundaries_s)
    write_invivo_episode(tmp_path / "corpus" / late.name, late)
    assert main(["replay", str(tmp_path / "corpus"), "--export", str(tmp_path / "pairs")]) == 1
    printed = capsys.readouterr().out
    assert "replayed 0 of 1" in printed and "skipped" in printed


def test_a_bad_latency_file_is_one_line_and_exit_2(tmp_path, episode, capsys):
    write_invivo_episode(tmp_path / "corpus" / episode.name, episode)
    bad = tmp_path / "latency.yaml"
    bad.write_text("attitude: {L_ms: 6}\ndepth: {L_ms: 20}\nendoscope_ms: 55\n")
    assert main(["replay", str(tmp_path / "corpus"), "--latency", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "missing ['jaw']" in err and str(bad) in err


def test_a_video_linked_from_outside_the_corpus_is_not_used(tmp_path, episode):
    from lapdrake.corpus.invivo import read_invivo_episode
    from lapdrake.corpus.synthetic import synthetic_frames
    from lapdrake.corpus.video import write_mp4
    folder = write_invivo_episode(tmp_path / "corpus" / episode.name, episode)
    outside = tmp_path / "elsewhere.mp4"
    write_mp4(outside, synthetic_frames(len(episode.frame_times_s), 24, 40), 30)
    os.symlink(outside, folder / "camera.mp4")
    back = read_invivo_episode(folder)
    assert back.video_path is None
    assert any("camera.mp4 resolves outside the corpus folder" in r for r in back.issues)


def test_read_datasets_cuts_to_the_shortest_and_names_what_is_missing(tmp_path):
    import h5py
    from lapdrake.corpus import checks
    path = tmp_path / "energy.h5"
    with h5py.File(path, "w") as f:
        f["timestamp"] = np.arange(5.0)
        f["state"] = np.array([0, 1, 1, 0], np.uint8)
    arrays, cut = checks.read_datasets(path, ("timestamp", "state"))
    assert [len(v) for v in arrays.values()] == [4, 4]
    assert cut and cut[0].startswith("truncated: datasets of unequal length in energy.h5")
    with pytest.raises(CorpusError, match="energy.h5:event/: missing"):
        checks.read_datasets(path, ("timestamp", "state"), group="event")
    with pytest.raises(CorpusError, match="energy.h5:latency_ms: missing"):
        checks.read_datasets(path, ("state", "latency_ms"))
