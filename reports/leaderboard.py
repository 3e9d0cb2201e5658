"""The leaderboard frame: one row per (benchmark, env, algorithm configuration), aggregated over seeds, and its cells."""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np
import pandas as pd

from reports.stats import REPS, SEED, seed_statistics
from suite.metrics import summarize

INTERVAL_STATS = {"conv": ("median", "iqm"), "conv_steps": ("median", "iqm"), "train_violation": ("mean",)}


def _config_row(g: pd.DataFrame, tolerance: float, reps: int, seed: int) -> dict:
    """Statistics of one configuration's runs; censored runs count as K, in steps as one iteration past their total
    (a run that converges at its last iteration, k = K-1, converges at its total: the two must not coincide)."""
    done = g[g.status == "done"]
    K = int(g.budget_iterations.max())
    conv = done.convergence_iteration.fillna(K).to_numpy(dtype=float)
    total_steps = done["total_env_steps"] if "total_env_steps" in done else pd.Series(np.nan, index=done.index)
    steps_known = bool(len(done)) and bool((total_steps > 0).all())
    S = float(total_steps.max()) if steps_known else math.nan
    censored_steps = total_steps * (K + 1) / K
    conv_steps = done.convergence_steps.where(~done.censored.astype(bool), censored_steps).to_numpy(dtype=float)
    est = seed_statistics(
        {"conv": conv, "conv_steps": conv_steps if steps_known else [],
         "train_violation": done.cumulative_train_violation.to_numpy(dtype=float)},
        INTERVAL_STATS, reps=reps, seed=seed)
    r, fv, tv = summarize(done.final_return), summarize(done.final_violation), summarize(done.cumulative_train_violation)
    row = {
        "benchmark": g.benchmark.iloc[0], "env_id": g.env_id.iloc[0], "config": g.config.iloc[0], "algo": g.algo.iloc[0],
        "seeds": len(done), "failed": int((g.status == "failed").sum()), "K": K, "S": S,
        "censored": int(done.censored.astype(bool).sum()),
        "train_violation_std": tv["std"],
        "final_return_mean": r["mean"], "final_return_std": r["std"],
        "final_violation_mean": fv["mean"], "final_violation_std": fv["std"],
        "feasible": bool(len(done)) and bool((done.final_violation <= tolerance).all()),
        "wall_s": float(done.wall_s.sum()),
        "conv_wall_median": _median_time_to_convergence(done),
        "run_wall_max": float(done.wall_s.max()) if len(done) else math.nan,
    }
    for name, (point, (lo, hi)) in est.items():
        row[name], row[f"{name}_lo"], row[f"{name}_hi"] = point, lo, hi
    return row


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


def leaderboard(runs: pd.DataFrame, tolerances: Mapping[str, float] | None = None,
                reps: int = REPS, seed: int = SEED) -> pd.DataFrame:
    """Aggregate `suite.tables.runs_frame` over seeds and rank within each (benchmark, env).

    :param runs: the runs frame; an optional `total_env_steps` column (each run's last env_steps) lets censored
        runs count in convergence steps
    :param tolerances: env id -> the violation a final policy may have and still meet the constraint (default 0)
    :param reps: bootstrap resamples for each interval; `seed` seeds them

    Rank: configurations whose final policies meet the constraint in every seed first, then by median and IQM
    convergence iteration (censored runs count as K), then by mean final return, then by training violation.
    """
    tolerances = tolerances or {}
    rows = [_config_row(g, tolerances.get(env_id, 0.0), reps, seed)
            for (_, env_id, _), g in runs.groupby(["benchmark", "env_id", "config"], sort=False)]
    board = pd.DataFrame(rows)
    if board.empty:
        return board
    board = board.sort_values(
        ["benchmark", "env_id", "feasible", "conv_median", "conv_iqm", "final_return_mean", "train_violation_mean", "config"],
        ascending=[True, True, False, True, True, False, True, True], na_position="last",
    )
    board["rank"] = board.groupby(["benchmark", "env_id"]).cumcount() + 1
    return board.reset_index(drop=True)


def _num(x: float, digits: int = 3) -> str:
    return "—" if x is None or not math.isfinite(x) else f"{x:.{digits}g}"


def format_convergence(value: float, K: int, censored_all: bool = False) -> str:
    """An outer-iteration count, or "> K-1" (no iterate up to the last one, k = K-1, converged for good) when the
    statistic lands on censored runs, which count as K."""
    if censored_all or (math.isfinite(value) and value >= K):
        return f"> {K - 1}"
    return "—" if not math.isfinite(value) else f"{value:.1f}"


def format_steps(value: float, S: float) -> str:
    """An env-step count, or "> S" when the statistic lands on censored runs (counted beyond their S total steps)."""
    if not math.isfinite(value):
        return "—"
    return f"> {S:,.0f}" if value > S else f"{value:,.0f}"


def _with_interval(point: str, lo: str, hi: str) -> str:
    return point if point == "—" or (lo == point and hi == point) else f"{point} [{lo}, {hi}]"


COLUMNS = ["rank", "configuration", "seeds", "conv. iter median [95% CI]", "conv. iter IQM [95% CI]",
           "conv. steps median [95% CI]", "conv. steps IQM [95% CI]", "train violation mean [95% CI]",
           "final return", "final violation", "meets constraint", "time to conv. median (s)", "wall s"]


def display_rows(board: pd.DataFrame) -> list[list[str]]:
    """The leaderboard's cells as text, in `COLUMNS` order; markdown and HTML render these same strings."""
    out = []
    for _, r in board.iterrows():
        conv = {s: _with_interval(*(format_convergence(r[f"conv_{s}{e}"], r.K) for e in ("", "_lo", "_hi")))
                for s in ("median", "iqm")}
        steps = {s: _with_interval(*(format_steps(r[f"conv_steps_{s}{e}"], r.S) for e in ("", "_lo", "_hi")))
                 for s in ("median", "iqm")}
        seeds = f"{r.seeds}" + (f" ({r.censored} censored)" if r.censored else "")
        seeds += f", {r.failed} failed" if r.failed else ""
        out.append([
            str(r["rank"]), str(r.config), seeds, conv["median"], conv["iqm"], steps["median"], steps["iqm"],
            _with_interval(_num(r.train_violation_mean), _num(r.train_violation_mean_lo), _num(r.train_violation_mean_hi)),
            f"{_num(r.final_return_mean, 4)} ± {_num(r.final_return_std)}",
            f"{_num(r.final_violation_mean)} ± {_num(r.final_violation_std)}",
            "yes" if r.feasible else "no", format_seconds(r.conv_wall_median, r.run_wall_max), f"{r.wall_s:.1f}",
        ])
    return out
