"""A real Ray cluster: a head and a worker node started with Ray's CLI on this machine, a benchmark submitted to it with
`--ray-address`, and the worker node's raylet killed mid-benchmark. No finished run is lost, the lost run is rerun,
and the same command afterwards finds the benchmark complete, with the records of a serial run."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from icrl_bench.suite.store import ResultsStore

ray = pytest.importorskip("ray")
psutil = pytest.importorskip("psutil")

pytestmark = pytest.mark.slow
RAY = Path(sys.executable).with_name("ray")
CLI = [sys.executable, "-c", "import sys; from icrl_bench.suite.cli import main; sys.exit(main())"]
SEEDS, ITERATIONS = 4, 60
ONE_THREAD = {var: "1" for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS")}
PRESET = f"""description = "the Ray cluster test: al-rl on an 8x40 grid, about 4 s a run"
seeds = {SEEDS}
[[experiment]]
env = "icrl/Grid-v0"
learner = "policy-iteration"
env_kwargs = {{ rows = 8, cols = 40 }}
budget = {{ iterations = {ITERATIONS} }}
  [[experiment.algo]]
  name = "al-rl"
  params = {{ rho0 = 0.5 }}
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def netns() -> Iterator[list[str]]:
    """A network namespace of the test's own with loopback only, as a command prefix: Ray replaces a node address of
    127.0.0.1 by the machine's own and listens on every interface, so the cluster runs where loopback is all there is."""
    name = f"icrl-ray-{os.getpid()}"
    if shutil.which("ip") is None or subprocess.run(["ip", "netns", "add", name], capture_output=True).returncode:
        pytest.skip("needs `ip netns add` (root, iproute2): the cluster must not listen beyond loopback")
    try:
        subprocess.run(["ip", "netns", "exec", name, "ip", "link", "set", "lo", "up"], check=True, timeout=30)
        yield ["ip", "netns", "exec", name]
    finally:
        subprocess.run(["ip", "netns", "del", name], capture_output=True, timeout=30)


def _ray_cli(prefix: list[str], *args: str) -> None:
    """One `ray` command inside the test's namespace; its output in the failure message."""
    done = subprocess.run([*prefix, str(RAY), *args], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})
    assert done.returncode == 0, f"ray {' '.join(args)}:\n{done.stdout}\n{done.stderr}"


def _cluster_processes(temp_dir: str) -> list[Any]:
    """This cluster's processes: those started with its temp dir (GCS, raylets, agents) and their children (workers)."""
    found = {}
    for proc in psutil.process_iter(["cmdline"]):
        if any(temp_dir in part for part in proc.info["cmdline"] or ()):
            with_children = [proc]
            try:
                with_children += proc.children(recursive=True)
            except psutil.NoSuchProcess:
                pass
            found.update({p.pid: p for p in with_children})
    return list(found.values())


def _raylets(temp_dir: str) -> list[Any]:
    return [p for p in _cluster_processes(temp_dir) if p.name() == "raylet"]


@pytest.fixture
def cluster(netns: list[str]) -> Iterator[tuple[list[str], str, Any]]:
    """A head and a worker node, one CPU each, on loopback in the test's namespace; yields the namespace's command
    prefix, the address and the worker node's raylet.

    Torn down by killing this cluster's processes by their pids: `ray stop --force` would also kill every other Ray
    on the machine (another test's local Ray, say)."""
    if not RAY.exists():
        pytest.skip(f"no ray CLI beside {sys.executable}")
    temp_dir = tempfile.mkdtemp(prefix="icrl-ray-", dir="/tmp")  # short: Ray's socket paths must fit 107 characters
    address = f"127.0.0.1:{_free_port()}"
    try:
        _ray_cli(netns, "start", "--head", "--node-ip-address=127.0.0.1", f"--port={address.split(':')[1]}", "--num-cpus=1",
                 "--include-dashboard=false", f"--temp-dir={temp_dir}", "--disable-usage-stats")
        _ray_cli(netns, "start", f"--address={address}", "--node-ip-address=127.0.0.1", "--num-cpus=1",
                 f"--temp-dir={temp_dir}", "--disable-usage-stats")
        workers = [p for p in _raylets(temp_dir) if "--head" not in p.cmdline()]
        assert len(_raylets(temp_dir)) == 2 and len(workers) == 1, "expected a head and a worker raylet"
        yield netns, address, workers[0]
    finally:
        procs = _cluster_processes(temp_dir)
        for proc in procs:
            try:
                proc.kill()
            except psutil.NoSuchProcess:
                pass
        _, alive = psutil.wait_procs(procs, timeout=30)
        assert not alive, f"cluster processes outlived their kill: {alive}"
        shutil.rmtree(temp_dir, ignore_errors=True)


def _records(store: ResultsStore) -> dict[str, list[dict[str, Any]]]:
    """Every run's records without their wall-clock times (the one field that differs between executors)."""
    return {run.path.name: [{k: v for k, v in r.to_dict().items() if k != "wall_s"} for r in run.records()]
            for run in store.runs("cluster")}


def _early_run_on_worker(store: ResultsStore, raylet: Any) -> str | None:
    """A run that the worker node started after another run finished, in its first third (so that killing the node
    now loses it, not just its answer): its task's process is a child of that node's raylet."""
    runs = list(store.runs("cluster"))
    if not any(run.status()["status"] == "done" for run in runs):
        return None
    workers = {p.pid for p in raylet.children()}
    return next((run.path.name for run in runs if run.status()["status"] == "running"
                 and run.status().get("pid") in workers and 0 < len(run.records()) < ITERATIONS // 3), None)


def test_a_worker_node_dies_mid_benchmark(tmp_path: Path, cluster: tuple[list[str], str, Any]) -> None:
    netns, address, raylet = cluster
    preset = tmp_path / "cluster.toml"
    preset.write_text(PRESET)
    results = tmp_path / "results"  # one filesystem: both nodes see it
    command = [*netns, *CLI, "run", str(preset), "--executor", "ray", "--ray-address", address, "--results", str(results)]
    bench = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        # 600 s: about 4 s a run on an idle fast machine, but 12 s an iteration was measured on a slow one under load
        store, deadline, victim = ResultsStore(results), time.monotonic() + 600, None
        while victim is None and bench.poll() is None and time.monotonic() < deadline:
            time.sleep(0.1)
            victim = _early_run_on_worker(store, raylet)
        if victim is None:
            bench.kill()
            pytest.fail(f"no run was seen starting on the worker node after a finished one; the benchmark said:\n"
                        f"{bench.communicate(timeout=30)[0]}")
        finished_before = {run.path.name: run.records() for run in store.runs("cluster") if run.status()["status"] == "done"}
        os.kill(raylet.pid, signal.SIGKILL)
        output, _ = bench.communicate(timeout=600)
    finally:
        if bench.poll() is None:
            bench.kill()
            bench.communicate(timeout=30)
    assert bench.returncode == 0, output
    assert f"done {SEEDS}," in output and "Traceback" not in output, output
    assert "lost its worker or node; Ray reran it" in output, output
    statuses = {run.path.name: run.status() for run in store.runs("cluster")}
    assert all(s["status"] == "done" for s in statuses.values()), statuses
    assert statuses[victim]["attempts"] == 2 and len([s for s in statuses.values() if s["attempts"] == 1]) == SEEDS - 1
    runs = {run.path.name: run for run in store.runs("cluster")}
    for name, records in finished_before.items():  # what was finished before the node died is untouched
        assert statuses[name]["attempts"] == 1 and runs[name].records() == records

    again = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=240)
    assert again.returncode == 0 and f"done 0, skipped (already done) {SEEDS}," in again.stdout, again.stdout

    serial = subprocess.run([*CLI, "run", str(preset), "--executor", "serial", "--results", str(tmp_path / "serial")],
                            env={**os.environ, **ONE_THREAD}, capture_output=True, text=True, timeout=600)
    assert serial.returncode == 0 and f"done {SEEDS}," in serial.stderr, serial.stderr
    assert _records(store) == _records(ResultsStore(tmp_path / "serial")) and len(_records(store)) == SEEDS
