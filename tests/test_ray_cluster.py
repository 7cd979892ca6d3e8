"""A two-node Ray cluster on this machine (`ray start --head` and `ray start --address`) runs an evaluation.

Both nodes are started with `--block` as children of the test, so terminating them tears down exactly the
processes they started (never `ray stop`, which would end every Ray on a shared machine). Each node gets
its own free ports and the head a private temporary folder, so the test joins no other cluster and no
`ray.init()` elsewhere finds this one.
"""

import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

RAY = Path(sys.executable).with_name("ray")


def _free_ports(n):
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _node_ports():
    p = _free_ports(4)
    return ["--dashboard-agent-listen-port", str(p[0]), "--dashboard-agent-grpc-port", str(p[1]),
            "--metrics-export-port", str(p[2]), "--runtime-env-agent-port", str(p[3])]


@pytest.mark.slow
def test_an_evaluation_runs_on_a_two_node_cluster_started_here(tmp_path):
    if not RAY.exists():
        pytest.fail(f"{RAY} not found: ray is a dependency of lapdrake")
    temp_dir = tempfile.mkdtemp(prefix="rt", dir="/tmp")   # short: Ray's socket paths must fit 107 bytes
    (port,) = _free_ports(1)
    address = f"127.0.0.1:{port}"
    # Ray 2.60 clusters authenticate by token: this cluster's own, handed to every process by environment.
    env = {**os.environ, "RAY_TMPDIR": temp_dir, "OMP_NUM_THREADS": "1", "RAY_AUTH_MODE": "token",
           "RAY_AUTH_TOKEN": secrets.token_hex(16)}
    # No --node-ip-address: Ray rewrites a loopback bootstrap address to the machine's own address, which
    # the nodes must then listen on.
    common = ["--num-cpus", "1", "--block", "--disable-usage-stats"]
    nodes = []
    try:
        nodes.append(subprocess.Popen(
            [str(RAY), "start", "--head", "--port", str(port),
             "--include-dashboard", "false", "--temp-dir", temp_dir, *common, *_node_ports()],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        time.sleep(8)
        nodes.append(subprocess.Popen(
            [str(RAY), "start", "--address", address, *common, *_node_ports()],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        # Wait until both nodes have joined (each gives 1 CPU).
        probe = ("import ray, sys; ray.init(address=sys.argv[1], log_to_driver=False); "
                 "print(int(ray.cluster_resources().get('CPU', 0)))")
        deadline = time.monotonic() + 90
        while True:
            try:
                got = subprocess.run([sys.executable, "-c", probe, address], env=env, capture_output=True,
                                     text=True, timeout=60)
            except subprocess.TimeoutExpired as e:
                got = subprocess.CompletedProcess(e.cmd, 1, "", "probe timed out")
            if got.stdout.strip() == "2":
                break
            assert time.monotonic() < deadline, f"the cluster did not reach 2 CPUs: {got.stdout} {got.stderr[-500:]}"
            assert all(n.poll() is None for n in nodes), "a ray node exited"
            time.sleep(2)
        out = tmp_path / "eval"
        run = subprocess.run([sys.executable, "-m", "lapdrake.cli", "evaluate", "--episodes", "4",
                              "--duration", "0.5", "--ray-address", address, "--out", str(out), "--no-progress"],
                             env=env, capture_output=True, text=True, timeout=600)
        assert run.returncode == 0, run.stderr[-2000:]
        summary = json.loads((out / "summary.json").read_text())
        assert summary["n"] == 4 and summary["run"]["ray_address"] == address
        nodes_used = {json.loads(p.read_text())["task"]["node"] for p in (out / "episodes").glob("*.json")}
        assert len(nodes_used) == 2, f"the tasks ran on {nodes_used}"
    finally:
        for node in reversed(nodes):
            node.terminate()
        for node in reversed(nodes):
            try:
                node.wait(timeout=60)
            except subprocess.TimeoutExpired:
                node.kill()
                node.wait()
        shutil.rmtree(temp_dir, ignore_errors=True)
