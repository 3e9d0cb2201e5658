"""The single-constraint results are what they were before constraints became vectors: the records of the `tabular`
preset's first 3 seeds (45 runs of its 150, wall time aside) hash to the digests the code before the change wrote to
tests/data/tabular_records_v1.json (all 150 runs), and no record of a one-constraint env carries a per-constraint
field."""

import hashlib
import json
from pathlib import Path

import pytest

from icrl_bench.suite.cli import main
from icrl_bench.suite.records import PER_CONSTRAINT

PINNED = json.loads((Path(__file__).parent / "data" / "tabular_records_v1.json").read_text())


@pytest.fixture(scope="module")
def tabular_store(tmp_path_factory) -> Path:
    results = tmp_path_factory.mktemp("pin") / "results"
    assert main(["run", "tabular", "--results", str(results), "--quiet", "--executor", "serial", "--seeds", "3"]) == 0
    return results / "tabular"


def test_every_tabular_run_keeps_its_id_and_its_records(tabular_store):
    runs = sorted(p.name for p in tabular_store.iterdir() if p.is_dir())
    assert len(runs) == 45 and set(runs) <= set(PINNED)
    changed = []
    for run_id in runs:
        rows = [json.loads(line) for line in (tabular_store / run_id / "iterations.jsonl").read_text().splitlines()]
        assert not any(name in row for row in rows for name in PER_CONSTRAINT)
        for row in rows:
            row.pop("wall_s")
        if hashlib.sha256(json.dumps(rows, sort_keys=True).encode()).hexdigest() != PINNED[run_id]["records_sha256"]:
            changed.append(run_id)
    assert not changed, f"records changed for {len(changed)} runs, e.g. {changed[:3]}"
