"""The report's provenance header: what the runs of a benchmark were computed with, read from their status.json."""

from __future__ import annotations

import datetime as dt
from collections import Counter
from collections.abc import Collection
from typing import Any

from icrl_bench.suite.provenance import provenance
from icrl_bench.suite.store import ResultsStore


def _machine(m: dict[str, Any]) -> str:
    return f"{m.get('cpu', '?')}, {m.get('cores', '?')} cores, {m.get('platform', '?')}"


def _commit(prov: dict[str, Any]) -> str:
    """The short commit and its dirty flag ("dirty?" when the run could not tell)."""
    dirty = prov.get("dirty")
    flag = " (dirty)" if dirty else "" if dirty is False else " (dirty?)"
    return f"{(prov.get('commit') or 'unknown')[:12]}{flag}"


def benchmark_provenance(store: ResultsStore, benchmark: str, shown: Collection[str] | None = None) -> dict[str, Any]:
    """Preset, seeds, budgets, commits (with dirty flags), library versions, machines, dates and compute of one benchmark.

    Every field is a set or a count over runs, so a store that mixes commits or machines says so rather than
    showing one run's values as if they were everyone's.

    :param shown: the run ids the report shows (a preset's current runs); the others are only counted, as `left_out`,
        so that the header describes the runs of the tables below it. None: every run of the benchmark
    """
    seeds: set[int] = set()
    budgets: dict[str, set[str]] = {}
    commits: Counter[str] = Counter()
    libraries: dict[str, set[str]] = {}
    machines: Counter[str] = Counter()
    pythons: set[str] = set()
    statuses: Counter[str] = Counter()
    starts, ends, wall, left_out = [], [], 0.0, 0
    for run in store.runs(benchmark):
        spec = run.spec()
        if shown is not None and spec.run_id not in shown:
            left_out += 1
            continue
        status = run.status()
        seeds.add(spec.seed)
        b = spec.budget
        budgets.setdefault(spec.env_id, set()).add(
            f"K = {b.iterations} outer iterations" + (f" × {b.steps_per_iter:,} learner steps" if b.steps_per_iter else "")
            + f", {b.eval_episodes} eval episodes")
        statuses[run.state()] += 1
        wall += float(status.get("wall_s", 0.0) or 0.0)
        starts += [status["started"]] if status.get("started") else []
        ends += [status["finished"]] if status.get("finished") else []
        prov = status.get("provenance") or {}
        if prov:
            commits[_commit(prov)] += 1
            for lib, version in (prov.get("libraries") or {}).items():
                if version:
                    libraries.setdefault(lib, set()).add(str(version))
            libraries.setdefault("icrl-bench", set()).add(str(prov.get("icrl_bench")))
            machines[_machine(prov.get("machine") or {})] += 1
            pythons.add(str(prov.get("python")))
    return {
        "benchmark": benchmark, "seeds": sorted(seeds), "runs": dict(statuses), "left_out": left_out,
        "budgets": {env: sorted(v) for env, v in budgets.items()},
        "commits": dict(commits), "libraries": {k: sorted(v) for k, v in sorted(libraries.items())},
        "machines": dict(machines), "python": sorted(pythons),
        "started": min(starts) if starts else "", "finished": max(ends) if ends else "", "compute_s": wall,
    }


def report_provenance() -> dict[str, Any]:
    """Where and when the report itself was built (its commit may differ from the runs')."""
    p = provenance()
    return {"date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"), "commit": _commit(p),
            "icrl_bench": p.get("icrl_bench")}


def provenance_lines(p: dict[str, Any]) -> list[tuple[str, str]]:
    """The header as (label, text) pairs, shared by the markdown and the HTML."""
    def counted(c: dict[str, int]) -> str:
        return "; ".join(f"{k} ({n} runs)" if len(c) > 1 else k for k, n in c.items()) or "unknown"

    seeds, left_out = p["seeds"], p.get("left_out", 0)
    one = left_out == 1
    return [
        ("preset", p["benchmark"]),
        ("runs", ", ".join(f"{n} {s}" for s, n in sorted(p["runs"].items()))),
        *([("not shown", f"{left_out} run{'' if one else 's'} of benchmark {p['benchmark']} in the store "
                         f"{'is' if one else 'are'} outside the preset's current runs (--all-runs shows "
                         f"{'it' if one else 'them'})")]
          if left_out else []),
        ("seeds", f"{len(seeds)} (seed{'s' * (len(seeds) != 1)} {', '.join(map(str, seeds))})"),  # "seeds: 0" read as none
        *[(f"budget: {env}", "; ".join(b)) for env, b in p["budgets"].items()],
        ("commit", counted(p["commits"])),
        ("machine", counted(p["machines"])),
        ("python", ", ".join(p["python"]) or "unknown"),
        ("libraries", ", ".join(f"{k} {'/'.join(v)}" for k, v in p["libraries"].items())),
        ("run dates (UTC)", f"{p['started']} to {p['finished']}"),
        ("total compute", f"{p['compute_s']:.1f} s of run wall-clock time"),
    ]
