"""Episode quality filters (docs/design.md §9): one test per reason."""

import dataclasses

import numpy as np
import pytest

from lapdrake.contract import ARMS, LoggerChannelSamples
from lapdrake.corpus.quality import QualityThresholds, check_episode, packet_loss
from lapdrake.corpus.synthetic import INVIVO_STANDIN, make_episode


@pytest.fixture(scope="module")
def clean():
    return make_episode("invivo", duration_s=5.0, seed=4)[0]


def _with_channel(episode, arm, channel, samples):
    loggers = {a: dict(episode.loggers[a]) for a in ARMS}
    loggers[arm][channel] = samples
    return dataclasses.replace(episode, loggers=loggers)


def _only_reason(report, start):
    assert not report.ok
    assert any(r.startswith(start) for r in report.reasons), report.reasons


def test_a_clean_episode_passes(clean):
    report = check_episode(clean)
    assert report.ok and report.reasons == () and str(report) == "ok"


def test_packet_loss_above_3_percent_is_rejected(clean):
    imu = clean.loggers["left"]["imu"]
    rng = np.random.default_rng(0)
    keep = rng.random(len(imu)) > 0.06
    keep[[0, -1]] = True
    lossy = LoggerChannelSamples(imu.host_time_s[keep], imu.board_time_s[keep], imu.values[keep])
    assert packet_loss(lossy.board_time_s) == pytest.approx(0.06, abs=0.02)
    _only_reason(check_episode(_with_channel(clean, "left", "imu", lossy)), "packet loss")
    # 1 % loss stays under the 3 % gate.
    keep = rng.random(len(imu)) > 0.01
    keep[[0, -1]] = True
    mild = LoggerChannelSamples(imu.host_time_s[keep], imu.board_time_s[keep], imu.values[keep])
    assert check_episode(_with_channel(clean, "left", "imu", mild)).ok


def test_rate_below_90_hz_is_rejected_in_vivo_but_60_hz_is_fine_ex_vivo():
    slow, _ = make_episode("invivo", 4.0, seed=1, p=dataclasses.replace(INVIVO_STANDIN, imu_period_s=1 / 70))
    _only_reason(check_episode(slow), "rate 70 Hz < 90 Hz in left imu")
    exvivo, _ = make_episode("exvivo", 4.0, seed=1)
    assert check_episode(exvivo).ok
    assert not check_episode(exvivo, QualityThresholds()).ok  # the in-vivo gate would drop it


def test_truncated_stream_is_rejected(clean):
    tof = clean.loggers["right"]["tof"]
    short = LoggerChannelSamples(tof.host_time_s[:200], tof.board_time_s[:200], tof.values[:200])
    _only_reason(check_episode(_with_channel(clean, "right", "tof", short)), "truncated: right tof ends")
    empty = LoggerChannelSamples.empty("hall")
    _only_reason(check_episode(_with_channel(clean, "left", "hall", empty)), "truncated: left hall has 0")
    _only_reason(check_episode(dataclasses.replace(clean, frame_times_s=np.zeros(0))),
                 "truncated: no camera frames")


def test_reader_issues_become_reasons(clean):
    _only_reason(check_episode(dataclasses.replace(clean, issues=("truncated: cut mid-write",))),
                 "truncated: cut mid-write")


def test_missing_phase_labels_are_rejected(clean):
    _only_reason(check_episode(dataclasses.replace(clean, phase_boundaries_s=None)), "missing phase labels")


def test_nans_in_a_read_channel_are_rejected_but_unlogged_gyro_is_not(clean):
    tof = clean.loggers["left"]["tof"]
    values = tof.values.copy()
    values[100] = np.nan
    _only_reason(check_episode(_with_channel(clean, "left", "tof", dataclasses.replace(tof, values=values))),
                 "NaN in left tof")
    imu = clean.loggers["left"]["imu"]
    values = imu.values.copy()
    values[:, 4:] = np.nan  # gyro and accel, which compensation does not read (ex vivo does not log them)
    assert check_episode(_with_channel(clean, "left", "imu", dataclasses.replace(imu, values=values))).ok


def test_non_monotonic_time_is_rejected(clean):
    hall = clean.loggers["right"]["hall"]
    host = hall.host_time_s.copy()
    host[300], host[301] = host[301], host[300]
    _only_reason(check_episode(_with_channel(clean, "right", "hall", dataclasses.replace(hall, host_time_s=host))),
                 "non-monotonic time: right hall")
    frames = clean.frame_times_s.copy()
    frames[10] = frames[5]
    _only_reason(check_episode(dataclasses.replace(clean, frame_times_s=frames)),
                 "non-monotonic time: camera frame times")


def test_every_reason_is_listed_not_just_the_first(clean):
    bad = dataclasses.replace(clean, phase_boundaries_s=None, issues=("truncated: x",))
    assert len(check_episode(bad).reasons) == 2


def test_a_stuck_board_clock_is_caught(clean):
    imu = clean.loggers["left"]["imu"]
    board = imu.board_time_s.copy()
    board[100:200] = board[100]   # the board stamps 100 samples with one time
    _only_reason(check_episode(_with_channel(clean, "left", "imu", LoggerChannelSamples(
        imu.host_time_s, board, imu.values))), "stuck clock: ")


def test_negative_ranges_and_apertures_out_of_range_are_caught(clean):
    tof = clean.loggers["right"]["tof"]
    _only_reason(check_episode(_with_channel(clean, "right", "tof", LoggerChannelSamples(
        tof.host_time_s, tof.board_time_s, -tof.values))), "negative ToF range in right tof")
    hall = clean.loggers["left"]["hall"]
    values = hall.values.copy()
    values[:, 0] *= 100.0   # 0–100 grip read as if it were an aperture
    _only_reason(check_episode(_with_channel(clean, "left", "hall", LoggerChannelSamples(
        hall.host_time_s, hall.board_time_s, values))), "jaw aperture outside 0…1")


def test_a_bad_shaft_length_and_labels_outside_the_recording_are_caught(clean):
    bad_shaft = dataclasses.replace(clean, metadata={**clean.metadata, "shaft_length_m": {"left": -0.3, "right": 0.3}})
    _only_reason(check_episode(bad_shaft), "left shaft length -0.3 m")
    early = clean.phase_boundaries_s.copy()
    early[0] -= 5.0
    _only_reason(check_episode(dataclasses.replace(clean, phase_boundaries_s=early)), "labels outside the recording")
