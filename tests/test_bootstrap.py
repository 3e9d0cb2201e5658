"""The vectorised bootstrap of `reports.stats` against rliable itself: the same points and intervals, to the bit."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from icrl_bench.reports import stats

rly = pytest.importorskip("rliable.library")
metrics = pytest.importorskip("rliable.metrics")


def _rliable(scores: np.ndarray | list[np.ndarray], func, reps: int, seed: int = stats.SEED) -> tuple[np.ndarray, np.ndarray]:
    """rliable's seeded estimate, as the report computed it before: the global generator seeded for the call."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            points, intervals = rly.get_interval_estimates({"x": scores}, func, reps=reps)
    finally:
        np.random.set_state(state)
    return points["x"], intervals["x"]


def _samples(rng: np.random.Generator, n: int, ties: bool) -> np.ndarray:
    """n scores, drawn from a few integers (many ties, as convergence iterations have) or continuous."""
    return rng.integers(0, 4, n).astype(float) if ties else rng.normal(size=n)


@pytest.mark.parametrize("n", [2, 3, 5, 10, 17])
@pytest.mark.parametrize("ties", [True, False])
def test_seed_statistics_equal_rliables_stratified_bootstrap(n: int, ties: bool) -> None:
    rng = np.random.default_rng(n)
    columns = {"a": _samples(rng, n, ties), "b": _samples(rng, n, not ties)}
    wanted = {"a": ["median", "iqm"], "b": ["mean"]}
    got = stats.seed_statistics(columns, wanted, reps=300)
    plan = [("a", "median", np.median), ("a", "iqm", lambda v: metrics.aggregate_iqm(v.reshape(-1, 1))),
            ("b", "mean", lambda v: metrics.aggregate_mean(v.reshape(-1, 1)))]
    matrix = np.column_stack([columns["a"], columns["b"]])
    points, intervals = _rliable(matrix, lambda m: np.array([f(m[:, "ab".index(c)]) for c, _, f in plan]), 300)
    for i, (c, s, _) in enumerate(plan):
        assert got[f"{c}_{s}"] == (points[i], (intervals[0, i], intervals[1, i]))


@pytest.mark.parametrize("sizes", [(4,), (3, 3), (2, 5, 9), (12, 7)])
def test_aggregate_iqm_equals_rliables_independent_bootstrap(sizes: tuple[int, ...]) -> None:
    rng = np.random.default_rng(sum(sizes))
    tasks = [_samples(rng, n, i % 2 == 0) for i, n in enumerate(sizes)]
    got = stats.aggregate_iqm(tasks, reps=400)
    points, intervals = _rliable(tasks, lambda *t: np.array([metrics.aggregate_iqm(np.concatenate(t).reshape(-1, 1))]),
                                 400)
    assert got == (points[0], (intervals[0, 0], intervals[1, 0]))


@pytest.mark.parametrize("sizes", [[(3, 3)], [(5, 2), (4, 4)], [(10, 10), (6, 3), (1, 2)]])
def test_probability_of_improvement_equals_rliables(sizes: list[tuple[int, int]]) -> None:
    rng = np.random.default_rng(len(sizes))
    tasks = [(_samples(rng, nx, True), _samples(rng, ny, True)) for nx, ny in sizes]
    pairs = {"m": tasks, "other": [(-x, -y) for x, y in tasks[:1]]}
    got = stats.probability_of_improvement(pairs, reps=200)
    plan = [m for m, t in pairs.items() for _ in t]

    def func(*xy: np.ndarray) -> np.ndarray:
        p = [metrics.probability_of_improvement(xy[2 * i].reshape(-1, 1), xy[2 * i + 1].reshape(-1, 1))
             for i in range(len(plan))]
        return np.array([np.mean([v for v, m in zip(p, plan, strict=True) if m == name]) for name in pairs])

    points, intervals = _rliable([a for t in pairs.values() for pair in t for a in pair], func, 200)
    for i, name in enumerate(pairs):
        assert got[name] == (points[i], (intervals[0, i], intervals[1, i]))
