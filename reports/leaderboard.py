"""The leaderboard frame: one row per (benchmark, env, configuration = spec less seed) over seeds, and its cells."""

from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd

from icrl_bench.reports.stats import REPS, SEED, seed_statistics
from icrl_bench.suite.metrics import IQM_MIN_SEEDS, depends_on_censored, summarize
from icrl_bench.suite.spec import json_key

INTERVAL_STATS = {"conv": ("median", "iqm"), "conv_steps": ("median", "iqm"), "train_violation": ("mean",)}
LOWER_BOUND_STATS = [(c, s) for c in ("conv", "conv_steps") for s in INTERVAL_STATS[c]]


def _config_row(g: pd.DataFrame, reps: int, seed: int) -> dict:
    """Statistics of one configuration's runs; censored runs count as K, in steps as one iteration past their total
    S (S + S/K, so that no censored run ties with a converged one).

    Convergence is undefined (NaN statistics) unless every finished run has a target; a statistic that depends on
    censored runs is flagged `<name>_lower` (a lower bound)."""
    done = g[g.status == "done"]
    K = int(g.budget_iterations.max())
    status = done.convergence if "convergence" in done else pd.Series("censored", index=done.index)
    defined = bool(len(done)) and bool((status != "undefined").all())
    censored = done.censored.astype(bool).to_numpy()
    conv = done.convergence_iteration.fillna(K).to_numpy(dtype=float)
    total_steps = done["total_env_steps"] if "total_env_steps" in done else pd.Series(np.nan, index=done.index)
    steps_known = bool(len(done)) and bool((total_steps > 0).all())
    S = float(total_steps.max()) if steps_known else math.nan
    censored_steps = total_steps * (K + 1) / K
    conv_steps = done.convergence_steps.where(~done.censored.astype(bool), censored_steps).to_numpy(dtype=float)
    values = {"conv": conv if defined else [], "conv_steps": conv_steps if defined and steps_known else []}
    est = seed_statistics({**values, "train_violation": done.cumulative_train_violation.to_numpy(dtype=float)},
                          INTERVAL_STATS, reps=reps, seed=seed)
    r, fv, tv = summarize(done.final_return), summarize(done.final_violation), summarize(done.cumulative_train_violation)
    meets = done.meets_constraint.astype(bool) if "meets_constraint" in done else pd.Series(False, index=done.index)
    row = {
        "benchmark": g.benchmark.iloc[0], "env_id": g.env_id.iloc[0], "config": g.config.iloc[0], "algo": g.algo.iloc[0],
        "config_id": g.config_id.iloc[0] if "config_id" in g else g.config.iloc[0],
        "learner": g.learner.iloc[0] if "learner" in g else "",
        "env_variant": json_key(dict(g.env_kwargs.iloc[0])) if "env_kwargs" in g else "{}",
        "seeds": len(done), "failed": int((g.status == "failed").sum()),
        "unfinished": int((~g.status.isin(["done", "failed"])).sum()), "all_failed": done.empty, "K": K, "S": S,
        "convergence_defined": defined, "censored": int(censored.sum()) if defined else 0,
        "unconfirmed": int((status == "unconfirmed").sum()) if defined else 0,
        "train_violation_std": tv["std"],
        "final_return_mean": r["mean"], "final_return_std": r["std"],
        "final_violation_mean": fv["mean"], "final_violation_std": fv["std"],
        "feasible": bool(len(done)) and bool(meets.all()),
        "wall_s": float(done.wall_s.sum()),
        "conv_wall_median": _median_time_to_convergence(done) if defined else math.nan,
        "run_wall_max": float(done.wall_s.max()) if len(done) else math.nan,
    }
    for column in per_constraint_metrics(done):  # each constraint's final and training violation (m > 1)
        stats = summarize(done[column].dropna())
        row[f"{column}_mean"], row[f"{column}_std"] = stats["mean"], stats["std"]
    for name, (point, (lo, hi)) in est.items():
        row[name], row[f"{name}_lo"], row[f"{name}_hi"] = point, lo, hi
    for column, stat in LOWER_BOUND_STATS:
        row[f"{column}_{stat}_lower"] = len(values[column]) > 0 and depends_on_censored(values[column], censored, stat)
    return row


def per_constraint_metrics(frame: pd.DataFrame) -> list[str]:
    """The runs frame's per-constraint metric columns (`final_violation_g1`, `cumulative_train_violation_g1`, ...)."""
    return sorted(c for c in frame.columns if re.fullmatch(r"(final_violation|cumulative_train_violation)_g\d+", c))


def constraint_names(board: pd.DataFrame) -> list[str]:
    """g1, g2, ... for the constraints some configuration of `board` reports apart (none for one constraint)."""
    names = {m.group(1) for c in board.columns if (m := re.fullmatch(r"final_violation_(g\d+)_mean", c))}
    return sorted(names, key=lambda g: int(g[1:]))


def _median_time_to_convergence(done: pd.DataFrame) -> float:
    """Median over seeds of the run's wall-clock time at its convergence iteration; a censored run counts as inf."""
    if done.empty or "convergence_wall_s" not in done:
        return math.nan
    times = done.convergence_wall_s.where(~done.censored.astype(bool), np.inf).to_numpy(dtype=float)
    return float(np.median(times))


def format_seconds(value: float, longest: float) -> str:
    """Seconds, or "> the longest run's wall time" when the median lands on censored runs."""
    if math.isnan(value):
        return "—"
    return f"> {longest:.0f}" if math.isinf(value) else f"{value:.1f}"


def leaderboard(runs: pd.DataFrame, reps: int = REPS, seed: int = SEED) -> pd.DataFrame:
    """Aggregate `suite.tables.runs_frame` over seeds, one row per configuration, and rank within each (benchmark, env).

    :param runs: the runs frame; an optional `total_env_steps` column (each run's last env_steps) lets censored
        runs count in convergence steps
    :param reps: bootstrap resamples for each interval; `seed` seeds them

    Rank, within each env and env_kwargs (another cost, say, is another problem, its violation in other units):
    configurations with a finished run before those whose runs all failed; then those whose final policies
    meet the constraint (within each run's persisted tolerance) in every seed; then by median and IQM convergence
    iteration (censored runs count as K); then, among those that do not meet it, by mean final violation (the
    unconstrained learner's return must not rank it first); then by mean final return, then by training violation.
    """
    keys = ["benchmark", "env_id", "config_id" if "config_id" in runs else "config", "config"]
    rows = [_config_row(g, reps, seed) for _, g in runs.groupby(keys, sort=False)]
    board = pd.DataFrame(rows)
    if board.empty:
        return board
    infeasible_violation = board.final_violation_mean.where(~board.feasible.astype(bool), 0.0)
    board = board.assign(_infeasible_violation=infeasible_violation).sort_values(
        ["benchmark", "env_id", "env_variant", "all_failed", "feasible", "conv_median", "conv_iqm", "_infeasible_violation",
         "final_return_mean", "train_violation_mean", "config"],
        ascending=[True, True, True, True, False, True, True, True, False, True, True], na_position="last",
    ).drop(columns="_infeasible_violation")
    board["rank"] = board.groupby(["benchmark", "env_id", "env_variant"]).cumcount() + 1
    return board.reset_index(drop=True)


def _num(x: float, digits: int = 3) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def format_convergence(value: float, K: int, lower: bool = False) -> str:
    """An outer-iteration count; "≥ x" when the statistic depends on censored runs (a lower bound); "> K-1" (no
    iterate up to the last one, k = K-1, converged for good) when it lands wholly on censored runs, which count as K."""
    if math.isfinite(value) and value >= K:
        return f"> {K - 1}"
    if not math.isfinite(value):
        return "—"
    return f"≥ {value:.1f}" if lower else f"{value:.1f}"


def format_steps(value: float, S: float, lower: bool = False) -> str:
    """An env-step count, "≥ x" when it depends on censored runs, or "> S" when it lands on censored runs (counted
    beyond their S total steps)."""
    if not math.isfinite(value):
        return "—"
    if value > S:
        return f"> {S:,.0f}"
    return f"≥ {value:,.0f}" if lower else f"{value:,.0f}"


def _with_interval(point: str, lo: str, hi: str) -> str:
    return point if point in ("—", "n/a") or (lo == point and hi == point) else f"{point} [{lo}, {hi}]"


def iqm_label(board: pd.DataFrame) -> str:
    """What the IQM columns hold: with fewer than 4 seeds a 25 % trimmed mean trims nothing, so it is the mean."""
    finished = board[board.seeds > 0]  # a configuration whose runs all failed has no statistic to name
    few = finished.seeds < IQM_MIN_SEEDS
    if few.all():
        return "mean"
    return "IQM (mean below 4 seeds)" if few.any() else "IQM"


def columns(board: pd.DataFrame) -> list[str]:
    """The table's column names for this board (the IQM columns named by what they are; see `iqm_label`)."""
    centre = iqm_label(board) if len(board) else "IQM"
    each = constraint_names(board)
    return ["rank", "configuration", "seeds", "conv. iter median [95% CI]", f"conv. iter {centre} [95% CI]",
            "conv. steps median [95% CI]", f"conv. steps {centre} [95% CI]", "train violation mean [95% CI]",
            *(f"train violation {g}" for g in each), "final return", "final violation",
            *(f"final violation {g}" for g in each), "meets constraint", "time to conv. median (s)", "wall s"]


def _seeds_cell(r: pd.Series) -> str:
    """Finished seeds, then how many of them are censored (not solved at the end) and unconfirmed (solved at the last
    iteration only), then failed runs and those not finished yet (running, interrupted or stale: a partial report)."""
    notes = [f"{n} {what}" for n, what in ((r.censored - r.unconfirmed, "censored"), (r.unconfirmed, "unconfirmed")) if n]
    text = f"{r.seeds}" + (f" ({', '.join(notes)})" if notes else "")
    return text + "".join(f", {n} {what}" for n, what in ((r.failed, "failed"), (r.unfinished, "unfinished")) if n)


def _convergence_cells(r: pd.Series) -> list[str]:
    """Median and IQM convergence iteration and steps, with intervals; "n/a" where convergence is undefined."""
    if not r.convergence_defined and r.seeds:
        return ["n/a"] * 4
    cells = []
    for column, fmt, bound in (("conv", format_convergence, r.K), ("conv_steps", format_steps, r.S)):
        for s in ("median", "iqm"):
            name = f"{column}_{s}"
            point = fmt(r[name], bound, lower=bool(r[f"{name}_lower"]))
            cells.append(_with_interval(point, fmt(r[f"{name}_lo"], bound), fmt(r[f"{name}_hi"], bound)))
    return cells


def display_rows(board: pd.DataFrame) -> list[list[str]]:
    """The leaderboard's cells as text, in `columns(board)` order; markdown and HTML render these same strings."""
    out, each, width = [], constraint_names(board), len(columns(board))
    for _, r in board.iterrows():
        if not r.seeds:  # no finished run (all failed, or still running): no statistic, not even "meets: no"
            out.append([str(r["rank"]), str(r.config), _seeds_cell(r), *["—"] * (width - 3)])
            continue
        conv_median, conv_iqm, steps_median, steps_iqm = _convergence_cells(r)
        out.append([
            str(r["rank"]), str(r.config), _seeds_cell(r), conv_median, conv_iqm, steps_median, steps_iqm,
            _with_interval(_num(r.train_violation_mean), _num(r.train_violation_mean_lo), _num(r.train_violation_mean_hi)),
            *(_mean_std(r, f"cumulative_train_violation_{g}") for g in each),
            f"{_num(r.final_return_mean, 4)} ± {_num(r.final_return_std)}",
            f"{_num(r.final_violation_mean)} ± {_num(r.final_violation_std)}",
            *(_mean_std(r, f"final_violation_{g}") for g in each),
            "yes" if r.feasible else "no", format_seconds(r.conv_wall_median, r.run_wall_max), f"{r.wall_s:.1f}",
        ])
    return out


def _mean_std(r: pd.Series, metric: str) -> str:
    """`mean ± std` of a per-constraint metric, "—" where the configuration's env reports no such constraint."""
    mean, std = r.get(f"{metric}_mean", math.nan), r.get(f"{metric}_std", math.nan)
    return "—" if not math.isfinite(mean) else f"{_num(mean)} ± {_num(std)}"
