"""The single-constraint results stay what they were: the records of the `tabular` preset's first 3 seeds (the 45 runs
of the algorithms pinned, wall time aside) equal those in tests/data/tabular_records_v2.json, and no record of a
one-constraint env carries a per-constraint field.

The pin was written by commit a55a069 (whose records hashed to the digests of v1, the code from before constraints
became vectors, on the Intel machine that ran its CI) on an AMD EPYC machine, floats at 12 significant digits. Exact
digests proved machine-dependent (the same code gives other last bits on another CPU), so floats are compared to a
relative 1e-9 and everything else exactly: a change of method moves them far more. The pin's rows are of the schema
before diagnostics (lam, rho and projected_steps as fields); both sides are read as records, so the pin also checks
that those rows load as today's records with the same values."""

import json
import math
from pathlib import Path

import pytest

from icrl_bench.suite.cli import main
from icrl_bench.suite.records import PER_CONSTRAINT, IterationRecord

PINNED = json.loads((Path(__file__).parent / "data" / "tabular_records_v2.json").read_text())


@pytest.fixture(scope="module")
def tabular_store(tmp_path_factory) -> Path:
    results = tmp_path_factory.mktemp("pin") / "results"
    pinned = [arg for algo in sorted({run["algo"] for run in PINNED.values()}) for arg in ("--algo", algo)]
    assert main(["run", "tabular", "--results", str(results), "--quiet", "--executor", "serial", "--seeds", "3", *pinned]) == 0
    return results / "tabular"


def _same(value: object, pinned: object) -> bool:
    """Equal, floats to a relative 1e-9 (an undefined number, NaN, equals only another)."""
    if isinstance(pinned, float) and isinstance(value, float):
        return math.isclose(value, pinned, rel_tol=1e-9, abs_tol=1e-12) or math.isnan(value) and math.isnan(pinned)
    return value == pinned


def test_every_tabular_run_keeps_its_id_and_its_records(tabular_store):
    runs = sorted(p.name for p in tabular_store.iterdir() if p.is_dir())
    assert runs == sorted(PINNED)
    changed = []
    for run_id in runs:
        rows = [json.loads(line) for line in (tabular_store / run_id / "iterations.jsonl").read_text().splitlines()]
        assert not any(name in row for row in rows for name in PER_CONSTRAINT)
        fields, pinned = PINNED[run_id]["fields"], PINNED[run_id]["rows"]
        got = [IterationRecord.from_dict(row).flat() for row in rows]
        want = [IterationRecord.from_dict({"wall_s": 0.0, **dict(zip(fields, row, strict=True))}).flat() for row in pinned]
        same = len(got) == len(want) and all(
            set(g) == set(w) and all(_same(g[f], w[f]) for f in w if f != "wall_s") for g, w in zip(got, want, strict=True))
        if not same:
            changed.append(run_id)
    assert not changed, f"records changed for {len(changed)} runs, e.g. {changed[:3]}"
