"""The latency table file and the LatencyCompensator system."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from lapdrake.contract import ARMS, N_OBS, OBS_NAMES, LoggerChannelSamples
from lapdrake.corpus.export import params_for_episode
from lapdrake.corpus.synthetic import make_episode
from lapdrake.latency import (EXVIVO, INVIVO, ChannelLatency, LatencyTable, default_latency_table,
                              load_latency_table, loads_latency_table, save_latency_table,
                              LatencyTableError)
from lapdrake.stations.replay_station import ReplayStation
from lapdrake.systems.control.latency_compensator import LatencyCompensator, compensate_frames

DIAGRAMS = Path(__file__).resolve().parents[1] / "diagrams"


def test_shipped_tables_hold_the_paper_numbers():
    assert load_latency_table(DIAGRAMS / "latency_exvivo.yaml") == EXVIVO == default_latency_table("exvivo")
    assert load_latency_table(DIAGRAMS / "latency_invivo.yaml") == INVIVO == default_latency_table("invivo")
    assert EXVIVO.depth.total_ms == 349.0 and INVIVO.depth.total_ms == 60.0


def test_table_round_trips_and_rejects_unknown_keys(tmp_path):
    table = LatencyTable(ChannelLatency(3.0, 0.5), ChannelLatency(20.0, 41.0), ChannelLatency(43.0), 55.0)
    save_latency_table(table, tmp_path / "latency.yaml")
    assert load_latency_table(tmp_path / "latency.yaml") == table
    assert "L_ms" in (tmp_path / "latency.yaml").read_text()
    with pytest.raises(LatencyTableError, match="unknown"):
        loads_latency_table("attitude: {L_ms: 6}\njaw: {L_ms: 43}\nendoscope_ms: 55\n"
                            "depth: {L_ms: 1.0, gain: 0.4}")


GOOD_TABLE = "attitude: {L_ms: 6.0}\ndepth: {L_ms: 20.0, T_ms: 40.0}\njaw: {L_ms: 43.0}\nendoscope_ms: 55.0\n"


@pytest.mark.parametrize("text, match", [
    (GOOD_TABLE.replace("jaw: {L_ms: 43.0}\n", ""), r"missing \['jaw'\]"),
    (GOOD_TABLE.replace("{L_ms: 43.0}", "{T_ms: 1.0}"), r"missing \['jaw.L_ms'\]"),
    (GOOD_TABLE.replace("L_ms: 6.0", "L_ms: -1.0"), r"attitude.L_ms = -1.0 is outside"),
    (GOOD_TABLE.replace("L_ms: 6.0", "L_ms: .nan"), r"attitude.L_ms = nan is outside"),
    (GOOD_TABLE.replace("T_ms: 40.0", "T_ms: 1.0e6"), r"depth.T_ms = 1000000.0 is outside"),
    ("attitude: {L_ms: 0.006}\ndepth: {L_ms: 0.02, T_ms: 0.04}\njaw: {L_ms: 0.043}\nendoscope_ms: 0.055\n",
     "were seconds written"),
    ("- not a mapping", "expected a mapping"),
])
def test_a_bad_latency_table_is_refused_naming_the_key(tmp_path, text, match):
    path = tmp_path / "latency.yaml"
    path.write_text(text)
    with pytest.raises(LatencyTableError, match=match) as error:
        load_latency_table(path)
    assert str(path) in str(error.value)
    assert loads_latency_table(GOOD_TABLE).depth.total_ms == 60.0


def test_table_without_depth_calibration_loads_uncalibrated(tmp_path):
    # Files written before the calibration keys existed keep loading: gain 1, offset 0 (depth = ℓ − r).
    old = "attitude: {L_ms: 25.0}\ndepth: {L_ms: 24.0, T_ms: 325.0}\njaw: {L_ms: 79.0}\nendoscope_ms: 42.0\n"
    table = loads_latency_table(old)
    assert (table.depth_gain, table.depth_offset_m) == (1.0, 0.0)
    assert table.depth_m(0.25, 0.36) == pytest.approx(0.11)
    calibrated = dataclasses.replace(table, depth_gain=1.002, depth_offset_m=0.004)
    save_latency_table(calibrated, tmp_path / "latency.yaml")
    assert load_latency_table(tmp_path / "latency.yaml") == calibrated
    assert calibrated.depth_m(0.25, 0.36) == pytest.approx(1.002 * 0.11 + 0.004)


def _diagram(episode, table, **param_overrides):
    builder = DiagramBuilder()
    station = builder.AddSystem(ReplayStation(episode, video=False))
    compensator = builder.AddSystem(LatencyCompensator(table, params_for_episode(episode, **param_overrides)))
    for port in ("endoscope_image", "left_logger", "right_logger"):
        builder.Connect(station.GetOutputPort(port), compensator.GetInputPort(port))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station_context = station.GetMyContextFromRoot(context)
    for i in range(station.num_input_ports()):
        station.get_input_port(i).FixValue(station_context, np.zeros(station.get_input_port(i).size()))
    return simulator, station, compensator


def _emitted(simulator, station, compensator, until_s):
    """frame_index -> CompensatedObservation, sampled at every update."""
    context = simulator.get_mutable_context()
    port = compensator.GetOutputPort("observation")
    out = {}
    period = compensator.params.update_period_s
    for t in np.arange(period, until_s, period):
        simulator.AdvanceTo(t)
        obs = port.Eval(compensator.GetMyContextFromRoot(context))
        if obs.frame_index >= 0:
            out.setdefault(obs.frame_index, (t, obs))
    return out


@pytest.fixture(scope="module")
def exvivo_run():
    episode, _ = make_episode("exvivo", duration_s=3.0, seed=7)
    simulator, station, compensator = _diagram(episode, EXVIVO)
    return episode, station, compensator, _emitted(simulator, station, compensator, 3.2)


def test_ports_and_observation_layout(exvivo_run):
    _, _, compensator, emitted = exvivo_run
    assert [compensator.get_input_port(i).get_name() for i in range(3)] == [
        "endoscope_image", "left_logger", "right_logger"]
    assert [compensator.get_output_port(i).get_name() for i in range(2)] == ["observation", "newest_sample_age_s"]
    _, obs = emitted[max(emitted) // 2]
    assert obs.obs.shape == (len(OBS_NAMES),) and obs.history.shape == (N_OBS, len(OBS_NAMES))
    assert obs.tip_state.shape == (2, 4) and obs.jaw.shape == (2,) and obs.valid
    np.testing.assert_allclose(obs.obs[0] ** 2 + obs.obs[1] ** 2, 1.0)  # cos ρ, sin ρ


def test_live_observations_equal_offline_export_on_the_same_function(exvivo_run):
    episode, station, _, emitted = exvivo_run
    params = params_for_episode(episode)
    frames = sorted(k for k, (_, o) in emitted.items() if o.valid)
    assert len(frames) > 60
    t_img = episode.frame_times_s[frames]
    obs, tip_state, jaw, _, valid = compensate_frames(episode.loggers, t_img, EXVIVO, params)
    live = np.array([emitted[k][1].obs for k in frames])
    np.testing.assert_allclose(live, obs, atol=1e-9)  # rebased vs absolute stamps: float rounding only
    assert valid.all()
    # Each frame's capture stamp, rebased to the episode start.
    np.testing.assert_allclose([emitted[k][1].time_s for k in frames], t_img - station.t0_s, atol=1e-9)


def test_waiting_for_depth_delays_each_frame_by_the_positive_shift(exvivo_run):
    _, station, compensator, emitted = exvivo_run
    # A frame is emitted once depth samples past t_img + 307 ms have arrived (60 Hz rows, 1 update period).
    ages = np.array([t - o.time_s for t, o in emitted.values() if o.valid])
    assert np.all(ages >= 0.307)
    assert np.median(ages) < 0.307 + 1 / 60 + 2 * compensator.params.update_period_s


def test_history_holds_the_last_n_obs_observations_a_policy_step_apart(exvivo_run):
    _, _, compensator, emitted = exvivo_run
    k = max(k for k, (_, o) in emitted.items() if o.valid)
    _, newest = emitted[k]
    np.testing.assert_array_equal(newest.history[-1], newest.obs)
    older = [o for _, o in emitted.values()
             if abs(o.time_s - (newest.time_s - compensator.params.history_period_s)) < 1e-3]
    np.testing.assert_array_equal(newest.history[0], older[0].obs)


def test_without_waiting_the_newest_frame_is_emitted_at_once():
    episode, _ = make_episode("exvivo", duration_s=1.5, seed=8)
    simulator, station, compensator = _diagram(episode, EXVIVO, wait_for_samples=False)
    emitted = _emitted(simulator, station, compensator, 1.4)
    ages = np.array([t - o.time_s for t, o in emitted.values()])
    # Seen at the first update after the frame's stamp; an update at t runs when the simulator leaves t,
    # so sampling right after AdvanceTo(t) adds one more period.
    assert np.all(ages <= 2 * compensator.params.update_period_s + 1e-9)
    # Depth is then held at the newest sample: those frames are not valid.
    assert not any(o.valid for _, o in emitted.values())


def test_newest_sample_age_reports_a_silent_logger():
    episode, _ = make_episode("invivo", duration_s=2.0, seed=9)
    tof = episode.loggers["right"]["tof"]
    cut = tof.host_time_s < episode.start_time_s + 1.0
    loggers = {a: dict(episode.loggers[a]) for a in ARMS}
    loggers["right"]["tof"] = LoggerChannelSamples(tof.host_time_s[cut], tof.board_time_s[cut], tof.values[cut])
    simulator, station, compensator = _diagram(dataclasses.replace(episode, loggers=loggers), INVIVO)
    context = simulator.get_mutable_context()
    port = compensator.GetOutputPort("newest_sample_age_s")
    simulator.AdvanceTo(0.8)
    assert port.Eval(compensator.GetMyContextFromRoot(context))[0] < 0.02  # 100 Hz channels
    simulator.AdvanceTo(1.8)
    assert port.Eval(compensator.GetMyContextFromRoot(context))[0] == pytest.approx(0.8, abs=0.02)
    # Frames whose depth never arrives are released after max_wait_s, marked invalid.
    obs = compensator.GetOutputPort("observation").Eval(compensator.GetMyContextFromRoot(context))
    assert obs.time_s > 1.0 and not obs.valid


def test_lag_inversion_mode_live_equals_offline_and_waits_less():
    from lapdrake.corpus.align import AlignParams
    episode, _ = make_episode("exvivo", duration_s=2.5, seed=12)
    align = AlignParams(invert_lag=True)
    simulator, station, compensator = _diagram(episode, EXVIVO, align=align)
    emitted = _emitted(simulator, station, compensator, 2.6)
    frames = sorted(k for k, (_, o) in emitted.items() if o.valid)
    assert len(frames) > 30
    obs, *_ = compensate_frames(episode.loggers, episode.frame_times_s[frames], EXVIVO,
                                params_for_episode(episode, align=align))
    live = np.array([emitted[k][1].obs for k in frames])
    depth = [3, 7]
    angles = [0, 1, 2, 4, 5, 6]
    np.testing.assert_allclose(live[:, angles], obs[:, angles], atol=1e-9)
    # The EMA's update period is estimated from the samples at hand (a 2 s buffer live, the episode
    # offline): depth agrees to 0.1 mm (5e-4 of d_max = 0.2 m), far below the 1 mm ToF noise.
    np.testing.assert_allclose(live[:, depth], obs[:, depth], atol=5e-4)
    # Depth is read at L − L_endoscope = −18 ms, plus the smoother's 2σ = 160 ms of later samples.
    ages = np.array([emitted[k][0] - emitted[k][1].time_s for k in frames])
    assert np.all(ages >= 0.142) and np.median(ages) < 0.307
