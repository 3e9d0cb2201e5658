"""Run one spec into the store: resuming from its checkpoint, within a timeout, stopping when asked; and the marks
a run gets from outside it (failed, interrupted) when its process died or was killed."""

from __future__ import annotations

import datetime as dt
import errno
import os
import signal
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from icrl_bench.suite.context import RunContext
from icrl_bench.suite.provenance import provenance
from icrl_bench.suite.records import IterationRecord
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import RunSpec
from icrl_bench.suite.store import ResultsStore, RunDir, StoreWriteError, write_failure


def _now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


@dataclass
class _Rows:
    """A run's records and curve rows, kept in its two logs: the attempt's first record rewrites each log once (rows from
    before its resume point kept, later ones dropped), every later record only appends, so cost is linear in K."""

    run: RunDir
    records: list[IterationRecord]
    old_curve: list[dict[str, Any]]
    new_curve: list[dict[str, Any]] = field(default_factory=list)  # this attempt's rows, written with their records
    pending: list[dict[str, Any]] = field(default_factory=list)  # the rows logged since the last record
    first_k: int | None = None
    rewritten: bool = False  # whether this attempt rewrote the logs yet (which also drops a torn tail of the last one)

    def log_curve(self, row: dict[str, Any]) -> None:
        if self.first_k is None:
            self.first_k = row.get("k", 0)
        self.pending.append(row)

    def add(self, record: IterationRecord) -> None:
        """Write `record` (and the curve rows logged before it) to the run's logs."""
        if self.rewritten and self.records[-1].k == record.k - 1:
            self.records.append(record)
            self.run.append_curve(self.pending)
            self.run.append_records([record])
        else:  # the attempt's first record, or one that repeats an iteration: rewrite both logs once
            first = record.k if self.first_k is None else self.first_k
            self.first_k = first
            self.records = [r for r in self.records if r.k < record.k] + [record]
            self.run.write_curve([r for r in self.old_curve if r.get("k", -1) < first] + self.new_curve + self.pending)
            self.run.write_records(self.records)
            self.rewritten = True
        self.new_curve += self.pending
        self.pending = []


class Terminated(KeyboardInterrupt):
    """SIGTERM (what `timeout`, SLURM and docker send): stop at once, like a second Ctrl-C; runs stay resumable."""


def raise_terminated(signum: int, frame: Any) -> None:
    """A SIGTERM handler: turn the signal into `Terminated` where the process is."""
    raise Terminated


class RunTimeout(TimeoutError):
    """A run took longer than its `--run-timeout`."""


@contextmanager
def _deadline(seconds: float | None) -> Iterator[None]:
    """Raise RunTimeout inside the run after `seconds` (SIGALRM; main thread only, else the executor enforces it)."""
    if not seconds or threading.current_thread() is not threading.main_thread():
        yield
        return

    def expire(signum: int, frame: Any) -> None:
        raise RunTimeout(f"the run exceeded its timeout of {seconds:g} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def execute(
    spec: RunSpec,
    store: ResultsStore,
    progress: Callable[[dict[str, Any]], None] | None = None,
    timeout: float | None = None,
    should_stop: Callable[[], bool] | None = None,
    learner_logs: Sequence[str] = (),
) -> str:
    """Run `spec` to completion unless it is done or locked; returns done | skipped | locked | failed | interrupted.

    `timeout` (seconds) fails the run when exceeded; `should_stop()` is asked after every outer iteration
    (once its record is written) and, when true, the run stops there as `interrupted`, to resume later.
    `learner_logs` (formats) has the inner learner log into the run's folder, `learner-logs/attempt-N`.
    """
    run = store.run(spec)
    with run.lock() as acquired:
        if not acquired:
            return "locked"
        previous = run.status()
        if previous["status"] == "done":
            return "skipped"
        return _execute_locked(spec, run, previous, progress or (lambda info: None), timeout, should_stop or (lambda: False),
                               tuple(learner_logs))


def _execute_locked(spec: RunSpec, run: RunDir, previous: dict[str, Any], progress: Callable[[dict[str, Any]], None],
                    timeout: float | None, should_stop: Callable[[], bool], learner_logs: tuple[str, ...]) -> str:
    run.write_spec(spec)
    rows = _Rows(run, records=run.records(), old_curve=run.curve())
    status: dict[str, Any] = {"status": "running", "started": _now(), "attempts": previous.get("attempts", 0) + 1,
                              "provenance": provenance(), "wall_s": previous.get("wall_s", 0.0), "pid": os.getpid()}
    run.write_status(status)
    t0 = time.perf_counter()

    try:
        with _deadline(timeout):
            algorithm = ALGORITHMS.make(spec.algo, **spec.params)
            log_dir = run.path / "learner-logs" / f"attempt-{status['attempts']}" if learner_logs else None
            ctx = RunContext(spec=spec, checkpoint_dir=run.checkpoint_dir, log_curve=rows.log_curve, progress=progress,
                             should_stop=should_stop, save_artifact=run.write_artifact, learner_logs=learner_logs,
                             log_dir=log_dir)
            iterations = algorithm.run(ctx)
            try:
                for record in iterations:
                    bad = record.non_finite()
                    if bad:
                        raise FloatingPointError(f"non-finite values {bad} in iteration {record.k}")
                    rows.add(record)
            finally:
                close = getattr(iterations, "close", None)
                if close is not None:
                    close()
        if len(rows.records) == spec.budget.iterations:
            status.update(status="done")
        elif should_stop():
            status.update(status="interrupted")
        else:
            raise RuntimeError(f"expected {spec.budget.iterations} iterations, the algorithm yielded {len(rows.records)}")
    except KeyboardInterrupt:  # a second Ctrl-C: leave the run resumable and pass the interrupt on
        status.update(status="interrupted", finished=_now(), wall_s=status["wall_s"] + time.perf_counter() - t0)
        run.write_status(status)
        raise
    except StoreWriteError:  # the store cannot take more: stop the benchmark, the run resumes from its checkpoint
        raise
    except Exception as exc:  # a failed run is recorded; the benchmark goes on
        if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):  # a checkpoint hit the full disk
            raise write_failure(run.path, exc) from exc
        status.update(status="failed", error=f"{type(exc).__name__}: {exc}", traceback=traceback.format_exc())
    status.update(finished=_now(), wall_s=status["wall_s"] + time.perf_counter() - t0)
    run.write_status(status)
    return status["status"]


def record_interrupted(spec: RunSpec, store: ResultsStore) -> None:
    """Mark a run interrupted from outside it, once its killed process has let go of its lock (it stays resumable)."""
    run = store.run(spec)
    with run.lock() as acquired:
        if acquired and run.status()["status"] == "running":
            run.write_status({**run.status(), "status": "interrupted", "finished": _now()})


def record_failure(spec: RunSpec, store: ResultsStore, error: str, trace: str) -> bool:
    """Mark a run failed from outside it (its worker died or was killed); False when another process holds it."""
    run = store.run(spec)
    with run.lock() as acquired:
        if not acquired:
            return False
        status = run.status()
        if status["status"] == "done":
            return False
        run.write_spec(spec)
        status.update(status="failed", error=error, traceback=trace, finished=_now())
        run.write_status(status)
        return True
