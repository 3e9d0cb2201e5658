"""Executors: where the runs of a benchmark compute. The store, not the executor, decides what still has to run.

- `serial`: one run after another, in this process (the default; for debugging).
- `process`: `--workers` worker processes (default: the number of cores), each computing one run after another with
  one BLAS/torch/XLA thread, and each pinned to a core of its own where there are as many cores as workers. Workers
  are forked from a forkserver that has the suite, the runs' algorithms and learner libraries (torch and SB3, JAX and
  SBX) imported already, and keep what a run traced or cached for the next (a JAX learner's compiled programs), so a
  run starts in tens of milliseconds rather than the seconds those imports and traces take; a worker exits with the
  command (SIGKILL included), and one that crashes or is killed at a run's timeout is replaced.
- `ray`: each run a Ray task with its resources declared (1 CPU; 1 GPU where the learner asks for cuda).
  `ray_address` joins a running cluster, otherwise a local Ray is started and shut down. Tasks write
  into the same results store, so on a cluster the store must be on a filesystem every node mounts. A run lost with
  its node is rerun by Ray from its checkpoint (`RAY_RETRIES`), then recorded failed; a finished one is never lost.

The parallel executors start the longest runs first (`longest_first`), so that no core idles at the end while one
long run finishes alone. Every executor calls `started(spec)`, `progress(spec, info)` and `finished(spec, outcome)` from the
calling thread, stops starting runs once the stop flag is set, and enforces `run_timeout`: inside the
run (the run's own traceback is recorded) and, as a backstop, by killing a run that does not respond.
"""

from __future__ import annotations

import contextlib
import importlib
import multiprocessing as mp
import multiprocessing.connection
import os
import sys
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from icrl_bench.suite.errors import unknown
from icrl_bench.suite.execution import Terminated, execute, raise_terminated, record_failure, record_interrupted
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import EXECUTORS, RunSpec
from icrl_bench.suite.store import ResultsStore

Started = Callable[[RunSpec], None]
Progress = Callable[[RunSpec, dict[str, Any]], None]
Finished = Callable[[RunSpec, str], None]

THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS")
KILL_GRACE_S = 10.0  # a run that ignores its timeout this long after it is killed
PRELOAD = ["icrl_bench.suite.execution", "icrl_bench.suite.executors", "icrl_bench.baselines",
           "icrl_bench.baselines.policy_iteration", "icrl_bench.envs"]


class StopFlag:
    """A request to stop, as a file in the store: visible to this process, its workers and Ray tasks alike."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._set = False

    @classmethod
    def create(cls, root: Path) -> StopFlag:
        return cls(Path(root) / ".stop" / uuid.uuid4().hex)

    def set(self) -> None:
        self._set = True
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.path.touch()

    def is_set(self) -> bool:
        self._set = self._set or self.path.exists()
        return self._set

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)
        with contextlib.suppress(OSError):
            self.path.parent.rmdir()


class Executor(Protocol):
    """Runs specs into a store; `slots` is how many run at once."""

    slots: int

    def run(self, specs: Sequence[RunSpec], store: ResultsStore, started: Started, progress: Progress,
            finished: Finished, stop: StopFlag) -> None: ...


def worker_modules(specs: Sequence[RunSpec], imports: Sequence[str] = ()) -> list[str]:
    """The modules a worker must import so that every algorithm of `specs` is registered there."""
    modules = list(imports)
    for algo in sorted({s.algo for s in specs}):
        module = ALGORITHMS.get(algo).factory.__module__
        if module not in modules and module != "__main__":
            modules.append(module)
    return modules


def estimated_cost(spec: RunSpec) -> int:
    """A run's work in env steps: training (steps per iteration x iterations) and evaluation (evaluations x episodes
    x episode length); a tabular run (no steps) counts its iterations. Only the order of these numbers matters."""
    budget = spec.budget
    train = budget.iterations * budget.steps_per_iter
    evaluations = budget.iterations + (train // budget.eval_every if budget.eval_every else 0)
    horizon = spec.env_kwargs.get("max_episode_steps") or _max_episode_steps(spec.env_id)
    return train + evaluations * budget.eval_episodes * horizon if train else budget.iterations


def _max_episode_steps(env_id: str) -> int:
    import gymnasium as gym

    return int(gym.spec(env_id).max_episode_steps or 1) if env_id in gym.registry else 1


def longest_first(specs: Sequence[RunSpec]) -> list[RunSpec]:
    """`specs` by decreasing `estimated_cost`; equal costs keep their order (the sort is stable)."""
    return sorted(specs, key=estimated_cost, reverse=True)


def worker_cores(workers: int) -> deque[int]:
    """One core per worker from those this process may use, or none (no pinning) where there are fewer than workers."""
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return deque(cores[:workers]) if len(cores) >= workers > 1 else deque()


def forkserver_preload(specs: Sequence[RunSpec]) -> list[str]:
    """The modules the forkserver imports once for every worker: the suite, the runs' algorithms and learners."""
    from icrl_bench.baselines.solver import preload_modules

    preload = PRELOAD + [m for m in worker_modules(specs) if m not in PRELOAD]
    return preload + [m for m in preload_modules(sorted({s.learner for s in specs})) if m not in preload]


def worker_environment(specs: Sequence[RunSpec]) -> dict[str, str]:
    """The variables every worker starts with: one BLAS thread, and for runs whose learner computes in JAX XLA's (see
    `jax_environment`)."""
    from icrl_bench.baselines.solver import uses_jax

    env = {var: "1" for var in THREAD_VARS}
    if any(uses_jax(s.learner) for s in specs):
        from icrl_bench.baselines.learners import jax_environment

        full = dict(os.environ)
        jax_environment(full)
        env.update({k: v for k, v in full.items() if os.environ.get(k) != v})
    return env


def _prepare_worker(modules: Sequence[str], paths: Sequence[str]) -> None:
    """In a worker: one thread for BLAS and torch, the parent's import path, the algorithms' modules."""
    for var in THREAD_VARS:
        os.environ[var] = "1"
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
    sys.path.extend(p for p in paths if p not in sys.path)
    for module in modules:
        importlib.import_module(module)


@contextlib.contextmanager
def _env(values: dict[str, str]) -> Iterator[None]:
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class SerialExecutor:
    """One run after another in this process."""

    slots = 1

    def __init__(self, run_timeout: float | None = None, learner_logs: Sequence[str] = ()) -> None:
        self.run_timeout, self.learner_logs = run_timeout, tuple(learner_logs)

    def run(self, specs: Sequence[RunSpec], store: ResultsStore, started: Started, progress: Progress,
            finished: Finished, stop: StopFlag) -> None:
        for spec in specs:
            if stop.is_set():
                return
            started(spec)
            outcome = execute(spec, store, progress=lambda info, s=spec: progress(s, info), timeout=self.run_timeout,
                              should_stop=stop.is_set, learner_logs=self.learner_logs)
            finished(spec, outcome)


def _die_with_command(lifeline: Any) -> None:
    """A watchdog thread: exit at once when the command dies (its end of `lifeline` closes), SIGKILL included.

    Everything in the store is written atomically, so this leaves the run as a kill would: resumable.
    """

    def watch() -> None:
        try:
            lifeline.recv()
        except (EOFError, OSError):
            pass
        os._exit(70)

    threading.Thread(target=watch, name="icrl-lifeline", daemon=True).start()


def _worker_main(root: str, modules: list[str], paths: list[str], timeout: float | None, stop_path: str, conn: Any,
                 lifeline: Any, core: int | None = None, learner_logs: tuple[str, ...] = ()) -> None:
    """The body of one worker process: on its own core where given, compute the specs the command sends, one after
    another (None: exit), streaming each run's progress and sending its outcome.

    A worker computes many runs, so the imports, a JAX learner's tracing and an env's caches (the pendulum's certified
    evaluation starts) are paid once per worker, not once per run; a run's records do not depend on which runs its
    worker computed before (tests/test_executors.py)."""
    import signal

    if core is not None:  # before any library sizes its thread pool by the cores it may use (XLA does)
        os.sched_setaffinity(0, {core})
    _die_with_command(lifeline)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the command decides; the stop flag reaches the run
    signal.signal(signal.SIGTERM, raise_terminated)  # a scheduler signals every process: leave the run interrupted
    store, stop, prepared = ResultsStore(root), StopFlag(Path(stop_path)), False
    last = [0.0]

    def send_progress(info: dict[str, Any]) -> None:
        now = time.monotonic()
        if now - last[0] >= 0.1:
            last[0] = now
            try:
                conn.send(("progress", info))
            except OSError:  # the command is gone
                os._exit(70)

    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):  # the command is gone
            return
        if message is None:
            return
        spec = RunSpec.from_dict(message)
        try:
            if not prepared:
                _prepare_worker(modules, paths)
                prepared = True
            outcome = execute(spec, store, progress=send_progress, timeout=timeout, should_stop=stop.is_set,
                              learner_logs=learner_logs)
        except Terminated:  # execute() has recorded it interrupted; the worker ends with the command
            conn.send(("result", "interrupted"))
            return
        except Exception as exc:  # the worker itself failed (an import, say): record it like a run failure
            import traceback

            record_failure(spec, store, f"{type(exc).__name__}: {exc}", traceback.format_exc())
            outcome = "failed"
        conn.send(("result", outcome))


@dataclass
class _Worker:
    """A worker process and the run it computes now (None: idle)."""

    process: Any
    conn: Any
    lifeline: Any
    core: int | None
    spec: RunSpec | None = None
    t0: float = 0.0
    outcome: str | None = None
    killed: str | None = None


class ProcessExecutor:
    """`workers` worker processes, each computing one run at a time with one BLAS/torch thread and, where there are as
    many cores as workers, a core of its own (SBX's XLA otherwise keeps 1.6 cores busy per run, and two runs compete).
    A worker that crashes or is killed at a run's timeout is replaced by a fresh one for the next run."""

    def __init__(self, workers: int | None = None, run_timeout: float | None = None, imports: Sequence[str] = (),
                 learner_logs: Sequence[str] = ()) -> None:
        self.slots = max(1, workers or os.cpu_count() or 1)
        self.run_timeout, self.imports, self.learner_logs = run_timeout, list(imports), tuple(learner_logs)

    def _context(self, specs: Sequence[RunSpec]) -> Any:
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(forkserver_preload(specs))
        with _env(worker_environment(specs)):
            from multiprocessing import forkserver

            forkserver.ensure_running()  # the server, and so every worker, starts with one thread per library
        return ctx

    def run(self, specs: Sequence[RunSpec], store: ResultsStore, started: Started, progress: Progress,
            finished: Finished, stop: StopFlag) -> None:
        ctx = self._context(specs)
        modules, paths = worker_modules(specs, self.imports), [p for p in sys.path if p]
        queue: deque[RunSpec] = deque(longest_first(specs))
        cores = worker_cores(self.slots)
        workers: list[_Worker] = []

        def spawn() -> _Worker:
            core = cores.popleft() if cores else None
            conn, child = ctx.Pipe()
            life_r, life_w = ctx.Pipe(duplex=False)
            process = ctx.Process(target=_worker_main, name="icrl-worker", daemon=True,
                                  args=(str(store.root), modules, paths, self.run_timeout, str(stop.path), child, life_r,
                                        core, self.learner_logs))
            process.start()
            child.close()
            life_r.close()
            worker = _Worker(process, conn, life_w, core)
            workers.append(worker)
            return worker

        def retire(worker: _Worker) -> None:
            workers.remove(worker)
            if worker.core is not None:
                cores.append(worker.core)
            worker.conn.close()
            worker.lifeline.close()

        try:
            while True:
                for gone in [w for w in workers if w.spec is None and not w.process.is_alive()]:  # died while idle
                    gone.process.join(timeout=5)
                    retire(gone)
                while queue and not stop.is_set():
                    idle = next((w for w in workers if w.spec is None), None)
                    if idle is None and len(workers) >= self.slots:
                        break
                    worker = idle or spawn()
                    worker.spec, worker.t0, worker.outcome, worker.killed = queue.popleft(), time.monotonic(), None, None
                    worker.conn.send(worker.spec.to_dict())
                    started(worker.spec)
                busy = [w for w in workers if w.spec is not None]
                if not busy:
                    return
                multiprocessing.connection.wait([w.conn for w in busy] + [w.process.sentinel for w in busy], timeout=0.25)
                for worker in busy:
                    self._drain(worker, progress)
                    self._enforce_timeout(worker)
                    if worker.outcome is None and worker.process.is_alive():
                        continue
                    spec = worker.spec
                    if worker.outcome is None:  # the worker died: record why and replace it
                        worker.process.join(timeout=5)
                        self._drain(worker, progress)
                    outcome = worker.outcome or self._died(worker, store)
                    worker.spec = None
                    if not worker.process.is_alive() or worker.killed:
                        worker.process.join(timeout=5)
                        retire(worker)
                    finished(spec, outcome)
        finally:
            for worker in list(workers):
                if worker.spec is not None:  # an abort (second Ctrl-C, SIGTERM): the runs stay resumable
                    worker.process.kill()
                    worker.process.join(timeout=5)
                    record_interrupted(worker.spec, store)
                else:
                    with contextlib.suppress(OSError):  # a worker already gone needs no goodbye
                        worker.conn.send(None)
                    worker.process.join(timeout=5)
                    if worker.process.is_alive():
                        worker.process.kill()
                        worker.process.join(timeout=5)
                retire(worker)

    @staticmethod
    def _drain(worker: _Worker, progress: Progress) -> None:
        try:
            while worker.conn.poll():
                kind, payload = worker.conn.recv()
                if kind == "progress":
                    progress(worker.spec, payload)
                else:
                    worker.outcome = payload
        except (EOFError, OSError):
            pass

    def _enforce_timeout(self, worker: _Worker) -> None:
        limit = self.run_timeout
        if (limit and worker.killed is None and worker.outcome is None
                and time.monotonic() - worker.t0 > limit + KILL_GRACE_S):
            worker.killed = ("RunTimeout: the run exceeded its timeout of "
                             f"{limit:g} s and did not stop; its process was killed")
            worker.process.kill()

    @staticmethod
    def _died(worker: _Worker, store: ResultsStore) -> str:
        """A worker that ended without an outcome: record why (killed at its timeout, or crashed)."""
        spec, code = worker.spec, worker.process.exitcode
        assert spec is not None
        error = worker.killed or f"WorkerDied: the run's process ended with exit code {code} before reporting an outcome"
        trace = f"no Python traceback: the process of run {spec.run_id} (pid {worker.process.pid}) exited with {code}"
        return "failed" if record_failure(spec, store, error, trace) else "locked"


def ray_resources(spec: RunSpec) -> dict[str, float]:
    """What a run asks Ray for: one CPU, and one GPU when its learner is told to use cuda."""
    device = str(spec.learner_kwargs.get("device", "cpu"))
    return {"num_cpus": 1, "num_gpus": 1 if device.startswith("cuda") else 0}


RAY_RETRIES = 2  # Ray reruns a task lost with its worker or node (never one the run itself failed) this many times


class _Events:
    """A Ray actor on the command's node: tasks drop their `started` and progress events in, the command drains them.

    Tasks call it without waiting for the answer: a task that waits on Ray gives its CPU back meanwhile, and Ray starts
    another task in it (with `ray.util.queue`, whose `put` waits, Ray 2.61 ran 5 runs at once on a 2-CPU cluster here).
    Pinned to the command's node, it is not lost with a worker node.
    """

    def __init__(self) -> None:
        self.items: list[tuple[str, str, Any]] = []

    def put(self, item: tuple[str, str, Any]) -> None:
        self.items.append(item)

    def drain(self) -> list[tuple[str, str, Any]]:
        items, self.items = self.items, []
        return items


def _ray_task(spec_dict: dict[str, Any], root: str, modules: list[str], paths: list[str], timeout: float | None,
              stop_path: str, events: Any, learner_logs: tuple[str, ...] = ()) -> str:
    """The body of one Ray task (see `_worker_main`): a rerun after a lost node resumes from the run's checkpoint."""
    _prepare_worker(modules, paths)
    stop = StopFlag(Path(stop_path))
    spec = RunSpec.from_dict(spec_dict)
    if stop.is_set():
        return "not-started"
    events.put.remote(("started", spec.run_id, None))
    last = [0.0]

    def send_progress(info: dict[str, Any]) -> None:
        now = time.monotonic()
        if now - last[0] >= 0.25:
            last[0] = now
            events.put.remote(("progress", spec.run_id, info))

    store, deadline = ResultsStore(root), time.monotonic() + KILL_GRACE_S
    outcome = execute(spec, store, progress=send_progress, timeout=timeout, should_stop=stop.is_set, learner_logs=learner_logs)
    while outcome == "locked" and time.monotonic() < deadline:  # a rerun: the lost attempt's process may still be exiting
        time.sleep(0.5)
        outcome = execute(spec, store, progress=send_progress, timeout=timeout, should_stop=stop.is_set,
                          learner_logs=learner_logs)
    return outcome


def _say(message: str) -> None:
    """A line on stderr that leaves the progress bars intact."""
    from tqdm import tqdm

    tqdm.write(message, file=sys.stderr)


class RayExecutor:
    """Each run a Ray task; joins `address` or starts (and shuts down) a local Ray with `workers` CPUs.

    A run whose worker or node dies is rerun by Ray (`RAY_RETRIES` times, from its checkpoint); one that still has no
    result is recorded failed with the reason, the others go on, and the same command later resumes it.
    """

    def __init__(self, address: str | None = None, workers: int | None = None, run_timeout: float | None = None,
                 imports: Sequence[str] = (), learner_logs: Sequence[str] = ()) -> None:
        self.address, self.workers = address, workers
        self.slots = max(1, workers or os.cpu_count() or 1)
        self.run_timeout, self.imports, self.learner_logs = run_timeout, list(imports), tuple(learner_logs)

    def run(self, specs: Sequence[RunSpec], store: ResultsStore, started: Started, progress: Progress,
            finished: Finished, stop: StopFlag) -> None:
        import ray

        env_vars = worker_environment(specs)
        env_vars.pop("JAX_COMPILATION_CACHE_DIR", None)  # each node keeps its own cache (under its own home)
        runtime_env = {"env_vars": env_vars}
        own = not ray.is_initialized()
        if own:
            if self.address:
                ray.init(address=self.address, runtime_env=runtime_env, log_to_driver=False)
            else:
                ray.init(num_cpus=self.slots, include_dashboard=False, runtime_env=runtime_env, log_to_driver=False)
        try:
            self.slots = int(ray.cluster_resources().get("CPU", self.slots))
            self._run(ray, specs, store, started, progress, finished, stop)
        finally:
            if own:
                ray.shutdown()

    def _run(self, ray: Any, specs: Sequence[RunSpec], store: ResultsStore, started: Started, progress: Progress,
             finished: Finished, stop: StopFlag) -> None:
        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        here = NodeAffinitySchedulingStrategy(ray.get_runtime_context().get_node_id(), soft=False)
        events = ray.remote(_Events).options(num_cpus=0, scheduling_strategy=here).remote()  # dies only with the command
        task = ray.remote(max_retries=RAY_RETRIES, retry_exceptions=False)(_ray_task)
        modules, paths = worker_modules(specs, self.imports), [p for p in sys.path if p]
        refs = {task.options(**ray_resources(spec)).remote(spec.to_dict(), str(store.root), modules, paths,
                                                           self.run_timeout, str(stop.path), events,
                                                           self.learner_logs): spec
                for spec in longest_first(specs)}
        by_id = {spec.run_id: spec for spec in specs}
        t0: dict[str, float] = {}
        try:
            while refs:
                ready, _ = ray.wait(list(refs), num_returns=len(refs), timeout=0.25, fetch_local=False)
                for kind, run_id, payload in self._drain(ray, events):
                    if kind == "started":
                        if run_id in t0:
                            _say(f"ray: run {run_id} lost its worker or node; Ray reran it, resuming from its checkpoint")
                        else:
                            started(by_id[run_id])
                        t0[run_id] = time.monotonic()
                    elif run_id in t0:
                        progress(by_id[run_id], payload)
                for ref in ready:
                    spec = refs.pop(ref)
                    finished(spec, self._outcome(ray, ref, spec, store, t0))
                self._enforce_timeouts(ray, refs, t0)
        finally:
            for ref in refs:  # an abort: cancel what is left; the runs stay resumable
                ray.cancel(ref, force=True)

    @staticmethod
    def _drain(ray: Any, events: Any) -> list[tuple[str, str, Any]]:
        """The events the tasks sent since the last call; none when the actor does not answer (progress, not runs, is lost)."""
        try:
            return ray.get(events.drain.remote(), timeout=30)
        except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError) as exc:
            _say(f"ray: no progress events this time ({type(exc).__name__}); the runs go on")
            return []

    def _enforce_timeouts(self, ray: Any, refs: dict[Any, RunSpec], t0: dict[str, float]) -> None:
        limit = self.run_timeout
        if not limit:
            return
        for ref, spec in refs.items():
            if spec.run_id in t0 and time.monotonic() - t0[spec.run_id] > limit + KILL_GRACE_S:
                t0[spec.run_id] = float("inf")
                ray.cancel(ref, force=True)

    def _outcome(self, ray: Any, ref: Any, spec: RunSpec, store: ResultsStore, t0: dict[str, float]) -> str:
        """The task's outcome; for one Ray lost, what the store holds: done if the run finished, else recorded failed."""
        try:
            return ray.get(ref)
        except Exception as exc:  # cancelled at its timeout, or its worker or node died RAY_RETRIES + 1 times
            import traceback

            if store.run(spec).status()["status"] == "done":  # it finished; only its answer was lost with the node
                return "done"
            if t0.get(spec.run_id) == float("inf"):
                error = f"RunTimeout: the run exceeded its timeout of {self.run_timeout:g} s and was cancelled"
            elif isinstance(exc, ray.exceptions.RayTaskError):  # the task failed outside the run (an import, say)
                error = f"{type(exc.cause).__name__}: {exc.cause}"
            else:
                error = (f"WorkerDied: the run's Ray worker or node died ({type(exc).__name__}), {RAY_RETRIES + 1} "
                         f"attempts in all; run the command again to resume it from its checkpoint")
            _say(f"ray: run {spec.run_id} failed: {error}")
            return "failed" if record_failure(spec, store, error, traceback.format_exc()) else "locked"


def make_executor(name: str, workers: int | None = None, ray_address: str | None = None, run_timeout: float | None = None,
                  imports: Sequence[str] = (), learner_logs: Sequence[str] = ()) -> Executor:
    """The executor called `name` (serial | process | ray)."""
    if name == "serial":
        return SerialExecutor(run_timeout, learner_logs)
    if name == "process":
        return ProcessExecutor(workers, run_timeout, imports, learner_logs)
    if name == "ray":
        try:
            import ray  # noqa: F401
        except ImportError as exc:
            raise ValueError("the ray executor needs Ray: pip install 'icrl-bench[ray]'") from exc
        return RayExecutor(ray_address, workers, run_timeout, imports, learner_logs)
    raise unknown("executor", name, EXECUTORS)
