"""Run a whole benchmark with an executor: what to run, the progress display, Ctrl-C and SIGTERM, the summary."""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from icrl_bench.suite.execution import Terminated
from icrl_bench.suite.executors import StopFlag, make_executor
from icrl_bench.suite.origin import RunOrigin
from icrl_bench.suite.spec import RunSpec
from icrl_bench.suite.store import ResultsStore, StoreWriteError


@dataclass
class Summary:
    """What a benchmark invocation did."""

    done: int = 0
    skipped: int = 0
    failed: list[tuple[RunSpec, str]] = field(default_factory=list)
    locked: int = 0
    interrupted: int = 0
    not_started: int = 0
    unreadable: list[tuple[RunSpec, str]] = field(default_factory=list)
    store_error: str = ""
    aborted: str = ""
    """What stopped the benchmark at once ("SIGTERM", "Ctrl-C"), "" when nothing did."""

    @property
    def ok(self) -> bool:
        return not (self.failed or self.interrupted or self.not_started or self.unreadable or self.store_error
                    or self.aborted)

    def count(self, spec: RunSpec, outcome: str, store: ResultsStore) -> None:
        """Add one run's outcome (failures take their reason from the store)."""
        if outcome == "failed":
            self.failed.append((spec, store.run(spec).status().get("error", "")))
        elif outcome == "skipped":
            self.skipped += 1
        elif outcome == "locked":
            self.locked += 1
        elif outcome == "interrupted":
            self.interrupted += 1
        elif outcome == "not-started":
            self.not_started += 1
        else:
            self.done += 1


def _fmt(value: Any) -> str:
    """A live figure: 4 significant digits, each entry of a per-constraint tuple too."""
    if isinstance(value, tuple):
        return "(" + ", ".join(map(_fmt, value)) + ")"
    return f"{value:.4g}" if isinstance(value, float) else str(value)


class Display:
    """tqdm bars on stderr: one for the benchmark (done, running, failed, ETA), one per running run.

    Off with `quiet`; when stderr is not a terminal (CI, a log file) it prints one line per finished run instead.
    """

    def __init__(self, total: int, already_done: int, slots: int, quiet: bool = False) -> None:
        from tqdm import tqdm

        self._tqdm = tqdm
        self.enabled = not quiet and sys.stderr.isatty()
        self.log_lines = not quiet and not self.enabled
        self.total, self.count = total, 0
        self.already_done, self.failed, self.done = already_done, 0, 0
        self.slots = max(1, slots)
        self.bar = tqdm(total=total, desc="runs", unit="run", disable=not self.enabled, dynamic_ncols=True,
                        position=0, file=sys.stderr)
        self.runs: dict[str, Any] = {}
        self._positions: dict[str, int] = {}
        self._refresh()

    def _refresh(self) -> None:
        self.bar.set_postfix_str(f"done={self.done} running={len(self.runs)} failed={self.failed} "
                                 f"skipped={self.already_done}", refresh=True)

    def started(self, spec: RunSpec) -> None:
        taken = set(self._positions.values())
        position = next(i for i in range(1, len(taken) + 2) if i not in taken)
        self._positions[spec.run_id] = position
        self.runs[spec.run_id] = self._tqdm(total=spec.budget.iterations, desc=f"{spec.label[:40]} s{spec.seed}",
                                            unit="it", leave=False, position=position, disable=not self.enabled,
                                            dynamic_ncols=True, file=sys.stderr)
        self._refresh()

    def progress(self, spec: RunSpec, info: dict[str, Any]) -> None:
        bar = self.runs.get(spec.run_id)
        if bar is None:
            return
        if "k" in info:
            bar.n = int(info["k"]) + 1
        short = {"env_steps": "steps", "eval_return": "ret", "eval_violation": "viol"}  # the rest by their own names
        bar.set_postfix_str(" ".join(f"{short.get(key, key)}={_fmt(value)}" for key, value in info.items() if key != "k"),
                            refresh=False)
        bar.refresh()

    def finished(self, spec: RunSpec, outcome: str) -> None:
        bar = self.runs.pop(spec.run_id, None)
        self._positions.pop(spec.run_id, None)
        if bar is not None:
            bar.close()
        if outcome == "failed":
            self.failed += 1
        elif outcome in ("done", "skipped"):
            self.done += 1
        self.bar.update(1)
        self._refresh()
        self.count += 1
        if self.log_lines:
            print(f"[{self.count}/{self.total}] {outcome}: {spec.label} on {spec.env_id} seed={spec.seed}",
                  file=sys.stderr, flush=True)

    def write(self, message: str) -> None:
        if self.enabled:
            self.bar.write(message, file=sys.stderr)
        else:
            print(message, file=sys.stderr)

    def close(self) -> None:
        for bar in self.runs.values():
            bar.close()
        self.bar.close()


@contextmanager
def _stop_signals(stop: Any, display: Display) -> Iterator[None]:
    """First Ctrl-C: ask every run to stop after its current iteration; the second one interrupts at once, and so does
    SIGTERM (a scheduler's grace period is seconds, an iteration may be minutes): runs resume from their checkpoints."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_sigint(signum: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        display.write("stopping: the current runs stop after their current iteration (Ctrl-C again to abort now)")

    def on_sigterm(signum: int, frame: Any) -> None:
        stop.set()
        raise Terminated

    previous = signal.signal(signal.SIGINT, on_sigint), signal.signal(signal.SIGTERM, on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous[0])
        signal.signal(signal.SIGTERM, previous[1])


def run_benchmark(
    specs: Sequence[RunSpec],
    store: ResultsStore,
    quiet: bool = False,
    executor: str = "serial",
    workers: int | None = None,
    ray_address: str | None = None,
    run_timeout: float | None = None,
    imports: Sequence[str] = (),
    learner_logs: Sequence[str] = (),
    origins: Mapping[str, RunOrigin] | None = None,
) -> Summary:
    """Execute every spec that the store does not hold as done, with `executor` (serial | process | ray).

    Finished runs are skipped, partly finished ones resume from their checkpoint; a run that raises, turns
    non-finite or exceeds `run_timeout` is recorded failed and the others go on. A run whose folder is unreadable
    (truncated, edited, another schema) is left alone and listed in `Summary.unreadable`. A store that cannot be
    written raises StoreWriteError before anything runs; one that fills up stops the benchmark (`store_error`).
    `origins` (run id -> RunOrigin, from the plan) is recorded for each run to do that has none yet.
    """
    summary = Summary()
    store.check_writable()
    pending = []
    for spec in specs:
        problem = store.run(spec).problem()
        if problem:
            summary.unreadable.append((spec, problem))
        elif store.run(spec).status()["status"] == "done":
            summary.skipped += 1
        else:
            pending.append(spec)
            if origins and spec.run_id in origins:
                store.run(spec).record_origin(origins[spec.run_id])
    runner = make_executor(executor, workers=workers, ray_address=ray_address, run_timeout=run_timeout, imports=imports,
                           learner_logs=learner_logs)
    display = Display(len(pending), summary.skipped, runner.slots, quiet=quiet)
    stop = StopFlag.create(store.root)
    outcomes: dict[str, str] = {}

    def started(spec: RunSpec) -> None:
        outcomes[spec.run_id] = "interrupted"  # until it reports another outcome
        display.started(spec)

    def finished(spec: RunSpec, outcome: str) -> None:
        outcomes[spec.run_id] = outcome
        display.finished(spec, outcome)

    try:
        with _stop_signals(stop, display):
            if pending:
                runner.run(pending, store, started, display.progress, finished, stop)
    except StoreWriteError as exc:
        summary.store_error = str(exc)
    except KeyboardInterrupt as exc:  # a second Ctrl-C or SIGTERM: the executor left its runs interrupted
        summary.aborted = "SIGTERM" if isinstance(exc, Terminated) else "Ctrl-C"
    finally:
        display.close()
        stop.remove()
    for spec in pending:
        outcome = outcomes.get(spec.run_id, "not-started")
        if outcome == "interrupted" and store.run(spec).status()["status"] == "new":  # killed before it wrote anything
            outcome = "not-started"
        summary.count(spec, outcome, store)
    return summary
