"""`lapdrake demos`: simulated demonstrations written in the released layouts and read back by their readers."""

import numpy as np
import pytest

from lapdrake.cli import main as cli_main
from lapdrake.contract import ARMS, LOGGER_CHANNELS, PHASES, LoggerChannelSamples
from lapdrake.corpus.exvivo import ExvivoCorpus
from lapdrake.corpus.inventory import clock_check
from lapdrake.corpus.invivo import read_invivo_episode
from lapdrake.corpus.video import VideoFrames
from lapdrake.demos import EPOCH_S, SESSION_GAP_S, _sent_values, episode_name, generate_demos, shared_log_rows
from lapdrake.systems.sim.demonstration_collector import SamplesLost, new_samples
from lapdrake.latency import default_latency_table
from lapdrake.scenario import load_scenario

DURATION_S = 2.5
SEED = 5
# Times at which the ToF depth is compared with the truth: after the first second, when the ex-vivo EMA
# (T ≈ 0.33 s) has forgotten its seed value.
CHECK_TIMES_S = (1.0, 1.4, 1.8, 2.2, 2.4)
# ToF depth against the lagged truth: range noise after the firmware filter (≤ 0.5 mm σ), 1 mm
# quantisation (±0.5 mm), and the latency table's L + T first-order model of the firmware's filter, off by
# ~20 ms at the surgeon's ≤ 0.1 m/s depth speed (≤ 2 mm).
DEPTH_TOLERANCE_M = 0.003


@pytest.fixture(scope="module")
def scenario():
    return load_scenario()


def _first_order_lagged(t, x, L_s, T_s, dt=0.001):
    """x delayed by L and through 1 / (1 + sT), on a fine grid; the latency table's channel model."""
    grid = np.arange(t[0], t[-1], dt)
    u = np.interp(grid - L_s, t, x)
    y = np.empty_like(u)
    y[0] = u[0]
    a = min(dt / T_s, 1.0) if T_s > 0 else 1.0
    for i in range(1, len(u)):
        y[i] = y[i - 1] + a * (u[i] - y[i - 1])
    return grid, y


def _check_read_back(episode, rec, layout, scenario):
    rate = scenario.station.camera.rate_hz
    latency_s = scenario.station.camera.capture_latency_ms / 1e3
    assert episode.generation == layout
    assert episode.issues == ()
    for arm in ARMS:
        for channel in LOGGER_CHANNELS:
            samples = episode.loggers[arm][channel]
            assert len(samples) > 0.9 * DURATION_S * 60, (arm, channel)   # ≥ 60 Hz logs
            assert np.all(np.diff(samples.host_time_s) >= 0), (arm, channel)
            assert np.all(np.diff(samples.board_time_s) > 0), (arm, channel)
    # One frame per camera period, from the first one delivered (its capture latency) to the end.
    frames = episode.frame_times_s
    assert abs(len(frames) - (DURATION_S - latency_s) * rate) <= 1.5
    assert np.allclose(np.diff(frames), 1 / rate, atol=1e-9)
    assert len(VideoFrames(episode.video_path)) == len(frames)
    frame = VideoFrames(episode.video_path).frame(len(frames) // 2)
    assert frame.shape == (scenario.station.camera.height, scenario.station.camera.width, 3)
    assert frame.std() > 5  # a rendered scene, not a blank frame
    b = episode.phase_boundaries_s
    assert b is not None and len(b) == len(PHASES) + 1
    np.testing.assert_allclose(b, rec.episode.phase_boundaries_s)
    for arm in ARMS:
        assert episode.shaft_length_m(arm) == pytest.approx(rec.episode.metadata["shaft_length_m"][arm])

    # Depth from the ToF, ℓ − range, against the simulator's true depth through the channel's lag. The
    # range carries the sensor's uncalibrated offset, as in the released corpora.
    depth = default_latency_table(layout).depth
    offset = rec.logger_params.tof.range_offset_m
    for arm in ARMS:
        tof = episode.loggers[arm]["tof"]
        measured = episode.shaft_length_m(arm) - tof.values[:, 0] + offset
        grid, lagged = _first_order_lagged(rec.truth_time_s, rec.truth_state[arm][:, 3],
                                           depth.L_ms / 1e3, depth.T_ms / 1e3)
        t = rec.truth_time_s[0] + np.array(CHECK_TIMES_S)
        got = np.interp(t, tof.host_time_s, measured)
        np.testing.assert_allclose(got, np.interp(t, grid, lagged), atol=DEPTH_TOLERANCE_M, err_msg=arm)


@pytest.mark.parametrize("layout", ["invivo", "exvivo"])
def test_demo_episode_reads_back_through_the_layouts_reader(scenario, tmp_path, layout):
    recordings = []
    paths = generate_demos(scenario, tmp_path / layout, 1, layout, SEED, duration_s=DURATION_S,
                           progress=False, on_recorded=recordings.append)
    assert len(paths) == 1 and len(recordings) == 1
    rec = recordings[0]
    assert rec.ended_by == "duration"
    assert rec.episode.name == episode_name(layout, SEED, DURATION_S)
    assert rec.episode.start_time_s >= EPOCH_S[layout]  # absolute host time, as in the release
    if layout == "invivo":
        assert paths[0] == tmp_path / layout / "batch_0000" / rec.episode.name
        episode = read_invivo_episode(paths[0])
        assert episode.metadata["board_ids"] == {"left": "sim_left", "right": "sim_right"}
        assert episode.imu_mount_roll_rad == 0.0
        # Aligned on the boards' mapped clocks: never after the receive time, which is kept.
        for arm in ARMS:
            lag = episode.extras[arm]["pc_recv"] - episode.loggers[arm]["imu"].host_time_s
            assert np.all(lag > 0) and np.median(lag) < 0.02
        # The clock check finds the link's fixed transport delay the writer removed, as the release did
        # (BLE: 1.2 ms air time and host stack; the envelope rests on the fastest packets).
        checks = clock_check(episode)
        assert set(checks) == {"sim_left", "sim_right"}
        link = rec.logger_params.link.min_delay_s * 1e3
        for check in checks.values():
            assert check["median"] == pytest.approx(link, abs=0.05)
    else:
        corpus = ExvivoCorpus(paths[0])
        assert corpus.episode_names == [rec.episode.name]
        episode = corpus.episode(rec.episode.name)
        assert episode.imu_mount_roll_rad == pytest.approx(np.pi)
        for arm in ARMS:  # one 60 Hz row per log tick: every channel on the same host times
            host = episode.loggers[arm]["imu"].host_time_s
            assert all(np.array_equal(episode.loggers[arm][c].host_time_s, host) for c in LOGGER_CHANNELS)
            assert np.median(np.diff(host)) == pytest.approx(1 / 60, rel=0.02)
    _check_read_back(episode, rec, layout, scenario)

    if layout == "exvivo":
        # The VL53L0X EMA (93 % of 349 ms) is in the data: the reading trails the raw truth by far more
        # than it trails the lagged truth while the grasper's depth changes.
        tof = episode.loggers["left"]["tof"]
        truth_depth = rec.truth_state["left"][:, 3]
        assert np.ptp(truth_depth) > 0.03   # this seed's grasp approach moves the grasper 3 cm in depth
        t = rec.truth_time_s[0] + np.array(CHECK_TIMES_S)
        measured = np.interp(t, tof.host_time_s, episode.shaft_length_m("left") - tof.values[:, 0]
                             + rec.logger_params.tof.range_offset_m)
        raw_error = np.abs(measured - np.interp(t, rec.truth_time_s, truth_depth))
        assert raw_error.max() > 3 * DEPTH_TOLERANCE_M


def test_shared_log_rows_take_each_channels_newest_value_at_each_row():
    def samples(t, v):
        return LoggerChannelSamples(np.asarray(t, float), np.asarray(t, float) + 100.0,
                                    np.asarray(v, float).reshape(len(t), -1))

    channels = {
        "imu": samples([0.0, 1.0, 2.0, 3.0], np.arange(40).reshape(4, 10)),
        "tof": samples([0.5, 2.0], [[7.0], [8.0]]),
        "hall": samples([0.0, 2.5], [[0.1, 1.0], [0.2, 2.0]]),
    }
    rows = shared_log_rows(channels)
    for name in LOGGER_CHANNELS:
        np.testing.assert_array_equal(rows[name].host_time_s, [1.0, 2.0, 3.0])
        np.testing.assert_array_equal(rows[name].board_time_s, [101.0, 102.0, 103.0])
    np.testing.assert_array_equal(rows["tof"].values[:, 0], [7.0, 8.0, 8.0])
    np.testing.assert_array_equal(rows["hall"].values[:, 0], [0.1, 0.1, 0.2])
    np.testing.assert_array_equal(rows["imu"].values, np.arange(10, 40).reshape(3, 10))


def test_collected_samples_leave_out_values_sent_before_the_first_reading():
    first = new_samples(LoggerChannelSamples(np.array([0.1, 0.2]), np.array([5.1, 5.2]),
                                             np.array([[np.nan, np.nan], [0.9, 3000.0]])), -np.inf, "left logger hall")
    second = new_samples(LoggerChannelSamples(np.array([0.2, 0.3]), np.array([5.2, 5.3]),
                                              np.array([[0.9, 3000.0], [0.8, 2990.0]])), 0.2, "left logger hall")
    np.testing.assert_array_equal(second.host_time_s, [0.3])   # 0.2 was gathered already
    got = _sent_values(LoggerChannelSamples(*(np.concatenate([getattr(first, k), getattr(second, k)])
                                              for k in ("host_time_s", "board_time_s", "values"))))
    np.testing.assert_array_equal(got.host_time_s, [0.2, 0.3])
    np.testing.assert_array_equal(got.values[:, 1], [3000.0, 2990.0])
    with pytest.raises(SamplesLost, match="collect more often"):
        new_samples(LoggerChannelSamples(np.array([0.5]), np.array([5.5]), np.array([[0.7, 2980.0]])), 0.3,
                    "left logger hall")


def test_demos_cli_rejects_bad_arguments(tmp_path, capsys):
    assert cli_main(["demos", "--episodes", "0", "--layout", "invivo", "--out", str(tmp_path)]) == 2
    assert "--episodes" in capsys.readouterr().err
    assert cli_main(["demos", "--layout", "nowhere", "--out", str(tmp_path)]) == 2
    assert "argument --layout: invalid choice: 'nowhere'" in capsys.readouterr().err


@pytest.mark.slow
def test_an_exvivo_corpus_of_two_demos_resumes_and_keeps_the_episodes_apart(scenario, tmp_path, capsys):
    args = ["demos", "--layout", "exvivo", "--out", str(tmp_path), "--seed", "3", "--duration", "1.5",
            "--no-progress"]
    assert cli_main(args + ["--episodes", "1"]) == 0
    names = [episode_name("exvivo", seed, 1.5) for seed in (3, 4)]
    first_file = tmp_path / "MCU" / "4_left_gripper" / f"episode_{names[0]}.h5"
    written = first_file.stat().st_mtime_ns
    assert cli_main(args + ["--episodes", "2"]) == 2   # a folder holding data is not written into ...
    assert "already holds data; pass --append" in capsys.readouterr().err
    assert cli_main(args + ["--episodes", "2", "--append"]) == 0   # ... unless asked: seed 3 kept, 4 added
    assert f"{names[0]} already written; kept" in capsys.readouterr().out
    assert first_file.stat().st_mtime_ns == written
    corpus = ExvivoCorpus(tmp_path)
    assert corpus.episode_names == names
    first, second = (corpus.episode(n) for n in names)
    assert second.start_time_s - first.end_time_s > SESSION_GAP_S
    for episode in (first, second):
        assert episode.issues == ()
        assert abs(len(episode.frame_times_s) - (1.5 - 0.055) * 30) <= 1.5
        assert episode.phase_boundaries_s[0] == pytest.approx(episode.frame_times_s[0] - 0.055, abs=0.02)
        for arm in ARMS:
            assert np.all(np.diff(episode.loggers[arm]["imu"].board_time_s) > 0)
            # Seed 3's board (station logger seed 6) sends one Hall value before its first ADC window:
            # it is not written (no NaN in a released `grip`).
            grip = episode.loggers[arm]["hall"].values[:, 0]
            assert np.all((grip >= 0) & (grip <= 1))


def test_demos_refuse_a_folder_that_holds_data_before_simulating(tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("someone's corpus")
    assert cli_main(["demos", "--layout", "invivo", "--out", str(tmp_path), "--no-progress"]) == 2
    assert "already holds data; pass --append" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]
    assert cli_main(["demos", "--layout", "invivo", "--out", str(tmp_path / "x"), "--seed", "-1"]) == 2


def test_a_demo_that_drake_stops_is_reported_and_not_written(tmp_path, capsys, monkeypatch):
    import pydrake.systems.analysis as analysis

    class StoppingSimulator(analysis.Simulator):
        """Stops past 0.3 s with the error Drake raised when an appendix FEM element inverted."""
        def AdvanceTo(self, boundary_time):
            if boundary_time > 0.3:
                raise RuntimeError("A mesh field element was degenerate; cannot compute gradient.")
            return super().AdvanceTo(boundary_time)

    monkeypatch.setattr(analysis, "Simulator", StoppingSimulator)
    args = ["demos", "--layout", "invivo", "--out", str(tmp_path / "demos"), "--seed", "3", "--duration", "0.6",
            "--episodes", "1", "--no-progress"]
    assert cli_main(args) == 1  # nothing written
    out = capsys.readouterr().out
    assert "seed 3: ended by simulator error: A mesh field element was degenerate" in out and "not written" in out
    assert not list((tmp_path / "demos").rglob("*.mcap")) and not list((tmp_path / "demos").rglob("*.h5"))
