"""Where a results store stands, without building a report: per benchmark the runs in each state, and each failure."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

from icrl_bench.suite.store import CorruptRun, ResultsStore

STATES = ("done", "running", "stale", "failed", "interrupted", "new")


@dataclass
class BenchmarkStatus:
    """One benchmark's run states (`RunDir.state`), its failures (label, env, seed, folder, reason) and unreadable runs."""

    states: Counter[str] = field(default_factory=Counter)
    failures: list[tuple[str, str]] = field(default_factory=list)
    unreadable: list[tuple[str, str]] = field(default_factory=list)


def store_status(store: ResultsStore) -> dict[str, BenchmarkStatus]:
    """Every benchmark of `store`, reading only each run's spec.json, status.json and lock (not its records)."""
    out: dict[str, BenchmarkStatus] = {}
    for run in store.folders():
        bench = out.setdefault(run.path.parent.name, BenchmarkStatus())
        try:
            spec, state = run.spec(), run.state()
        except CorruptRun as exc:
            bench.unreadable.append((str(run.path), str(exc)))
            continue
        bench.states[state] += 1
        if state == "failed":
            where = f"{spec.label} on {spec.env_id} seed={spec.seed} ({run.path})"
            bench.failures.append((where, str(run.status().get("error", ""))))
    return out


def render(status: dict[str, BenchmarkStatus], root: str) -> str:
    """One line per benchmark with its counts, then a line per failed or unreadable run with its reason."""
    if not status:
        return f"{root}: no runs"
    lines = []
    for name, bench in status.items():
        counts = ", ".join(f"{state} {bench.states[state]}" for state in STATES if bench.states[state])
        unreadable = f", unreadable {len(bench.unreadable)}" if bench.unreadable else ""
        lines.append(f"{name}: {sum(bench.states.values()) + len(bench.unreadable)} runs: {counts}{unreadable}")
        lines += [f"  FAILED {where}: {error}" for where, error in bench.failures]
        lines += [f"  UNREADABLE {path}: {problem}" for path, problem in bench.unreadable]
    if any(b.states["stale"] for b in status.values()):
        lines.append("stale: marked running, but no process holds the run (killed, node lost, reboot); the same run "
                     "command resumes it from its checkpoint")
    return "\n".join(lines)
