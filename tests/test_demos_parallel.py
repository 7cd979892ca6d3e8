"""`lapdrake demos --workers N`: one Ray task per demonstration, the released layout unchanged, resumable."""

import h5py
import numpy as np

from lapdrake.corpus.exvivo import ExvivoCorpus
from lapdrake.demos import episode_name, generate_demos
from lapdrake.tasks import Cluster
from lapdrake.scenario import load_scenario

DURATION_S = 1.0
SEEDS = (3, 4)


def _logger_arrays(root, name):
    with h5py.File(root / "MCU" / "4_left_gripper" / f"episode_{name}.h5") as f:
        return {k: np.asarray(f[k]) for k in ("timestamp", "dist", "grip", "raw_quat")}


def test_exvivo_demos_on_two_ray_workers_match_one_process_and_share_one_labels_file(local_ray, tmp_path, capsys):
    scenario = load_scenario()
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    generate_demos(scenario, serial, 1, "exvivo", SEEDS[0], duration_s=DURATION_S, progress=False)
    assert generate_demos(scenario, parallel, len(SEEDS), "exvivo", SEEDS[0], duration_s=DURATION_S,
                          progress=False, cluster=Cluster(workers=2)) == [parallel]
    names = [episode_name("exvivo", seed, DURATION_S) for seed in SEEDS]
    corpus = ExvivoCorpus(parallel)
    assert corpus.episode_names == names
    assert sorted(corpus.labels) == names          # both lines in the one shared labels file
    assert len(list((parallel / "labels").glob("*.jsonl"))) == 1
    for name in names:
        assert corpus.episode(name).issues == ()
    # The same seed gives the same recording in this process or in a Ray worker.
    one, two = _logger_arrays(serial, names[0]), _logger_arrays(parallel, names[0])
    for key in one:
        np.testing.assert_array_equal(one[key], two[key], err_msg=key)

    # Resumed: nothing on disk is simulated again (the files keep their times).
    mtimes = {p: p.stat().st_mtime_ns for p in parallel.rglob("*") if p.is_file()}
    capsys.readouterr()
    generate_demos(scenario, parallel, len(SEEDS), "exvivo", SEEDS[0], duration_s=DURATION_S, progress=False,
                   append=True, cluster=Cluster(workers=2))
    assert {p: p.stat().st_mtime_ns for p in parallel.rglob("*") if p.is_file()} == mtimes
