"""Distributed sweeps on a real local Ray cluster: a head node and a second worker node
started by the test on 127.0.0.1, a 2x2 sweep whose results equal a serial run's, and one
task whose worker is killed mid-way and which Ray retries."""

import os
import pathlib
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile

import pytest

ray = pytest.importorskip("ray")

from cinedrone import sweep  # noqa: E402

BIN = os.path.dirname(sys.executable)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cluster():
    port = free_port()
    # Ray's sockets live under its temp dir, and a Unix socket's path is at most 107 bytes:
    # pytest's own temp dirs are too deep for it under pytest-xdist (popen-gwN/...).
    temp = pathlib.Path(tempfile.mkdtemp(prefix="cd-ray-"))
    marker = str(temp / "killed")
    # Ray (>= 2.61) requires a cluster token on every node and the driver.
    token = secrets.token_hex(32)
    # Ray's workers inherit the raylet's environment: the fault injection is set there.
    env = dict(os.environ, CINEDRONE_SWEEP_KILL_ONCE=marker, CINEDRONE_SWEEP_KILL_SEED="2", RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=token)
    saved = {k: os.environ.get(k) for k in ("RAY_AUTH_MODE", "RAY_AUTH_TOKEN")}
    os.environ.update(RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=token)
    ray_cli = shutil.which("ray", path=BIN) or "ray"
    common = ["--num-cpus=1", "--disable-usage-stats"]

    def start(*args):
        done = subprocess.run([ray_cli, "start", *args, *common], env=env, capture_output=True, text=True)
        assert done.returncode == 0, f"ray start {' '.join(args)}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"

    start("--head", "--node-ip-address=127.0.0.1", f"--port={port}", "--include-dashboard=false", f"--temp-dir={temp}")
    try:
        start(f"--address=127.0.0.1:{port}", "--node-ip-address=127.0.0.1")
        yield f"127.0.0.1:{port}", marker
    finally:
        if ray.is_initialized():
            ray.shutdown()
        subprocess.run([ray_cli, "stop", "--force"], env=env, capture_output=True)
        shutil.rmtree(temp, ignore_errors=True)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def test_sweep_on_ray_equals_serial_and_survives_a_killed_task(cluster, tmp_path):
    address, marker = cluster
    grid = dict(worlds=["blockworld-train"], gammas=[0.3, 0.9], seeds=[1, 2], route="path", episodes=10, eval_world=None, eval_seed=4242, eval_episodes=2)
    rows = sweep.run_sweep(**grid, out=str(tmp_path / "ray"), address=address)
    assert ray.cluster_resources().get("CPU") == 2.0, "two nodes of one CPU each"
    ray.shutdown()
    # The cells of seed 2 were attempted first by a worker that was killed mid-way.
    assert os.path.exists(marker)
    serial = sweep.run_sweep(**grid, out=str(tmp_path / "serial"), serial=True)
    strip = lambda rs: [{k: v for k, v in r.items() if k != "run_dir"} for r in rs]  # noqa: E731
    assert strip(rows) == strip(serial)
    assert [(r["gamma"], r["seed"]) for r in rows] == [(0.3, 1), (0.3, 2), (0.9, 1), (0.9, 2)]
    text = (tmp_path / "ray" / "results.csv").read_text().splitlines()
    assert text[0].startswith("train_world,route,gamma,seed") and len(text) == 5
    assert (tmp_path / "ray" / "results.md").read_text().count("| blockworld-train | path |") == 4
    # Each cell trained with its own gamma (the resolved config beside the model says so).
    for r in rows:
        assert f"gamma = {r['gamma']}" in open(os.path.join(r["run_dir"], "config.toml")).read()
