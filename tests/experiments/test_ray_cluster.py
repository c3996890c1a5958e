"""``--engine ray --address`` on a real Ray cluster: a head and two worker nodes started as
separate processes with ``ray start`` (issue 18, item 6).

The head offers no CPU, so every task must go to a worker node; the experiment runs in its own
driver process (as ``gcs-loc experiment ... --engine ray --address HOST:PORT`` would: the test
session's in-process Ray of the other experiment tests stays out of it). The tasks must have
run on both workers, and every run's record must equal the local engine's bit for bit.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from .conftest import RUNS, TINY
from .test_experiments import _without_timing

# a cluster start, a driver and a drained stop: minutes on a busy 2-core machine
pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

RAY = Path(sys.executable).with_name("ray")
# token authentication off on every process alike (a ~/.ray/auth_token left by another run
# would otherwise switch the head to tokens that the driver does not send)
ENV = {**os.environ, "RAY_AUTH_MODE": "disabled", "RAY_USAGE_STATS_ENABLED": "0"}


def _free_ports(n: int) -> list[int]:
    """``n`` distinct free TCP ports below the kernel's ephemeral range (23000-31999), so that
    no port the Ray processes pick themselves (bind to port 0) can take one in between."""
    lo, hi = 23000, 32000
    start = lo + (os.getpid() * 97) % (hi - lo)
    socks: list[socket.socket] = []
    try:
        for k in range(hi - lo):
            if len(socks) == n:
                break
            s = socket.socket()
            try:
                s.bind(("127.0.0.1", lo + (start - lo + k) % (hi - lo)))
            except OSError:
                s.close()
                continue
            socks.append(s)
        if len(socks) < n:
            pytest.fail(f"fewer than {n} free ports in {lo}-{hi}")
        return [int(s.getsockname()[1]) for s in socks]
    finally:
        for s in socks:
            s.close()


class _Node:
    """``ray start --block ARGS`` in its own process group (stopped as a whole), its output
    read on a thread."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen([str(RAY), "start", "--block", "--disable-usage-stats",
                                      "--node-ip-address=127.0.0.1", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True, env=ENV, start_new_session=True)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)

    def wait_started(self, timeout_s: float = 180.0) -> None:
        """Until it says its runtime started (so that the next node's ``ray start`` does not
        race it for the ports Ray picks itself)."""
        t_end = time.monotonic() + timeout_s
        while not any("Ray runtime started" in ln for ln in self.lines):
            if self.proc.poll() is not None or time.monotonic() > t_end:
                pytest.fail("ray start failed: " + "".join(self.lines)[-2000:])
            time.sleep(0.2)

    def stop(self, timeout_s: float) -> None:
        for sig, wait_s in ((signal.SIGTERM, timeout_s), (signal.SIGKILL, 15.0)):
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(timeout=wait_s)
                break
            except subprocess.TimeoutExpired:
                continue
        self._reader.join(timeout=5.0)
        self.proc.stdout.close()


@contextmanager
def ray_cluster(workers: int = 2) -> Iterator[tuple[str, list[_Node]]]:
    """A head (0 CPUs) and ``workers`` worker nodes (1 CPU each) on this machine, started one
    after another; yields the head's address and the nodes. Nodes on one machine need their
    own ports (node and object managers, metrics, the dashboard and runtime-env agents, worker
    ports)."""
    if not RAY.is_file():
        pytest.fail(f"{RAY} is needed (ray is a dev dependency of the project)")
    port, *ports = _free_ports(1 + 6 * workers)
    nodes = [_Node(["--head", f"--port={port}", "--num-cpus=0", "--include-dashboard=false"])]
    try:
        nodes[0].wait_started()
        for k in range(workers):
            p = ports[6 * k: 6 * k + 6]
            lo = 20000 + 1000 * k  # worker ports: above the default 10002-19999, below 23000
            nodes.append(_Node([
                f"--address=127.0.0.1:{port}", "--num-cpus=1", f"--node-manager-port={p[0]}",
                f"--object-manager-port={p[1]}", f"--metrics-export-port={p[2]}",
                f"--dashboard-agent-listen-port={p[3]}", f"--dashboard-agent-grpc-port={p[4]}",
                f"--runtime-env-agent-port={p[5]}", f"--min-worker-port={lo}",
                f"--max-worker-port={lo + 999}"]))
            nodes[-1].wait_started()
        yield f"127.0.0.1:{port}", nodes
    finally:
        for node in nodes[1:]:  # the workers first: they drain through the head
            node.stop(40.0)
        nodes[0].stop(20.0)


DRIVER = """
import json, sys, time
import ray
from gcs_loc.experiments.base import ExperimentOptions
from gcs_loc.experiments.engines import RayEngine
from gcs_loc.experiments.runner import run_experiment

address, out, runs, opts = sys.argv[1], sys.argv[2], int(sys.argv[3]), json.loads(sys.argv[4])
ray.init(address=address, log_to_driver=False)
t_end = time.monotonic() + 120
while len([n for n in ray.nodes() if n["Alive"]]) < 3:
    if time.monotonic() > t_end:
        raise SystemExit("the cluster never had three nodes")
    time.sleep(0.5)
cpus = {n["NodeID"]: n["Resources"].get("CPU", 0.0) for n in ray.nodes() if n["Alive"]}
engine = RayEngine(address=address)
run_experiment("fig13", runs=runs, out_dir=out, engine=engine,
               options=ExperimentOptions(**opts), progress=False)
print(json.dumps({"tasks_per_node": engine.tasks_per_node, "cpus": cpus}))
"""


def test_a_three_node_cluster_runs_an_experiment_on_both_workers_as_the_local_engine(
        tmp_path, experiment_outputs) -> None:
    out = tmp_path / "fig13"
    with ray_cluster(workers=2) as (address, nodes):
        done = subprocess.run([sys.executable, "-c", DRIVER, address, str(out), str(RUNS),
                               json.dumps(TINY.as_dict())], capture_output=True, text=True,
                              env=ENV, timeout=600)
    assert all(n.proc.poll() is not None for n in nodes)  # the cluster is gone
    assert done.returncode == 0, done.stderr[-2000:] + "".join(
        "".join(n.lines)[-1000:] for n in nodes)
    got = json.loads(done.stdout.strip().splitlines()[-1])
    nodes, cpus = got["tasks_per_node"], got["cpus"]
    assert len(cpus) == 3 and sorted(cpus.values()) == [0.0, 1.0, 1.0]
    # every task on a worker (the head has no CPU), and both workers had some
    assert set(nodes) == {n for n, c in cpus.items() if c == 1.0}, got
    assert sum(nodes.values()) == RUNS * 3
    # the same numbers as the local engine, run by run
    local = experiment_outputs["local"]["fig13"]
    files = sorted((local.out_dir / "runs").rglob("*.json"))
    assert len(files) == RUNS * 3
    for f in files:
        rel = f.relative_to(local.out_dir)
        ra = json.loads(f.read_text())["record"]
        rb = json.loads((out / rel).read_text())["record"]
        assert _without_timing(ra) == _without_timing(rb), str(rel)
    summary = json.loads((out / "summary.json").read_text())
    assert _without_timing(summary["methods"]) == _without_timing(local.summary["methods"])
