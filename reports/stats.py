"""Seeded 95 % stratified-bootstrap intervals over seeds and envs: rliable's, computed on every resample at once.

rliable 1.2.0's `get_interval_estimates` (arch's percentile `conf_int`) calls the statistic once per resample in a
Python loop and draws each resample's indices with `np.random.choice` from NumPy's *global* generator. Here the same
indices come from a private `RandomState(seed)` (the stream the global generator gives after `np.random.seed(seed)`),
all resamples in one array, and each statistic is evaluated on the whole (resamples x runs) array; the percentiles are
arch's. Point estimates and intervals equal rliable's seeded ones to the bit (tests/test_bootstrap.py compares them),
in milliseconds instead of seconds, without importing rliable (arch and statsmodels: seconds) and without touching the
global generator.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence

import numpy as np

SEED = 0
REPS = 1000
POI_REPS = 500  # rliable's probability of improvement runs a Mann-Whitney U test per resample
Interval = tuple[float, float]
_ALPHA = (1.0 - 0.95) / 2
PERCENTILES = [100 * _ALPHA, 100 * (1.0 - _ALPHA)]
"""arch's two-sided percentile interval for rliable's default size 0.95, computed as arch computes it."""


def _constant(arrays: Sequence[np.ndarray]) -> bool:
    """True when every array holds one repeated value: every resample then equals the data, so the interval is the point."""
    return all(a.size == 0 or np.all(a == a.flat[0]) for a in arrays)


def _median(x: np.ndarray) -> np.ndarray:
    # Not rliable's `aggregate_median`: that is the median over tasks of per-task means, a mean for one task.
    return np.median(x, axis=-1)


def _iqm(x: np.ndarray) -> np.ndarray:
    """The 25 % trimmed mean over the last axis: rliable's `aggregate_iqm` (scipy's `trim_mean`, same partition)."""
    n = x.shape[-1]
    low = int(0.25 * n)
    return np.partition(x, (low, n - low - 1), axis=-1)[..., low:n - low].mean(axis=-1)


def _mean(x: np.ndarray) -> np.ndarray:
    return np.mean(x, axis=-1)


STATISTICS: dict[str, Callable[[np.ndarray], np.ndarray]] = {"median": _median, "iqm": _iqm, "mean": _mean}
"""Each statistic over the last axis (runs), so that one call evaluates it on every resample."""


def _percentiles(values: np.ndarray) -> np.ndarray:
    """(2, k) lower and upper ends of each column of (reps, k) bootstrap values, as arch's percentile method."""
    return np.percentile(values, PERCENTILES, axis=0)


def _independent(arrays: Sequence[np.ndarray], reps: int, seed: int) -> list[np.ndarray]:
    """Each 1-d array resampled `reps` times, (reps, n) each, with rliable's `StratifiedIndependentBootstrap` indices:
    per resample, the arrays in order, each drawn `choice(len(a), len(a))`. Arrays of one length share one draw (the
    same stream); others take one draw per resample and array (cheap: only the statistics are costly)."""
    rng = np.random.RandomState(seed)
    sizes = [len(a) for a in arrays]
    if len(set(sizes)) == 1:
        idx = rng.randint(0, sizes[0], size=(reps, len(arrays), sizes[0]))
        return [a[idx[:, i]] for i, a in enumerate(arrays)]
    draws = [[rng.randint(0, n, size=n) for n in sizes] for _ in range(reps)]
    return [a[np.array([d[i] for d in draws])] for i, a in enumerate(arrays)]


def seed_statistics(columns: Mapping[str, Sequence[float]], stats: Mapping[str, Sequence[str]],
                    reps: int = REPS, seed: int = SEED) -> dict[str, tuple[float, Interval]]:
    """Point estimate and 95 % bootstrap interval of each requested statistic of each column, over seeds.

    :param columns: name -> per-seed values (all the same length `num_seeds`); a column with a NaN is skipped
    :param stats: name -> statistics to compute on it ("median", "iqm", "mean")
    :return: "<column>_<stat>" -> (point, (low, high)); NaN where the column is empty or skipped

    The columns are stacked into one (num_seeds x num_columns) matrix and resampled as rliable's `StratifiedBootstrap`
    does (each column's seeds independently, the indices of a resample drawn as one (num_seeds x num_columns) array),
    which is what the marginal interval of each column's statistic needs.
    """
    nan = (math.nan, (math.nan, math.nan))
    out = {f"{c}_{s}": nan for c in columns for s in stats.get(c, ())}
    usable = [c for c, v in columns.items() if len(v) and np.isfinite(np.asarray(v, dtype=float)).all() and stats.get(c)]
    if not usable:
        return out
    matrix = np.column_stack([np.asarray(columns[c], dtype=float) for c in usable])
    plan = [(j, c, s) for j, c in enumerate(usable) for s in stats[c]]

    def func(scores: np.ndarray) -> np.ndarray:
        """(..., num_seeds, num_columns) -> (..., len(plan)): every planned statistic of every column."""
        return np.stack([STATISTICS[s](scores[..., j]) for j, _, s in plan], axis=-1)

    points = func(matrix[None])[0]
    if matrix.shape[0] == 1 or _constant(list(matrix.T)):  # one seed or no spread: nothing to resample
        return {**out, **{f"{c}_{s}": (float(p), (float(p), float(p))) for (_, c, s), p in zip(plan, points, strict=True)}}
    n, k = matrix.shape
    idx = np.random.RandomState(seed).randint(0, n, size=(reps, n, k))
    intervals = _percentiles(func(matrix[idx, np.arange(k)]))
    return {**out, **{f"{c}_{s}": (float(points[i]), (float(intervals[0, i]), float(intervals[1, i])))
                      for i, (_, c, s) in enumerate(plan)}}


def aggregate_iqm(per_task: Sequence[Sequence[float]], reps: int = REPS, seed: int = SEED) -> tuple[float, Interval]:
    """IQM over every run of every task, with a bootstrap interval stratified by task.

    :param per_task: one array of run scores per task (the tasks may hold different numbers of runs)

    Each task's runs are resampled independently (rliable's `StratifiedIndependentBootstrap`, which
    `get_interval_estimates` uses for a list of arrays); the IQM is taken over all runs pooled, as rliable's
    `aggregate_iqm` does on a (num_runs x num_tasks) matrix.
    """
    arrays = [np.asarray(t, dtype=float) for t in per_task if len(t)]
    if not arrays:
        return math.nan, (math.nan, math.nan)
    point = float(_iqm(np.concatenate(arrays)))
    if _constant(arrays):
        return point, (point, point)
    values = _iqm(np.concatenate(_independent(arrays, reps, seed), axis=1))
    lo, hi = _percentiles(values[:, None])[:, 0]
    return point, (float(lo), float(hi))


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) of each resample, (reps, n_x) against (reps, n_y): the Mann-Whitney U of X / (n_x n_y), ties half.

    rliable's `probability_of_improvement` for one task (0.5 for equal arrays, which this gives too); U is a count of
    halves, exact in floating point, so it equals scipy's rank-sum U to the bit.
    """
    greater = (x[..., :, None] > y[..., None, :]).sum(axis=(-2, -1))
    ties = (x[..., :, None] == y[..., None, :]).sum(axis=(-2, -1))
    return (greater + 0.5 * ties) / (x.shape[-1] * y.shape[-1])


def probability_of_improvement(pairs: Mapping[str, Sequence[tuple[Sequence[float], Sequence[float]]]],
                               reps: int = POI_REPS, seed: int = SEED) -> dict[str, tuple[float, Interval]]:
    """P(X > Y) averaged over tasks (rliable's `probability_of_improvement`), with stratified-bootstrap intervals.

    :param pairs: metric name -> per task, (scores of X, scores of Y) over its runs; higher is better
    :return: metric name -> (point, (low, high))

    All metrics' arrays are resampled together, each independently, in the order rliable draws them for one call
    (which the marginal interval of each metric's probability needs).
    """
    plan = [m for m, tasks in pairs.items() for x, y in tasks if len(x) and len(y)]
    arrays = [np.asarray(a, dtype=float) for tasks in pairs.values() for x, y in tasks if len(x) and len(y) for a in (x, y)]
    names = list(dict.fromkeys(plan))
    out = {m: (math.nan, (math.nan, math.nan)) for m in pairs}
    if not arrays:
        return out

    def func(xy: Sequence[np.ndarray]) -> np.ndarray:
        """(..., len(names)): each metric's probability, the mean over its tasks."""
        per_task = [_improvement(xy[2 * i], xy[2 * i + 1]) for i in range(len(plan))]
        return np.stack([np.mean(np.stack([p for p, m in zip(per_task, plan, strict=True) if m == name], axis=-1), axis=-1)
                         for name in names], axis=-1)

    points = func([a[None] for a in arrays])[0]
    if _constant(arrays):
        return {**out, **{m: (float(p), (float(p), float(p))) for m, p in zip(names, points, strict=True)}}
    intervals = _percentiles(func(_independent(arrays, reps, seed)))
    return {**out, **{m: (float(points[i]), (float(intervals[0, i]), float(intervals[1, i])))
                      for i, m in enumerate(names)}}
