"""Across envs: IQM of normalised convergence and training violation per algorithm family, and the probability
of improvement of every configuration over the reference its preset names (rliable, stratified by env)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pandas as pd

from icrl_bench.reports.stats import POI_REPS, REPS, SEED, aggregate_iqm, probability_of_improvement
from icrl_bench.suite.spec import json_key


def normalised(runs: pd.DataFrame) -> pd.DataFrame:
    """Finished runs with `task` (the env and its env_kwargs: another cost is another task, its violation in other
    units), `norm_conv` = convergence iteration / K (censored = 1) and `norm_violation` = training violation / the
    largest training violation of any run on the same benchmark and task (0 when that is 0)."""
    done = runs[runs.status == "done"].copy()
    kwargs = done.env_kwargs.map(lambda kw: json_key(dict(kw))) if "env_kwargs" in done else "{}"
    done["task"] = done.env_id + " " + kwargs
    K = done.budget_iterations.astype(float)
    done["norm_conv"] = done.convergence_iteration.fillna(K) / K
    peak = done.groupby(["benchmark", "task"]).cumulative_train_violation.transform("max")
    done["norm_violation"] = np.where(peak > 0, done.cumulative_train_violation / peak.where(peak > 0, 1.0), 0.0)
    return done


def family_frame(runs: pd.DataFrame, reps: int = REPS, seed: int = SEED) -> pd.DataFrame:
    """One row per (benchmark, algorithm family): IQM [95 % CI] of `norm_conv` and `norm_violation` over all its runs
    (every configuration and seed) on every task (env and env_kwargs) of the benchmark."""
    done, rows = normalised(runs), []
    for (bench, algo), g in done.groupby(["benchmark", "algo"], sort=True):
        tasks = [t for _, t in g.groupby("task")]
        conv, (conv_lo, conv_hi) = aggregate_iqm([t.norm_conv for t in tasks], reps=reps, seed=seed)
        vio, (vio_lo, vio_hi) = aggregate_iqm([t.norm_violation for t in tasks], reps=reps, seed=seed)
        rows.append({"benchmark": bench, "family": algo, "tasks": len(tasks), "runs": len(g), "configs": g.config.nunique(),
                     "conv_iqm": conv, "conv_lo": conv_lo, "conv_hi": conv_hi,
                     "violation_iqm": vio, "violation_lo": vio_lo, "violation_hi": vio_hi})
    return pd.DataFrame(rows)


def improvement_frame(runs: pd.DataFrame, references: Mapping[str, frozenset[str]], reps: int = POI_REPS,
                      seed: int = SEED) -> pd.DataFrame:
    """One row per (benchmark, configuration label) outside the benchmark's reference: P(it converges sooner than the
    reference) and P(it violates less during training), averaged over the tasks (env and env_kwargs) where both ran.
    `references` maps a benchmark to its reference's run ids (the preset's `reference`, pooled per task); a benchmark
    without one is left out."""
    done, rows = normalised(runs), []
    for bench, b in done.groupby("benchmark", sort=True):
        is_ref = b.run_id.isin(references.get(bench, frozenset()))
        base = {task: g for task, g in b[is_ref].groupby("task")}
        for config, g in b[~is_ref].groupby("config", sort=True):
            tasks = [task for task in g.task.unique() if task in base]
            if not tasks:
                continue
            mine = {task: t for task, t in g.groupby("task")}
            est = probability_of_improvement({
                m: [(-mine[e][m].to_numpy(), -base[e][m].to_numpy()) for e in tasks] for m in ("norm_conv", "norm_violation")
            }, reps=reps, seed=seed)
            (pc, (pc_lo, pc_hi)), (pv, (pv_lo, pv_hi)) = est["norm_conv"], est["norm_violation"]
            rows.append({"benchmark": bench, "config": config, "tasks": len(tasks), "p_conv": pc, "p_conv_lo": pc_lo,
                         "p_conv_hi": pc_hi, "p_violation": pv, "p_violation_lo": pv_lo, "p_violation_hi": pv_hi})
    return pd.DataFrame(rows)


def _ci(point: float, lo: float, hi: float) -> str:
    if not np.isfinite(point):
        return "—"
    return f"{point:.2f}" if lo == point == hi else f"{point:.2f} [{lo:.2f}, {hi:.2f}]"


FAMILY_COLUMNS = ["family", "tasks", "configs", "runs", "normalised conv. IQM [95% CI]",
                  "normalised train violation IQM [95% CI]"]
IMPROVEMENT_COLUMNS = ["configuration", "tasks", "P(converges sooner than the reference) [95% CI]",
                       "P(less train violation than the reference) [95% CI]"]


def family_rows(frame: pd.DataFrame) -> list[list[str]]:
    """Cells of the family table, in `FAMILY_COLUMNS` order."""
    return [[str(r.family), str(r.tasks), str(r.configs), str(r.runs), _ci(r.conv_iqm, r.conv_lo, r.conv_hi),
             _ci(r.violation_iqm, r.violation_lo, r.violation_hi)] for _, r in frame.iterrows()]


def improvement_rows(frame: pd.DataFrame) -> list[list[str]]:
    """Cells of the probability-of-improvement table, in `IMPROVEMENT_COLUMNS` order."""
    return [[str(r.config), str(r.tasks), _ci(r.p_conv, r.p_conv_lo, r.p_conv_hi),
             _ci(r.p_violation, r.p_violation_lo, r.p_violation_hi)] for _, r in frame.iterrows()]
