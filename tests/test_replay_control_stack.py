"""`lapdrake replay` through the one builder: the whole control stack on the ReplayStation."""

import numpy as np
import pytest

from lapdrake.corpus.export import export_arrays, params_for_episode
from lapdrake.corpus.synthetic import make_episode
from lapdrake.latency import default_latency_table
from lapdrake.replay import export_with_policy, replay_episode, replay_scenario




@pytest.fixture(scope="module")
def episode():
    return make_episode("invivo", duration_s=3.0, seed=5)[0]


def test_replayed_observations_equal_the_offline_training_pairs(episode):
    table = default_latency_table(episode.generation)
    trace = replay_episode(replay_scenario(video=False), episode, latency_table=table)
    offline = export_arrays(episode, table, params_for_episode(episode))
    rows = np.searchsorted(offline["t"], trace.time_s)
    assert np.allclose(offline["t"][rows], trace.time_s, atol=1e-9)
    ok = trace.valid & offline["valid"][rows]
    assert ok.sum() > 0.5 * len(offline["t"])
    # The same function (corpus.compensation) online and offline; float32 in the npz.
    assert np.allclose(trace.observation[ok], offline["obs"][rows[ok]], atol=1e-5)


def test_a_policy_runs_open_loop_and_its_actions_are_exported_beside_the_recorded_ones(
        episode, tiny_checkpoint, tmp_path):
    table = default_latency_table(episode.generation)
    scenario = replay_scenario(video=False, policy=tiny_checkpoint)
    path = export_with_policy(episode, scenario, tmp_path / "ep.npz", table, params_for_episode(episode))
    z = np.load(path)
    assert z["policy_actions"].shape == z["actions"].shape
    ran = np.all(np.isfinite(z["policy_actions"]), axis=(1, 2))
    # The policy steps every 0.1 s on the newest frame (30 Hz): about one frame in three after start-up.
    assert 0.15 * len(ran) < ran.sum() <= 0.4 * len(ran) + 1
    assert np.all(np.isnan(z["policy_actions"][~ran]))
