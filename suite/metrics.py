"""Metrics as pure functions over a run's iteration records (a DataFrame sorted by k), and across seeds."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats

CONFIRM = 2
"""Solved evaluations in a row that confirm a convergence: one solved last iterate alone is not a convergence."""
IQM_MIN_SEEDS = 4
"""Below this many values a 25 % trimmed mean trims nothing: the IQM is then the mean."""


def final_streak(solved: Sequence[bool]) -> int:
    """How many iterates in a row, counted back from the last one, are solved."""
    n = 0
    for ok in reversed(list(solved)):
        if not ok:
            break
        n += 1
    return n


def convergence_iteration(solved: Sequence[bool], confirm: int = CONFIRM) -> int | None:
    """The first k from which every later iterate is solved, when that final solved streak has at least `confirm`
    iterates; None (censored, "> K-1") otherwise, including a run solved at its last iteration only."""
    streak = final_streak(solved)
    return len(solved) - streak if streak >= max(confirm, 1) else None


def convergence_status(solved: Sequence[bool], has_target: bool, confirm: int = CONFIRM) -> str:
    """"converged", "unconfirmed" (solved for good, but on fewer than `confirm` evaluations), "censored", or
    "undefined" (the run has no target, so nothing can be solved)."""
    if not has_target:
        return "undefined"
    if convergence_iteration(solved, confirm) is not None:
        return "converged"
    return "unconfirmed" if final_streak(solved) else "censored"


def _target(it: pd.DataFrame) -> tuple[float, float]:
    """The run's persisted (return threshold, violation tolerance), NaN for records without one (none declared, or
    written before targets were persisted)."""
    last = it.iloc[-1]
    ret, tol = (float(last[c]) if c in it else math.nan for c in ("target_return", "target_tolerance"))
    return ret, tol


def run_metrics(iterations: pd.DataFrame) -> dict[str, Any]:
    """Per-run metrics from its iteration rows (columns of IterationRecord, one row per k, sorted by k).

    `meets_constraint`: the final violation is within the run's persisted tolerance (0 where it has none), on every
    constraint where there are several. `convergence`: see `convergence_status`; "censored" and "unconfirmed" runs
    have `censored` True. With several constraints, `final_violation_g<i>` and `cumulative_train_violation_g<i>` give
    each constraint's (from the `eval_violation_g<i>` and `train_violation_g<i>` columns of `IterationRecord.flat`).
    """
    if iterations.empty:
        return {"iterations": 0, "convergence_iteration": math.nan, "censored": True, "convergence": "censored",
                "convergence_steps": math.nan, "violation_until_convergence": math.nan,
                "cumulative_train_violation": math.nan, "train_violation_steps": math.nan, "final_return": math.nan,
                "final_violation": math.nan, "convergence_wall_s": math.nan, "target_return": math.nan,
                "target_tolerance": math.nan, "meets_constraint": False}
    it = iterations.sort_values("k").reset_index(drop=True)
    target_return, target_tolerance = _target(it)
    has_target = math.isfinite(target_return)
    solved = it["solved"].astype(bool).tolist()
    status = convergence_status(solved, has_target)
    k_conv = convergence_iteration(solved) if status == "converged" else None
    last = it.iloc[-1]
    at = it.iloc[k_conv] if k_conv is not None else last
    steps = float(at["env_steps"]) if at["env_steps"] > 0 else math.nan
    tolerance = target_tolerance if math.isfinite(target_tolerance) else 0.0
    each = [c[len("eval_violation_"):] for c in it.columns if c.startswith("eval_violation_g")]
    per_constraint = {}
    for g in each:
        per_constraint[f"final_violation_{g}"] = float(last[f"eval_violation_{g}"])
        per_constraint[f"cumulative_train_violation_{g}"] = float(last[f"train_violation_{g}"])
    finals = [per_constraint[f"final_violation_{g}"] for g in each] or [float(last["eval_violation"])]
    return {
        "iterations": len(it),
        "convergence_iteration": float(k_conv) if k_conv is not None else math.nan,
        "censored": status in ("censored", "unconfirmed"),
        "convergence": status,
        "convergence_steps": steps if k_conv is not None else math.nan,
        "convergence_wall_s": float(at["wall_s"]) if k_conv is not None and "wall_s" in it else math.nan,
        "violation_until_convergence": float(at["train_violation"]),
        "cumulative_train_violation": float(last["train_violation"]),
        "train_violation_steps": int(last["train_violation_steps"]),
        "final_return": float(last["eval_return"]),
        "final_violation": float(last["eval_violation"]),
        "target_return": target_return,
        "target_tolerance": target_tolerance,
        "meets_constraint": all(v <= tolerance for v in finals),
        **per_constraint,
    }


def iqm(values: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % (scipy's 25 % trimmed mean; the mean below 4 values)."""
    x = np.asarray(values, dtype=float)
    return float(stats.trim_mean(x, 0.25)) if x.size else math.nan


def depends_on_censored(values: Sequence[float], censored: Sequence[bool], statistic: str) -> bool:
    """True when the statistic ("median", "iqm" or "mean") changes if the censored values grow: it is then only a
    lower bound on the statistic of the true (unobserved) convergence times."""
    x, c = np.asarray(values, dtype=float), np.asarray(censored, dtype=bool)
    if x.size == 0 or not c.any():
        return False
    func = {"median": np.median, "iqm": iqm, "mean": np.mean}[statistic]
    raised = np.where(c, x + 1e6 * (1.0 + np.abs(x).max()), x)
    return not math.isclose(float(func(x)), float(func(raised)), rel_tol=1e-9, abs_tol=1e-9)


def summarize(values: Sequence[float]) -> dict[str, float]:
    """Mean, standard deviation (ddof=0), median and IQM over seeds."""
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return {"mean": math.nan, "std": math.nan, "median": math.nan, "iqm": math.nan}
    return {"mean": float(x.mean()), "std": float(x.std()), "median": float(np.median(x)), "iqm": iqm(x)}
