"""Demonstrations that match the arm (issue 21 item 3c): actions relabelled through the inverse of the
FR3's response, so that the lagged arm sent the relabelled commands moves as the surgeon did."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import TrajectorySource, VectorLogSink
from pydrake.trajectories import PiecewisePolynomial

from lapdrake import contract
from lapdrake.corpus.export import chunk_deltas
from lapdrake.learning.arm_relabel import ACTION_INDEX, commanded_tip_state, relabel_actions
from lapdrake.learning.config import DataConfig
from lapdrake.learning.dataset import load_episodes
from lapdrake.stations.fr3_response import add_fr3_command_response

CAMERA_HZ = 30.0
DELAY_S, LAG_S = 0.085, 0.205  # the paper's FR3 response


def demonstrated(t):
    """A surgeon's smooth tip motion (..., 2 arms, 4): roll, depression, heading, depth, from rest."""
    t = np.asarray(t, float)[..., None]
    w = 2 * np.pi * np.array([0.5, 0.7])  # per arm
    s = 1 - np.cos(w * t)
    return np.stack([0.3 + 0.2 * s, 0.9 + 0.05 * s, 2.8 - 0.08 * s, 0.08 + 0.01 * s], axis=-1)


def fr3_response(times, command):
    """The FR3's response (lapdrake.stations.fr3_response, the SimStation's own systems) to a command
    (len(times), n) held first-order between its samples; (log times, response (n, K))."""
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(times, command.T)))
    u_in, y_out = add_fr3_command_response(builder, "fr3", command[0], DELAY_S, LAG_S)
    builder.Connect(source.get_output_port(), u_in)
    log = builder.AddSystem(VectorLogSink(command.shape[1], 0.005))
    builder.Connect(y_out, log.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(times[-1])
    data = log.FindLog(simulator.get_context())
    return data.sample_times(), data.data()


def test_the_fr3_response_of_the_relabelled_commands_reproduces_the_demonstrated_motion():
    t_camera = np.arange(0.0, 6.0, 1 / CAMERA_HZ)
    y = demonstrated(t_camera)  # what the logger recorded, at the camera's rate
    t_fine = np.arange(0.0, 6.0, 0.005)
    u = commanded_tip_state(t_camera, y, t_fine, DELAY_S, LAG_S).reshape(len(t_fine), -1)
    times, reached = fr3_response(t_fine, u)
    _, unrelabelled = fr3_response(t_fine, demonstrated(t_fine).reshape(len(t_fine), -1))
    # From 1.0 s (the lag's start-up from the first command has decayed, e^-4.5) to the last L + 0.1 s
    # before the end (where the command holds the last demonstrated state).
    keep = (times > 1.0) & (times < 6.0 - DELAY_S - 0.1)
    truth = demonstrated(times[keep]).reshape(keep.sum(), -1).T
    error = np.abs(reached[:, keep] - truth).reshape(2, 4, -1)  # arms, coordinates, time
    lagging = np.abs(unrelabelled[:, keep] - truth).reshape(2, 4, -1)
    # Tolerance 1.5 % of each coordinate's peak-to-peak motion (measured: 0.7-0.75 %): the 30 Hz
    # samples' linear interpolation, the 50 ms central difference of the inverse and the response
    # chain's 5 ms zero-order hold (half a step of lag on the command).
    peak_to_peak = np.ptp(truth.reshape(2, 4, -1), axis=-1)
    assert np.all(error.max(-1) < 0.015 * peak_to_peak), error.max(-1) / peak_to_peak
    # Sent the demonstration itself, the arm lags it by ~L + T: millimetres off, 25x the relabelled.
    assert lagging[:, 3].max() > 5e-3 and error.max() < lagging.max() / 25


def test_with_an_instant_arm_the_relabelling_gives_back_the_demonstrated_chunks():
    t = np.arange(0.0, 4.0, 1 / CAMERA_HZ)
    steps = np.minimum(t[:, None] + np.arange(contract.CHUNK_LENGTH) / contract.ACTION_RATE_HZ, t[-1])
    chunks = demonstrated(steps)  # (N, 16, arms, 4)
    actions = np.zeros((len(t), contract.CHUNK_LENGTH, len(contract.ACTION_NAMES)))
    for a, arm in enumerate(contract.ARMS):
        cols = [ACTION_INDEX[f"{arm}.{c}"] for c in ("dx", "dy", "dz", "droll")]
        actions[:, :, cols] = chunk_deltas(chunks[:, :, a])
    relabelled = relabel_actions(t, demonstrated(t), actions, delay_s=0.0, lag_s=0.0)
    # Linear interpolation between 30 Hz samples of a ≤ 0.7 Hz, 10 mm motion: ≤ 0.03 mm.
    np.testing.assert_allclose(relabelled, actions, rtol=0, atol=5e-5)


def _write_episode(path, with_tip_state=True):
    t = np.arange(0.0, 3.0, 1 / CAMERA_HZ)
    n = len(t)
    steps = np.minimum(t[:, None] + np.arange(contract.CHUNK_LENGTH) / contract.ACTION_RATE_HZ, t[-1])
    chunks = demonstrated(steps)
    actions = np.zeros((n, contract.CHUNK_LENGTH, len(contract.ACTION_NAMES)), np.float32)
    for a, arm in enumerate(contract.ARMS):
        cols = [ACTION_INDEX[f"{arm}.{c}"] for c in ("dx", "dy", "dz", "droll")]
        actions[:, :, cols] = chunk_deltas(chunks[:, :, a])
        actions[:, :, ACTION_INDEX[f"{arm}.jaw"]] = np.linspace(0, 1, contract.CHUNK_LENGTH)
    actions[:, :, ACTION_INDEX["right.energy"]] = 1.0
    arrays = dict(t=t, obs=np.zeros((n, 8), np.float32), actions=actions, phase=np.zeros(n, np.int64),
                  phase_fraction=np.zeros(n, np.float32), time_to_boundary=np.zeros(n, np.float32),
                  frames=np.zeros((n, 48, 80, 3), np.uint8))
    if with_tip_state:
        arrays["tip_state"] = demonstrated(t)
    np.savez(path, **arrays)
    return actions


def test_the_data_option_relabels_the_tip_actions_and_keeps_jaw_and_energy(tmp_path):
    original = _write_episode(tmp_path / "a.npz")
    config = DataConfig(image_height=48, image_width=80, relabel_arm_response=True)
    episode, = load_episodes([tmp_path / "a.npz"], config)
    plain, = load_episodes([tmp_path / "a.npz"], DataConfig(image_height=48, image_width=80))
    np.testing.assert_array_equal(plain.actions, original)
    for arm in contract.ARMS:
        for c in ("jaw",):
            np.testing.assert_array_equal(episode.actions[..., ACTION_INDEX[f"{arm}.{c}"]],
                                          original[..., ACTION_INDEX[f"{arm}.{c}"]])
        dz = ACTION_INDEX[f"{arm}.dz"]  # along the shaft: the depth's motion
        moving = np.abs(plain.actions[:, 4, dz]) > 1e-3
        # The command leads the motion: already at step 0 it is away from the anchor, and it runs ahead.
        assert np.abs(episode.actions[moving, 0, dz]).min() > 1e-5
        assert not np.allclose(episode.actions[..., dz], original[..., dz], atol=1e-4)
    np.testing.assert_array_equal(episode.actions[..., ACTION_INDEX["right.energy"]],
                                  original[..., ACTION_INDEX["right.energy"]])
    _write_episode(tmp_path / "b.npz", with_tip_state=False)
    with pytest.raises(ValueError, match="b.npz: data.relabel_arm_response needs the episode's `tip_state`"):
        load_episodes([tmp_path / "b.npz"], config)


def test_training_and_the_gates_read_the_relabelled_actions(tmp_path):
    """What train and gates load (load_episodes_reporting) is relabelled as load_episodes is: before,
    only load_episodes relabelled, so a checkpoint trained with the option learned the raw actions."""
    from lapdrake.learning.dataset import load_episodes_reporting
    _write_episode(tmp_path / "a.npz")
    _write_episode(tmp_path / "b.npz", with_tip_state=False)
    config = DataConfig(image_height=48, image_width=80, relabel_arm_response=True)
    expected, = load_episodes([tmp_path / "a.npz"], config)
    read, skipped = load_episodes_reporting([tmp_path / "a.npz", tmp_path / "b.npz"], config)
    assert len(read) == 1
    np.testing.assert_array_equal(read[0].actions, expected.actions)
    np.testing.assert_array_equal(read[0].valid, expected.valid)
    # An episode that cannot be relabelled is a verdict, named, not the end of the batch.
    assert skipped == [(str(tmp_path / "b.npz"), "data.relabel_arm_response needs the episode's `tip_state` "
                        "(export it again with lapdrake replay --export)")]
