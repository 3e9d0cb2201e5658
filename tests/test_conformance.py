"""Every registered algorithm runs on the grid through the real runner and writes sane records."""

import math

import pytest

from icrl_bench.suite.execution import execute
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, RunSpec
from icrl_bench.suite.store import ResultsStore


def _conforming() -> list[str]:
    """Every registered algorithm except the deliberately faulty ones that test modules register."""
    return [n for n in ALGORITHMS.names() if not ALGORITHMS.get(n).factory.__module__.rpartition(".")[2].startswith("test_")]


@pytest.mark.parametrize("name", _conforming())
def test_algorithm_on_the_grid(name, tmp_path):
    spec = RunSpec("conformance", name, ALGORITHMS.resolve(name, {}), "icrl/Grid-v0", 0, Budget(iterations=3),
                   learner="policy-iteration")
    store = ResultsStore(tmp_path)
    assert execute(spec, store) == "done", store.run(spec).status().get("traceback")
    records = store.run(spec).records()
    assert [r.k for r in records] == [0, 1, 2]
    for r in records:
        assert r.diagnostics.get("lam", 0.0) <= 0 and r.diagnostics.get("rho", 0.0) >= 0  # where a rule keeps them
        assert r.eval_violation >= 0 and r.train_violation >= 0
        assert not r.non_finite() and math.isfinite(r.optimum) and r.dual >= r.optimum - 1e-9  # weak duality
        assert r.eval_return <= r.optimum + 1e-9 or r.eval_violation > 0  # nothing feasible beats p*
    assert [r.train_violation for r in records] == sorted(r.train_violation for r in records)
