"""MCAP writing and reading: round trip, well-known schemas, finaliser, and recovery of a killed writer."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from lapdrake.contract import LOGGER_CHANNELS, LoggerChannelSamples
from lapdrake.recording import mcap_reader, schemas
from lapdrake.recording.mcap_writer import McapWriter


def test_round_trip_of_every_message_kind(tmp_path):
    path = tmp_path / "r.mcap"
    X_WE = RigidTransform(RollPitchYaw(0.1, -0.2, 0.3), [0.4, -0.1, 0.25])
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[:, :32] = (200, 30, 30)
    imu = LoggerChannelSamples.empty("imu").appended(
        [0.01, 0.02, 0.03], [5.01, 5.02, 5.03], np.arange(30).reshape(3, 10), capacity=10)
    with McapWriter(path) as w:
        w.write_robot_state("left", np.arange(7) * 0.1, [np.nan] * 7, 0.01)
        w.write_pose("/left/tip_pose", X_WE, 0.01)
        w.write_transform("world", "left_tip", X_WE, 0.01)
        w.write_joint_command("right", np.ones(7), 0.25, 0.02)
        w.write_energy(1.0, 0.0, 0.02, reason="jaw open")
        w.write_stages(["grasped", "lifted"], [1.0, 0.0], 0.02)
        w.write_image("/endoscope/image", rgb, 0.033)
        w.write_log("interlock denied: jaw open", 0.02, level=schemas.LOG_WARNING, name="interlock")
        assert w.write_logger_samples("left", "imu", imu, after_host_time_s=0.015) == 2
        assert not w.write_robot_state("left", np.zeros(7), np.zeros(7), -np.inf)  # no sample yet
    assert mcap_reader.is_finished(path)

    topics = mcap_reader.read_topics(path)
    assert set(topics) == {"/left/robot_state", "/left/tip_pose", "/tf", "/right/command", "/energy",
                           "/stages", "/endoscope/image", "/log", "/left/logger/imu"}
    state = topics["/left/robot_state"][0]
    assert state.schema_name == "lapdrake.RobotState" and state.log_time_ns == 10_000_000
    assert state.message["q"] == pytest.approx(list(np.arange(7) * 0.1)) and state.message["v"] == [None] * 7

    pose = topics["/left/tip_pose"][0].message
    assert topics["/left/tip_pose"][0].schema_name == "foxglove.PoseInFrame"
    q = X_WE.rotation().ToQuaternion()
    assert [pose["pose"]["orientation"][k] for k in "wxyz"] == pytest.approx([q.w(), q.x(), q.y(), q.z()])
    assert [pose["pose"]["position"][k] for k in "xyz"] == pytest.approx([0.4, -0.1, 0.25])
    assert topics["/tf"][0].message["child_frame_id"] == "left_tip"

    image = topics["/endoscope/image"][0]
    assert image.schema_name == "foxglove.CompressedImage" and image.message["format"] == "jpeg"
    decoded = mcap_reader.decode_image(image.message)
    assert decoded.shape == rgb.shape
    # JPEG is lossy: a few counts of error on flat colour regions away from the edge.
    assert np.abs(decoded[:, :24].astype(int) - (200, 30, 30)).max() < 12

    samples = topics["/left/logger/imu"]
    assert [m.log_time_s for m in samples] == pytest.approx([0.02, 0.03])
    assert samples[0].message["board_time_s"] == 5.02
    assert [samples[1].message[f] for f in LOGGER_CHANNELS["imu"]] == list(range(20, 30))
    assert topics["/energy"][0].message == {"timestamp": {"sec": 0, "nsec": 20_000_000}, "request": 1.0,
                                           "command": 0.0, "reason": "jaw open"}
    assert topics["/stages"][0].message["flags"] == {"grasped": True, "lifted": False}
    assert topics["/log"][0].message["level"] == schemas.LOG_WARNING


def test_schema_records_are_jsonschema_with_foxglove_names(tmp_path):
    from mcap.reader import make_reader

    path = tmp_path / "s.mcap"
    with McapWriter(path) as w:
        w.write_pose("/right/tip_pose", RigidTransform(), 0.0)
        w.write_stages(["cut"], [0], 0.0)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    by_name = {s.name: s for s in summary.schemas.values()}
    assert set(by_name) == {"foxglove.PoseInFrame", "lapdrake.StageFlags"}
    assert all(s.encoding == "jsonschema" for s in by_name.values())
    assert json.loads(by_name["foxglove.PoseInFrame"].data)["required"] == ["timestamp", "frame_id", "pose"]
    assert {c.message_encoding for c in summary.channels.values()} == {"json"}


def test_finaliser_finishes_a_dropped_writer(tmp_path):
    path = tmp_path / "dropped.mcap"
    w = McapWriter(path)
    w.write_energy(0, 0, 0.1)
    del w  # no close(): the weakref finaliser finishes the file.
    assert mcap_reader.is_finished(path)
    assert len(mcap_reader.read_topics(path)["/energy"]) == 1


_KILLED_WRITER = textwrap.dedent("""
    import os, sys, time
    import numpy as np
    from lapdrake.recording.mcap_writer import McapWriter
    w = McapWriter(sys.argv[1], flush_period_s=None)
    for i in range(1000):
        w.write_robot_state("left", np.full(7, i), np.zeros(7), i * 0.01)
        if i == 599:
            w.flush()  # chunk boundary: messages 0..599 reach the disk.
    # Messages 600..999 sit in the open chunk.
    if sys.argv[2] == "exit":
        os._exit(1)  # no atexit, no finaliser
    print("ready", flush=True)
    time.sleep(60)
""")


@pytest.mark.parametrize("how", ["exit", "sigkill"])
def test_killed_writer_leaves_a_readable_file(tmp_path, how):
    path = tmp_path / f"killed_{how}.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path), how],
                            stdout=subprocess.PIPE, text=True)
    if how == "sigkill":
        assert proc.stdout.readline().strip() == "ready"
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode != 0
    assert not mcap_reader.is_finished(path)

    states = mcap_reader.read_topics(path)["/left/robot_state"]
    assert [m.message["q"][0] for m in states] == list(range(600))
    assert states[-1].log_time_ns == 5_990_000_000


def test_recovery_read_stops_at_a_cut_off_chunk(tmp_path):
    path = tmp_path / "cut.mcap"
    w = McapWriter(path, flush_period_s=None)
    for i in range(50):
        w.write_energy(i, 0, i * 0.1)
        if i in (19, 39):
            w.flush()
    w.close()
    data = path.read_bytes()
    with open(path, "rb") as f:
        from mcap.reader import make_reader
        chunks = sorted(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)
    # Cut the file in the middle of the third chunk: the first two chunks (40 messages) survive.
    path.write_bytes(data[:chunks[2] + 30])
    messages = list(mcap_reader.iter_messages(path, "/energy"))
    assert [m.message["request"] for m in messages] == list(range(40))


def test_periodic_flush_bounds_what_a_kill_loses(tmp_path):
    path = tmp_path / "periodic.mcap"
    w = McapWriter(path, flush_period_s=0.05)
    w.write_energy(0, 0, 0.0)
    time.sleep(0.06)
    w.write_energy(1, 0, 0.1)  # the period has passed: this write flushes both
    assert len(list(mcap_reader.iter_messages(path, recover=True))) == 2
    w.close()
