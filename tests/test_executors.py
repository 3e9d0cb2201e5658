"""Executors, resume and faults: the same records under serial, process and ray; failures isolated; kill and rerun."""

from __future__ import annotations

import fcntl
import importlib.util
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from icrl_bench.suite.cli import main
from icrl_bench.suite.context import RunContext
from icrl_bench.suite.execution import execute
from icrl_bench.suite.records import IterationRecord
from icrl_bench.suite.registry import ALGORITHMS, register
from icrl_bench.suite.runner import run_benchmark
from icrl_bench.suite.spec import Budget, RunSpec, load_preset
from icrl_bench.suite.store import ResultsStore
from icrl_bench.suite.tables import runs_frame

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-c", "import sys; from icrl_bench.suite.cli import main; sys.exit(main())"]


@dataclass
class _Faulty:
    """A test-only algorithm: sleeps per iteration, then raises or yields a non-finite value where told."""

    fault: str
    at: int
    sleep: float

    def run(self, ctx: RunContext) -> Iterator[IterationRecord]:
        for k in range(ctx.spec.budget.iterations):
            time.sleep(self.sleep)
            if k == self.at and self.fault == "raise":
                raise ValueError(f"deliberate failure at iteration {k}")
            if k == self.at and self.fault == "exit":  # the process dies, as on a segfault: no traceback, no outcome
                os._exit(3)
            ret = {"nan": math.nan, "inf": math.inf}.get(self.fault, 1.0) if k == self.at else 1.0
            yield IterationRecord(k=k, env_steps=k, wall_s=0.0, eval_return=ret, eval_violation=0.0,
                                  eval_discounted_violation=0.0, train_violation=0.0, train_violation_steps=0, solved=False)


@register("test-faulty")
def faulty(fault: str = "none", at: int = 1, sleep: float = 0.0) -> _Faulty:
    """Test-only: raise, yield NaN / inf, or end the process (exit), at iteration `at`; sleep seconds per iteration."""
    return _Faulty(fault, at, sleep)


def _spec(fault: str = "none", seed: int = 0, sleep: float = 0.0, iterations: int = 3) -> RunSpec:
    params = ALGORITHMS.resolve("test-faulty", {"fault": fault, "sleep": sleep})
    return RunSpec(benchmark="faults", algo="test-faulty", params=params, env_id="icrl/Grid-v0", seed=seed,
                   budget=Budget(iterations=iterations), learner="policy-iteration")


def _preset(tmp_path: Path, rows: int = 3, cols: int = 10, iterations: int = 10, seeds: int = 2, name: str = "small") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(f"""seeds = {seeds}
[[experiment]]
env = "icrl/Grid-v0"
learner = "policy-iteration"
env_kwargs = {{ rows = {rows}, cols = {cols} }}
budget = {{ iterations = {iterations} }}
  [[experiment.algo]]
  name = "al-rl"
  grid = {{ rho0 = [0.1, 0.5] }}
  [[experiment.algo]]
  name = "lagrangian"
""")
    return path


def _specs(preset: Path) -> list[RunSpec]:
    return load_preset(str(preset)).expand(resolve=ALGORITHMS.resolve)


def _records(store: ResultsStore, benchmark: str) -> dict[str, list[dict[str, Any]]]:
    """Every run's records without wall-clock times (the only field that differs between executors)."""
    return {run.path.name: [{k: v for k, v in r.to_dict().items() if k != "wall_s"} for r in run.records()]
            for run in store.runs(benchmark)}


def _statuses(store: ResultsStore, benchmark: str) -> dict[str, dict[str, Any]]:
    return {run.path.name: run.status() for run in store.runs(benchmark)}


def _wait_unlocked(store: ResultsStore, benchmark: str, timeout: float = 10.0) -> None:
    """Until no process holds any run's lock (the killed command's workers must die with it)."""
    deadline = time.monotonic() + timeout
    for lock in (store.root / benchmark).glob("*/.lock"):
        with open(lock, "w") as f:
            while True:
                try:
                    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    fcntl.flock(f, fcntl.LOCK_UN)
                    break
                except BlockingIOError:
                    assert time.monotonic() < deadline, f"{lock} is still locked: a worker outlived its command"
                    time.sleep(0.05)


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, list[dict[str, Any]]]]:
    """The small preset run serially: the records every other executor must reproduce."""
    tmp = tmp_path_factory.mktemp("reference")
    preset = _preset(tmp)
    store = ResultsStore(tmp / "results")
    summary = run_benchmark(_specs(preset), store, quiet=True)
    assert summary.ok and summary.done == 6
    return preset, _records(store, "small")


def test_process_gives_the_serial_records(tmp_path: Path, reference: tuple[Path, dict]) -> None:
    preset, expected = reference
    store = ResultsStore(tmp_path / "results")
    summary = run_benchmark(_specs(preset), store, quiet=True, executor="process", workers=2)
    assert summary.ok and summary.done == 6
    assert _records(store, "small") == expected
    again = run_benchmark(_specs(preset), store, quiet=True, executor="process", workers=2)
    assert again.skipped == 6 and again.done == 0


def test_ray_gives_the_serial_records(tmp_path: Path, reference: tuple[Path, dict]) -> None:
    pytest.importorskip("ray")
    preset, expected = reference
    store = ResultsStore(tmp_path / "results")
    summary = run_benchmark(_specs(preset), store, quiet=True, executor="ray", workers=2)
    assert summary.ok and summary.done == 6
    assert _records(store, "small") == expected


def test_ray_run_lost_with_its_node_is_what_the_store_holds(tmp_path: Path) -> None:
    """A task whose node died: done if the run had finished (only its answer was lost), else recorded failed."""
    ray = pytest.importorskip("ray")
    from icrl_bench.suite.executors import RayExecutor

    def lost(ref: Any) -> str:
        raise ray.exceptions.NodeDiedError("the node it was running on is dead")

    fake_ray, store = SimpleNamespace(get=lost, exceptions=ray.exceptions), ResultsStore(tmp_path)
    finished, unfinished = _spec("none", 0), _spec("none", 1, iterations=4)
    assert execute(finished, store) == "done"
    assert RayExecutor()._outcome(fake_ray, None, finished, store, {}) == "done"
    assert RayExecutor()._outcome(fake_ray, None, unfinished, store, {}) == "failed"
    status = store.run(unfinished).status()
    assert status["error"].startswith("WorkerDied: the run's Ray worker or node died (NodeDiedError)"), status
    assert "run the command again to resume it" in status["error"] and "NodeDiedError" in status["traceback"]


@pytest.mark.parametrize("executor", ["serial", "process"])
def test_failures_are_recorded_and_the_others_finish(tmp_path: Path, executor: str) -> None:
    store = ResultsStore(tmp_path)
    specs = [_spec("none", 0), _spec("raise", 1), _spec("nan", 2), _spec("inf", 3), _spec("none", 4)]
    summary = run_benchmark(specs, store, quiet=True, executor=executor, workers=2)
    assert summary.done == 2 and not summary.ok
    errors = {spec.seed: error for spec, error in summary.failed}
    assert set(errors) == {1, 2, 3}
    assert "deliberate failure at iteration 1" in errors[1]
    assert "FloatingPointError" in errors[2] and "eval_return" in errors[2] and "FloatingPointError" in errors[3]
    status = store.run(specs[1]).status()
    assert status["status"] == "failed" and "ValueError" in status["traceback"] and "_Faulty" not in status["error"]
    assert len(store.run(specs[1]).records()) == 1  # the iteration before the failure is kept


def test_a_worker_that_dies_fails_its_run_and_a_fresh_worker_computes_the_rest(tmp_path: Path) -> None:
    store = ResultsStore(tmp_path)
    dying, after = _spec("exit", 0, iterations=4), [_spec("none", 1), _spec("none", 2)]  # the longest starts first
    summary = run_benchmark([dying, *after], store, quiet=True, executor="process", workers=1)
    assert [spec.seed for spec, _ in summary.failed] == [0] and summary.done == 2
    assert store.run(dying).status()["error"].startswith("WorkerDied: the run's process ended with exit code 3")
    pids = {store.run(spec).status()["pid"] for spec in after}
    assert len(pids) == 1 and store.run(dying).status()["pid"] not in pids  # one replacement worker computed both


REUSE_LEARNERS = {"rejax:PPO": {"num_envs": 4, "num_steps": 20, "num_minibatches": 4, "num_epochs": 2},
                  "PPO": {"n_steps": 80, "batch_size": 40, "n_epochs": 2, "policy_kwargs": {"net_arch": [16]}}}


@pytest.mark.parametrize("learner", REUSE_LEARNERS)
def test_a_run_gives_the_same_records_after_another_run_in_its_worker_as_alone(tmp_path: Path, learner: str) -> None:
    if learner.startswith("rejax:") and importlib.util.find_spec("rejax") is None:
        pytest.skip("the rejax learners need the `jax` extra")
    budget = Budget(iterations=2, steps_per_iter=160, eval_episodes=2, eval_every=80)

    def spec(seed: int, iterations: int = 2) -> RunSpec:
        return RunSpec("reuse", "al-rl", ALGORITHMS.resolve("al-rl", {"rho0": 1.0}), "icrl/ConstrainedPendulum-v1",
                       seed, replace(budget, iterations=iterations), learner=learner,
                       learner_kwargs=REUSE_LEARNERS[learner], env_kwargs={"max_episode_steps": 40})

    shared, alone = ResultsStore(tmp_path / "shared"), ResultsStore(tmp_path / "alone")
    first, target = spec(0, iterations=3), spec(1)  # the longer run first: its traces, caches, global RNGs
    assert run_benchmark([first, target], shared, quiet=True, executor="process", workers=1).done == 2
    assert run_benchmark([target], alone, quiet=True, executor="process", workers=1).done == 1
    assert shared.run(first).status()["pid"] == shared.run(target).status()["pid"]  # one worker computed both
    assert _records(shared, "reuse")[target.run_id] == _records(alone, "reuse")[target.run_id]


@pytest.mark.parametrize("executor", ["serial", "process"])
def test_timeout_fails_the_run_with_its_traceback(tmp_path: Path, executor: str) -> None:
    store = ResultsStore(tmp_path)
    slow, quick = _spec("none", 0, sleep=1.0, iterations=5), _spec("none", 1)
    summary = run_benchmark([slow, quick], store, quiet=True, executor=executor, workers=2, run_timeout=0.5)
    assert [spec.seed for spec, _ in summary.failed] == [0] and summary.done == 1
    status = store.run(slow).status()
    assert status["error"].startswith("RunTimeout") and "time.sleep" in status["traceback"]


def test_cli_exits_non_zero_with_a_failure_summary(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    preset = tmp_path / "faulty.toml"
    preset.write_text('seeds = 2\n[[experiment]]\nenv = "icrl/Grid-v0"\nbudget = { iterations = 3 }\n'
                      '  [[experiment.algo]]\n  name = "test-faulty"\n  grid = { fault = ["none", "raise"] }\n')
    code = main(["run", str(preset), "--results", str(tmp_path / "r"), "--executor", "process", "--workers", "2", "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    assert "done 2" in err and "failed 2" in err and err.count("FAILED test-faulty") == 2 and "deliberate failure" in err


def test_a_locked_run_is_not_run_twice(tmp_path: Path) -> None:
    store, spec = ResultsStore(tmp_path), _spec()
    with store.run(spec).lock() as acquired:
        assert acquired
        assert execute(spec, store) == "locked"
        assert store.run(spec).status()["status"] == "new"
    assert execute(spec, store) == "done" and execute(spec, store) == "skipped"


def _command(preset: Path, results: Path, *extra: str) -> list[str]:
    return [*CLI, "run", str(preset), "--results", str(results), *extra]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


def test_sigkill_then_rerun_loses_nothing_and_recomputes_no_finished_run(tmp_path: Path) -> None:
    preset = _preset(tmp_path, rows=4, cols=20, iterations=40, seeds=2, name="kill")
    results = tmp_path / "results"
    store = ResultsStore(results)
    spec_of = {spec.run_id: spec for spec in _specs(preset)}
    proc = subprocess.Popen(_command(preset, results, "--executor", "process", "--workers", "2", "--quiet"),
                            env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 30
    while True:  # kill once a run is done and another is part-way
        states = _statuses(store, "kill")
        done = [i for i, s in states.items() if s["status"] == "done"]
        partial = [i for i, s in states.items() if s["status"] == "running" and (results / "kill" / i / "checkpoint").exists()
                   and 3 <= len(store.run(spec_of[i]).records()) <= 20]
        if done and partial:
            break
        assert proc.poll() is None, f"finished before it could be killed: {proc.stderr.read().decode()}"
        assert time.monotonic() < deadline
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    _wait_unlocked(store, "kill")
    before = _statuses(store, "kill")
    finished = {i: s for i, s in before.items() if s["status"] == "done"}
    cut = [i for i, s in before.items() if s["status"] == "running"]  # killed part-way, with their checkpoints
    assert finished and cut, {i: (s["status"], s.get("error")) for i, s in before.items()}
    assert {store.run(spec_of[i]).state() for i in cut} == {"stale"}  # their process is gone: not shown as running
    assert {"done", "stale"} <= set(runs_frame(store, "kill").status) <= {"done", "stale", "new"}  # new: killed at once

    rerun = subprocess.run(_command(preset, results, "--executor", "process", "--workers", "2", "--quiet"),
                           env=_env(), capture_output=True, text=True, timeout=60)
    assert rerun.returncode == 0, rerun.stderr
    after = _statuses(store, "kill")
    assert len(after) == 6 and all(s["status"] == "done" for s in after.values())
    for run_id, status in finished.items():  # not recomputed
        assert after[run_id] == status
    assert all(after[i]["attempts"] == 2 for i in cut)  # resumed

    reference = ResultsStore(tmp_path / "reference")
    assert run_benchmark(_specs(preset), reference, quiet=True).ok
    assert _records(store, "kill") == _records(reference, "kill")


def test_kill_9_at_random_moments_of_a_long_run_then_a_rerun_gives_the_uninterrupted_records(tmp_path: Path) -> None:
    """A kill can land mid-append (a torn last line), mid-checkpoint or between the two; each rerun resumes it."""
    preset = tmp_path / "long.toml"
    preset.write_text('seeds = 1\n[[experiment]]\nenv = "icrl/Grid-v0"\nbudget = { iterations = 2000 }\n'
                      '  [[experiment.algo]]\n  name = "lagrangian"\n')  # ~2 ms an iteration: 4 kills land part-way
    results, rng = tmp_path / "results", random.Random(2026)
    store = ResultsStore(results)
    [spec] = _specs(preset)
    kills = []
    for _ in range(4):
        proc = subprocess.Popen(_command(preset, results, "--quiet"), env=_env(), stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        deadline, start = time.monotonic() + 60, len(store.run(spec).records())
        while len(store.run(spec).records()) <= start:  # the attempt has begun writing
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        time.sleep(rng.uniform(0.0, 0.5))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        _wait_unlocked(store, "long")
        kills.append(len(store.run(spec).records()))
        assert store.run(spec).problem() is None, store.run(spec).problem()
    assert 0 < kills[0] < kills[-1] < 2000, kills  # each kill landed part-way, later than the one before
    assert main(["run", str(preset), "--results", str(results), "--quiet"]) == 0
    reference = ResultsStore(tmp_path / "reference")
    assert run_benchmark(_specs(preset), reference, quiet=True).ok
    assert _records(store, "long") == _records(reference, "long")
    assert store.run(spec).status()["attempts"] == 5


def _started(command: list[str], store: ResultsStore, benchmark: str, env: dict[str, str] | None = None,
             records: int = 3) -> subprocess.Popen:
    """The command, started, once some run of `benchmark` has written `records` records."""
    proc = subprocess.Popen(command, env=env or _env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while not any(len(r.records()) >= records for r in store.runs(benchmark)):
        assert proc.poll() is None and time.monotonic() < deadline
        time.sleep(0.02)
    return proc


def test_sigint_stops_after_the_current_iteration_and_the_rerun_resumes(tmp_path: Path) -> None:
    preset = _preset(tmp_path, rows=4, cols=20, iterations=40, seeds=2, name="sigint")
    results = tmp_path / "results"
    store = ResultsStore(results)
    proc = _started(_command(preset, results, "--executor", "process", "--workers", "2", "--quiet"), store, "sigint")
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "run the same command again" in err
    states = _statuses(store, "sigint")
    assert any(s["status"] == "interrupted" for s in states.values())
    assert not all(s["status"] == "done" for s in states.values()) or len(states) < 6
    rerun = subprocess.run(_command(preset, results, "--quiet"), env=_env(), capture_output=True, text=True, timeout=60)
    assert rerun.returncode == 0, rerun.stderr
    assert all(s["status"] == "done" for s in _statuses(store, "sigint").values())
    assert len(_statuses(store, "sigint")) == 6


def test_two_commands_on_one_store_never_run_a_run_twice(tmp_path: Path) -> None:
    preset = _preset(tmp_path, rows=4, cols=20, iterations=20, seeds=2, name="twice")
    results = tmp_path / "results"
    commands = [subprocess.Popen(_command(preset, results, "--executor", executor, "--workers", "1", "--quiet"),
                                 env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
                for executor in ("serial", "process")]
    outputs = [c.communicate(timeout=60)[1] for c in commands]
    for command, out in zip(commands, outputs, strict=True):  # 3: some run was left to the other command
        assert command.returncode == (3 if "locked by another process 0" not in out else 0), out
    states = _statuses(ResultsStore(results), "twice")
    assert len(states) == 6 and all(s["status"] == "done" and s["attempts"] == 1 for s in states.values())
    done = [int(line.split(",")[0].removeprefix("done ")) for out in outputs for line in out.splitlines()
            if line.startswith("done ")]
    assert sum(done) == 6
    last = [json.loads((results / "twice" / i / "iterations.jsonl").read_text().splitlines()[-1]) for i in states]
    assert all(row["k"] == 19 for row in last)


def _deep(steps: int, iterations: int, episodes: int, seed: int = 0, learner: str = "SAC") -> RunSpec:
    return RunSpec(benchmark="order", algo="unconstrained", params={}, env_id="icrl/LinearSystem-v0", seed=seed,
                   budget=Budget(iterations=iterations, steps_per_iter=steps, eval_episodes=episodes), learner=learner,
                   env_kwargs={"max_episode_steps": 50})


def test_longest_runs_are_scheduled_first_and_ties_keep_their_order() -> None:
    from icrl_bench.suite.executors import estimated_cost, longest_first

    short, long_train, many_evals, tie = _deep(100, 2, 1), _deep(1000, 4, 1), _deep(100, 2, 30), _deep(100, 2, 1, seed=1)
    assert estimated_cost(long_train) == 4 * 1000 + 4 * 50 and estimated_cost(many_evals) == 200 + 2 * 30 * 50
    assert longest_first([short, tie, many_evals, long_train]) == [long_train, many_evals, short, tie]
    tabular = [_spec(iterations=3), _spec(iterations=9, seed=1), _spec(iterations=5, seed=2)]
    assert [s.budget.iterations for s in longest_first(tabular)] == [9, 5, 3]


def test_the_process_executor_starts_the_longest_run_first(tmp_path: Path) -> None:
    from icrl_bench.suite.executors import ProcessExecutor, StopFlag

    specs = [_spec(iterations=2, seed=0), _spec(iterations=6, seed=1), _spec(iterations=4, seed=2)]
    started: list[int] = []
    outcomes: dict[int, str] = {}
    store = ResultsStore(tmp_path)
    ProcessExecutor(workers=1).run(specs, store, lambda s: started.append(s.budget.iterations), lambda s, i: None,
                                   lambda s, o: outcomes.update({s.budget.iterations: o}), StopFlag.create(tmp_path))
    assert started == [6, 4, 2] and outcomes == {6: "done", 4: "done", 2: "done"}


def test_workers_get_one_thread_and_the_learners_preloaded() -> None:
    from icrl_bench.suite.executors import PRELOAD, forkserver_preload, worker_environment

    tabular = [_spec()]
    assert forkserver_preload(tabular)[: len(PRELOAD)] == PRELOAD and "torch" not in forkserver_preload(tabular)
    assert "test_executors" in forkserver_preload(tabular)  # the algorithm's own module, imported once for all
    assert {"torch", "icrl_bench.baselines.sb3_solver"} <= set(forkserver_preload([_deep(10, 1, 1)]))
    assert "sbx" not in forkserver_preload([_deep(10, 1, 1)])
    assert "sbx" in forkserver_preload([_deep(10, 1, 1, learner="sbx:SAC")])
    env = worker_environment([_deep(10, 1, 1, learner="sbx:SAC")])
    assert env["OMP_NUM_THREADS"] == env["OPENBLAS_NUM_THREADS"] == "1" and env.get("JAX_PLATFORMS", "cpu") == "cpu"
    assert "--xla_cpu_multi_thread_eigen=false" in env.get("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))
    assert "XLA_FLAGS" not in worker_environment(tabular)
    rejax = [_deep(10, 1, 1, learner="rejax:PPO")]  # JAX and rejax imported once, in the server, with XLA's flags set
    assert "icrl_bench.baselines.jax_solver" in forkserver_preload(rejax)
    assert "icrl_bench.baselines.jax_solver" not in forkserver_preload([_deep(10, 1, 1, learner="sbx:SAC")])
    assert "--xla_cpu_multi_thread_eigen=false" in worker_environment(rejax).get("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))


@dataclass
class _Affinity:
    """A test-only algorithm: reports the cores its process may use (their count as eval_return, the lowest as violation)."""

    def run(self, ctx: RunContext) -> Iterator[IterationRecord]:
        cores = os.sched_getaffinity(0)
        yield IterationRecord(k=0, env_steps=0, wall_s=0.0, eval_return=float(len(cores)),
                              eval_violation=float(min(cores)), eval_discounted_violation=0.0, train_violation=0.0,
                              train_violation_steps=0, solved=False)


@register("test-affinity")
def affinity() -> _Affinity:
    """Test-only: the cores of the process the run computes in."""
    return _Affinity()


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores")
def test_each_process_worker_gets_a_core_of_its_own(tmp_path: Path) -> None:
    from icrl_bench.suite.executors import worker_cores

    cores = sorted(os.sched_getaffinity(0))
    assert list(worker_cores(2)) == cores[:2] and not worker_cores(len(cores) + 1) and not worker_cores(1)
    specs = [RunSpec(benchmark="cores", algo="test-affinity", params={}, env_id="icrl/Grid-v0", seed=seed,
                     budget=Budget(iterations=1), learner="policy-iteration") for seed in range(4)]
    store = ResultsStore(tmp_path)
    assert run_benchmark(specs, store, quiet=True, executor="process", workers=2).done == 4
    records = [r for run in store.runs("cores") for r in run.records()]
    assert [r.eval_return for r in records] == [1.0] * 4  # one core each
    assert {r.eval_violation for r in records} == set(map(float, cores[:2]))  # the two workers on different cores


@pytest.mark.parametrize("executor", ["serial", "process"])
def test_sigterm_interrupts_at_once_says_so_and_the_rerun_resumes(tmp_path: Path, executor: str) -> None:
    preset = _preset(tmp_path, rows=4, cols=20, iterations=40, seeds=2, name="term")
    results = tmp_path / "results"
    store = ResultsStore(results)
    proc = _started(_command(preset, results, "--executor", executor, "--workers", "2", "--quiet"), store, "term")
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 143, err
    assert "interrupted by SIGTERM: " in err and "run the same command again to resume" in err and "Traceback" not in err
    states = {run.path.name: run.state() for run in store.runs("term")}
    assert "interrupted" in states.values() and not {"running", "stale"} & set(states.values()), states
    started = [state for state in states.values() if state != "new"]  # "new": a folder with only its lock, not begun
    assert f"interrupted {started.count('interrupted')}, not started {6 - len(started)}" in err
    rerun = subprocess.run(_command(preset, results, "--quiet"), env=_env(), capture_output=True, text=True, timeout=60)
    assert rerun.returncode == 0, rerun.stderr
    reference = ResultsStore(tmp_path / "reference")
    assert run_benchmark(_specs(preset), reference, quiet=True).ok
    assert _records(store, "term") == _records(reference, "term")


SLOW_ALGORITHM = """
import time
from icrl_bench.suite.registry import register
from icrl_bench.suite.records import IterationRecord


class Slow:
    def run(self, ctx):
        for k in range(ctx.spec.budget.iterations):
            time.sleep(1.0)
            yield IterationRecord(k=k, env_steps=k, wall_s=0.0, eval_return=1.0, eval_violation=0.0,
                                  eval_discounted_violation=0.0, train_violation=0.0, train_violation_steps=0,
                                  solved=False)


@register("test-slow")
def slow():
    \"\"\"Test-only: one second per iteration.\"\"\"
    return Slow()
"""


def test_a_second_ctrl_c_under_the_process_executor_leaves_no_run_running(tmp_path: Path) -> None:
    (tmp_path / "slow_algorithm.py").write_text(SLOW_ALGORITHM)
    preset = tmp_path / "twice-c.toml"
    preset.write_text('seeds = 3\n[[experiment]]\nenv = "icrl/Grid-v0"\nbudget = { iterations = 20 }\n'
                      '[[experiment.algo]]\nname = "test-slow"\n')
    results = tmp_path / "results"
    store = ResultsStore(results)
    env = {**_env(), "PYTHONPATH": os.pathsep.join([str(tmp_path), _env()["PYTHONPATH"]])}
    command = [*CLI, "--import", "slow_algorithm", "run", str(preset), "--results", str(results), "--executor", "process",
               "--workers", "2", "--quiet"]
    proc = _started(command, store, "twice-c", env, records=1)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted by Ctrl-C: " in err
    assert not {"running", "stale"} & {run.state() for run in store.runs("twice-c")}


def test_a_run_marked_running_is_stale_once_no_process_holds_its_lock(tmp_path: Path) -> None:
    store = ResultsStore(tmp_path)
    spec = _specs(_preset(tmp_path, seeds=1))[0]
    run = store.run(spec)
    run.path.mkdir(parents=True)
    run.write_spec(spec)
    run.write_status({"status": "running"})
    with run.lock() as acquired:
        assert acquired and run.state() == "running"
    assert run.state() == "stale" and run.status()["status"] == "running"
