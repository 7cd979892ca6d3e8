"""`lapdrake corpus check`: one row per episode with its verdict and reasons, and the totals."""

import csv
import json

import h5py
import numpy as np
import pytest

from lapdrake.cli import main
from lapdrake.corpus.exvivo import write_exvivo_session
from lapdrake.corpus.inventory import clock_check, inventory, totals
from lapdrake.corpus.invivo import read_invivo_episode, write_invivo_episode
from lapdrake.corpus.synthetic import StandinLogger, make_episode


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    root = tmp_path_factory.mktemp("corpus")
    batch = root / "invivo" / "batch_0001"
    names = [f"20260915_0900{s:02d}" for s in range(6)]
    good, _ = make_episode("invivo", duration_s=4.0, seed=0, name=names[0])
    write_invivo_episode(batch / names[0], good, link_delay_s=0.003)
    swapped, _ = make_episode("invivo", duration_s=4.0, seed=1, name=names[1])
    write_invivo_episode(batch / names[1], swapped, session_sides={"left": "D3", "right": "G7"})
    lossy, _ = make_episode("invivo", duration_s=4.0, seed=2, name=names[2],
                            p=StandinLogger(loss_probability=0.08))
    write_invivo_episode(batch / names[2], lossy)
    slow, _ = make_episode("invivo", duration_s=4.0, seed=3, name=names[3], p=StandinLogger(imu_period_s=1 / 60))
    write_invivo_episode(batch / names[3], slow)
    unlabelled, _ = make_episode("invivo", duration_s=4.0, seed=4, name=names[4])
    (write_invivo_episode(batch / names[4], unlabelled) / "labels.json").unlink()
    broken, _ = make_episode("invivo", duration_s=4.0, seed=5, name=names[5])
    (write_invivo_episode(batch / names[5], broken) / "G7.h5").write_bytes(b"\x89HDF cut")
    saturated = batch / names[0]
    with h5py.File(saturated / "G7.h5", "a") as f:
        grip = f["grip"][()]
        grip[grip < 10] = 100.0
        f["grip"][...] = grip
    clips = [make_episode("exvivo", duration_s=3.0, seed=s, name=f"20260712_10{s}000")[0] for s in (6, 7)]
    write_exvivo_session(root / "exvivo", clips)
    return root, names


def test_every_episode_gets_a_row_and_a_reasoned_verdict(corpus):
    root, names = corpus
    rows = {r.name: r for r in inventory(root)}
    assert len(rows) == 8
    good = rows[f"invivo/batch_0001/{names[0]}"]
    assert good.kept and good.reasons == ()
    assert any("hall saturation" in r for r in good.repairs)
    assert good.rate_hz["left.imu"] == pytest.approx(120, rel=0.02)
    swapped = rows[f"invivo/batch_0001/{names[1]}"]
    assert swapped.kept and swapped.side_source == "jaw statistics (session.json disagreed)"
    assert swapped.sides_session == {"left": "D3", "right": "G7"} and swapped.sides_jaw == {"left": "G7", "right": "D3"}
    lossy = rows[f"invivo/batch_0001/{names[2]}"]
    assert not lossy.kept and any(r.startswith("packet loss") for r in lossy.reasons)
    assert 0.05 < lossy.packet_loss["left.imu"] < 0.11
    slow = rows[f"invivo/batch_0001/{names[3]}"]
    assert not slow.kept and any(r.startswith("rate 60 Hz < 90 Hz") for r in slow.reasons)
    assert rows[f"invivo/batch_0001/{names[4]}"].reasons == ("missing phase labels",)
    broken = rows[f"invivo/batch_0001/{names[5]}"]
    assert not broken.readable and "unreadable G7.h5" in broken.reasons[0]
    assert all(rows[f"exvivo/20260712_10{s}000"].kept for s in (6, 7))  # 60 Hz is the ex-vivo log rate

    t = totals(list(rows.values()))
    assert (t["episodes"], t["readable"], t["kept"]) == (8, 7, 4)
    assert t["dropped_by_reason"] == {"packet loss": 1, "rate": 1, "missing phase labels": 1, "unreadable": 1}
    assert t["side_overrides"] == 1 and t["hall_repairs"] == 1


def test_the_clock_check_measures_the_transport_delay_the_release_removed(corpus):
    root, names = corpus
    episode = read_invivo_episode(root / "invivo" / "batch_0001" / names[0])
    checks = clock_check(episode)
    assert set(checks) == {"G7", "D3"}
    for check in checks.values():  # written with a 3 ms link delay
        assert check["median"] == pytest.approx(3.0, abs=0.01)
        assert check["p95"] - check["p5"] < 0.01   # one clock: the same offset over the episode


def test_the_cli_prints_a_table_and_writes_csv_and_json(corpus, tmp_path, capsys):
    root, names = corpus
    assert main(["corpus", "check", str(root), "--csv", str(tmp_path / "i.csv"),
                 "--json", str(tmp_path / "i.json"), "--plot", str(tmp_path / "i.png"), "--no-progress"]) == 0
    assert (tmp_path / "i.png").stat().st_size > 10_000
    printed = capsys.readouterr().out
    assert "8 episodes, 7 readable, 4 kept" in printed
    assert f"invivo/batch_0001/{names[2]}" in printed and "drop: packet loss" in printed
    with open(tmp_path / "i.csv") as f:
        table = list(csv.DictReader(f))
    assert len(table) == 8 and {"kept", "reasons", "rate_hz.left.imu", "clock_check_ms.left"} <= set(table[0])
    report = json.loads((tmp_path / "i.json").read_text())
    assert report["totals"]["kept"] == 4 and len(report["episodes"]) == 8
    assert np.isclose(float(next(r for r in table if r["name"].endswith(names[0]))["clock_check_ms.left"]), 3.0,
                      atol=0.01)


def test_an_empty_folder_is_an_error_not_an_empty_report(tmp_path, capsys):
    assert main(["corpus", "check", str(tmp_path), "--no-progress"]) == 1
    assert "no episode found" in capsys.readouterr().err
