"""`lapdrake export --format lerobot`: training pairs as a LeRobotDataset v3.0.

LeRobot itself does not install here (its current release needs Python >= 3.12 and torch < 2.12, the
last Python 3.11 one pulls torch 2.10 and its dataset module imports torchvision, which does not import
beside torch 2.13), so the layout is checked with pyarrow against what lerobot.datasets writes and
reads (utils.py, dataset_metadata.py, dataset_writer.py, io_utils.py and the v2.1 -> v3.0 conversion
script, lerobot 0.4.4 and main). Where HF `datasets`, pandas and PyAV are importable,
`test_reads_back_the_way_lerobot_reads_it` also goes through LeRobot's own reading calls.
"""

import dataclasses
import json

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from lapdrake import contract
from lapdrake.cli import main
from lapdrake.corpus.invivo import write_invivo_episode
from lapdrake.lerobot_export import VIDEO_KEY, export_lerobot
from lapdrake.corpus.synthetic import make_episode, synthetic_frames
from lapdrake.latency import default_latency_table
from lapdrake.replay import replay_batch
from lapdrake.corpus.discover import episode_sources

SIZE = (160, 96)  # width, height of the stored video (small: the test encodes every frame)
TASK = "appendectomy (test)"


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    corpus = tmp_path_factory.mktemp("corpus")
    for seed, duration_s in ((1, 2.0), (2, 2.5)):
        episode, _ = make_episode("invivo", duration_s=duration_s, seed=seed, name=f"ep{seed}")
        write_invivo_episode(corpus / f"ep{seed}", episode, video_frames=synthetic_frames(int(30 * duration_s), 48, 80))
    out = tmp_path_factory.mktemp("pairs")
    report = replay_batch(episode_sources(corpus), export=out, progress=False)
    assert report.done == 2, report.skipped
    return out


@pytest.fixture(scope="module")
def dataset(pairs, tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot") / "ds"
    result = export_lerobot(pairs, root, task=TASK, image_size=SIZE)
    assert (result.episodes, result.frames, result.fps) == (2, 60 + 75, 30)
    return root


def _info(root):
    return json.loads((root / "meta/info.json").read_text())


def test_writes_the_v30_layout(dataset):
    files = sorted(p.relative_to(dataset).as_posix() for p in dataset.rglob("*") if p.is_file())
    assert files == ["data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet",
                     "meta/info.json", "meta/stats.json", "meta/tasks.parquet",
                     f"videos/{VIDEO_KEY}/chunk-000/file-000.mp4"]
    info = _info(dataset)
    assert info["codebase_version"] == "v3.0" and info["fps"] == 30
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (2, 135, 1)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    assert info["splits"] == {"train": "0:2"}
    features = info["features"]
    assert {"timestamp", "frame_index", "episode_index", "index", "task_index"} <= set(features)
    assert features[VIDEO_KEY]["dtype"] == "video" and features[VIDEO_KEY]["shape"] == [96, 160, 3]
    assert features["observation.state"]["names"] == list(contract.OBS_NAMES)
    assert features["action"]["shape"] == [contract.CHUNK_LENGTH * len(contract.ACTION_NAMES)]

    # One data row per frame; one column per non-video feature, vectors as fixed-size lists.
    data = pq.read_table(dataset / "data/chunk-000/file-000.parquet")
    assert set(data.column_names) == {k for k, f in features.items() if f["dtype"] != "video"}
    assert data.num_rows == 135
    for key, ft in features.items():
        if ft["dtype"] != "video" and ft["shape"] != [1]:
            assert data.schema.field(key).type.list_size == ft["shape"][0], key
    assert data.schema.field("timestamp").type == "float"  # float32, as LeRobot's DEFAULT_FEATURES
    assert np.array_equal(data["index"].to_numpy(), np.arange(135))

    # Episodes: contiguous frame ranges, back-to-back video segments, the data and video file indices.
    episodes = pq.read_table(dataset / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in episodes] == [0, 1]
    assert [(e["dataset_from_index"], e["dataset_to_index"], e["length"]) for e in episodes] == [
        (0, 60, 60), (60, 135, 75)]
    assert [e["tasks"] for e in episodes] == [[TASK], [TASK]]
    v = f"videos/{VIDEO_KEY}"
    segments = [t for e in episodes for t in (e[f"{v}/from_timestamp"], e[f"{v}/to_timestamp"])]
    assert segments == pytest.approx([0.0, 2.0, 2.0, 4.5])
    for e in episodes:
        assert e["data/chunk_index"] == e["data/file_index"] == e[f"{v}/chunk_index"] == e[f"{v}/file_index"] == 0
        assert e["meta/episodes/chunk_index"] == e["meta/episodes/file_index"] == 0
        assert e["stats/observation.state/mean"] and e["stats/action/count"] == [e["length"]]

    # Tasks: the pandas index "task" (LeRobot reads tasks.parquet with pandas and indexes it by task).
    tasks = pq.read_table(dataset / "meta/tasks.parquet")
    assert tasks["task"].to_pylist() == [TASK] and tasks["task_index"].to_pylist() == [0]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]

    # The video holds every frame at the dataset's rate.
    capture = cv2.VideoCapture(str(dataset / f"{v}/chunk-000/file-000.mp4"))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == 135 and capture.get(cv2.CAP_PROP_FPS) == 30
    capture.release()

    # Stats: every feature, LeRobot's keys; images per channel, shaped (3, 1, 1).
    stats = json.loads((dataset / "meta/stats.json").read_text())
    assert set(stats) == set(features)
    assert set(stats["action"]) == {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
    assert np.shape(stats[VIDEO_KEY]["mean"]) == (3, 1, 1)
    assert stats["observation.state"]["count"] == [135]


def test_rows_are_the_training_pairs(dataset, pairs):
    data = pq.read_table(dataset / "data/chunk-000/file-000.parquet")
    first = data.filter(data["episode_index"].to_numpy() == 0)
    with np.load(pairs / "ep1.npz") as npz:
        assert np.array_equal(np.stack(first["observation.state"].to_numpy(zero_copy_only=False)), npz["obs"])
        actions = np.stack(first["action"].to_numpy(zero_copy_only=False))
        assert np.array_equal(actions.reshape(-1, contract.CHUNK_LENGTH, len(contract.ACTION_NAMES)), npz["actions"])
        assert np.array_equal(first["valid"].to_numpy(zero_copy_only=False), npz["valid"])
        assert np.array_equal(first["observation.phase"].to_numpy(), npz["phase"])
        assert first["camera_time_s"].to_numpy() == pytest.approx(npz["t"])
    assert first["timestamp"].to_numpy() == pytest.approx(np.arange(60) / 30, abs=1e-6)


def test_keeps_each_channels_latency_and_the_shift_applied(dataset):
    table = default_latency_table("invivo")
    meta = _info(dataset)["lapdrake"]
    [compensation] = meta["compensation"]
    assert compensation["episodes"] == [0, 1] and compensation["invert_lag"] is False
    assert compensation["latency_table"] == dataclasses.asdict(table)
    expected_shift_ms = {"attitude": 1e3 * table.shift_s("imu"), "depth": 1e3 * table.shift_s("tof"),
                         "jaw": 1e3 * table.shift_s("hall"), "energy": -table.endoscope_ms}
    assert compensation["shift_ms"] == pytest.approx(expected_shift_ms)
    assert meta["action_chunk"]["shape"] == [contract.CHUNK_LENGTH, len(contract.ACTION_NAMES)]
    assert 0.0 <= meta["max_clock_jitter_ms"] < 1e3 / 30
    # Per episode too, in the episodes table LeRobot loads (meta.episodes).
    episodes = pq.read_table(dataset / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["lapdrake/episode"] for e in episodes] == ["ep1", "ep2"]
    for e in episodes:
        assert {c: e[f"lapdrake/shift_ms/{c}"] for c in expected_shift_ms} == pytest.approx(expected_shift_ms)


def test_reads_back_the_way_lerobot_reads_it(dataset):
    """LeRobot's reading calls (lerobot.datasets io_utils / dataset_metadata / video_utils, pyav backend):
    the data parquet cast to its HF features, tasks via pandas, episodes via `Dataset.from_parquet`, a
    frame found at `from_timestamp + timestamp` within its 1e-4 s tolerance."""
    datasets = pytest.importorskip("datasets", reason="HF datasets (LeRobot's reader) is not installed")
    pd = pytest.importorskip("pandas")
    av = pytest.importorskip("av")
    info = _info(dataset)
    hf = {}
    for key, ft in info["features"].items():
        if ft["dtype"] == "video":
            continue
        hf[key] = (datasets.Value(ft["dtype"]) if ft["shape"] == [1] else
                   datasets.Sequence(length=ft["shape"][0], feature=datasets.Value(ft["dtype"])))
    data = datasets.Dataset.from_parquet([str(p) for p in sorted((dataset / "data").glob("*/*.parquet"))],
                                         features=datasets.Features(hf))
    assert len(data) == info["total_frames"]
    tasks = pd.read_parquet(dataset / "meta/tasks.parquet")
    assert tasks.index.name == "task" and tasks.iloc[data[70]["task_index"]].name == TASK
    episodes = datasets.Dataset.from_parquet(str(dataset / "meta/episodes/chunk-000/file-000.parquet"))
    ep = episodes[1]
    row = data[ep["dataset_from_index"] + 10]
    query_s = ep[f"videos/{VIDEO_KEY}/from_timestamp"] + row["timestamp"]
    path = dataset / info["video_path"].format(video_key=VIDEO_KEY, chunk_index=ep[f"videos/{VIDEO_KEY}/chunk_index"],
                                               file_index=ep[f"videos/{VIDEO_KEY}/file_index"])
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        assert int(stream.base_rate) == info["fps"] and stream.codec.canonical_name == "mpeg4"
        times = [float(frame.pts * stream.time_base) for frame in container.decode(stream)]
    assert min(abs(t - query_s) for t in times) < 1e-4


def test_old_npz_needs_the_table_it_was_made_with(pairs, tmp_path, capsys):
    old = tmp_path / "old"
    old.mkdir()
    with np.load(pairs / "ep1.npz") as npz:
        entries = {k: npz[k] for k in npz.files if k not in ("compensation", "video")}
    entries["video"] = np.array(str((pairs / str(np.load(pairs / "ep1.npz")["video"])).resolve()))
    np.savez(old / "ep1.npz", **entries)
    assert main(["export", "--format", "lerobot", str(old), "--out", str(tmp_path / "ds"), "--no-progress"]) == 2
    assert "export it again with `lapdrake replay --export`, or pass --latency" in capsys.readouterr().err
    table = tmp_path / "table.yaml"
    table.write_text("attitude: {L_ms: 5}\ndepth: {L_ms: 20, T_ms: 40}\njaw: {L_ms: 43}\nendoscope_ms: 55\n")
    assert main(["export", "--format", "lerobot", str(old), "--out", str(tmp_path / "ds"), "--latency", str(table),
                 "--image-size", "80x48", "--no-progress"]) == 0
    [compensation] = _info(tmp_path / "ds")["lapdrake"]["compensation"]
    assert compensation["shift_ms"]["depth"] == pytest.approx(60 - 55)


@pytest.mark.parametrize("pairs_arg, message", [
    ("/nonexistent/pairs", "no such folder /nonexistent/pairs"),
    ("{empty}", "no episode .npz files"),
])
def test_bad_input_is_one_line_and_exit_2(pairs_arg, message, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    code = main(["export", "--format", "lerobot", pairs_arg.format(empty=tmp_path / "empty"),
                 "--out", str(tmp_path / "ds")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1


def test_bad_image_size_is_refused_by_the_parser(pairs, tmp_path, capsys):
    assert main(["export", "--format", "lerobot", str(pairs), "--out", str(tmp_path / "ds"), "--image-size", "33x20"]) == 2
    err = capsys.readouterr().err   # one line, as every usage error (lapdrake.cli), and main returns its status
    assert "width and height must be positive and even" in err and len(err.strip().splitlines()) == 1


def test_refuses_a_dataset_folder_that_holds_data(pairs, dataset, capsys):
    assert main(["export", "--format", "lerobot", str(pairs), "--out", str(dataset), "--no-progress"]) == 2
    assert "is not empty (pass --overwrite to replace it)" in capsys.readouterr().err
    assert _info(dataset)["total_frames"] == 135  # untouched
