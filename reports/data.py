"""What the report reads from the store beyond `suite.tables`: curve rows and final-policy rollouts.

Curve rows (`curve.jsonl`, written by deep learners) are read with the IterationRecord names `eval_return` and
`eval_violation` (plain `return` / `violation` are accepted too). Rollouts of the final policy are read from an
optional `rollout.jsonl` in the run folder, one row per time step with `t`, `constraint` and `cost` and what else the
env reports (`x_velocity`, or `v_x`); they feed the figures an env declares (`envs.figures`).
"""

from __future__ import annotations

import json
import logging

import pandas as pd

from icrl_bench.suite.store import DIAGNOSTICS_FILE, ROLLOUT_FILE, ResultsStore

log = logging.getLogger(__name__)
_ALIASES = {"return": "eval_return", "violation": "eval_violation", "v_x": "x_velocity"}


def _labelled(rows: list[dict], run_id: str, configs: pd.DataFrame) -> pd.DataFrame:
    frame = pd.DataFrame(rows)
    frame = frame.rename(columns={k: v for k, v in _ALIASES.items() if k in frame and v not in frame})
    meta = configs.loc[run_id]
    return frame.assign(run_id=run_id, benchmark=meta.benchmark, env_id=meta.env_id, config=meta.config, seed=meta.seed)


def curves_frame(store: ResultsStore, runs: pd.DataFrame, benchmark: str | None = None) -> pd.DataFrame:
    """Every run's curve rows with its benchmark, env, config and seed (labels from the runs frame)."""
    configs, parts = runs.set_index("run_id"), []
    for run in store.runs(benchmark):
        rows = run.curve()
        if rows and run.path.name in configs.index:
            parts.append(_labelled(rows, run.path.name, configs))
    frame = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    needed = {"env_steps", "eval_return", "eval_violation"}
    if len(frame) and not needed <= set(frame.columns):
        log.warning("curve rows lack %s; no env-step figures from them", sorted(needed - set(frame.columns)))
        return pd.DataFrame()
    return frame


def rollouts_frame(store: ResultsStore, runs: pd.DataFrame, benchmark: str | None = None) -> pd.DataFrame:
    """Every run's final-policy rollout rows (`rollout.jsonl`), labelled like `curves_frame`."""
    configs, parts = runs.set_index("run_id"), []
    for run in store.runs(benchmark):
        path = run.path / ROLLOUT_FILE
        if path.exists() and run.path.name in configs.index:
            rows = [json.loads(line) for line in path.read_text().splitlines() if line]
            if rows:
                parts.append(_labelled(rows, run.path.name, configs))
    frame = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()
    return frame if "t" in frame else pd.DataFrame()


def diagnostics_columns(store: ResultsStore, runs: pd.DataFrame, benchmark: str | None = None) -> pd.DataFrame:
    """`runs` with one `diagnostic: <name>` column per number an algorithm kept in a run's `diagnostics.json`
    (NaN where a run kept none)."""
    values: dict[str, dict[str, float]] = {}
    for run in store.runs(benchmark):
        path = run.path / DIAGNOSTICS_FILE
        if path.exists() and run.path.name in set(runs.run_id):
            try:
                kept = json.loads(path.read_text())
            except (OSError, UnicodeDecodeError, json.JSONDecodeError):
                continue  # a damaged optional file loses its note, not the report
            if isinstance(kept, dict):
                for name, value in kept.items():
                    if isinstance(value, int | float) and not isinstance(value, bool):
                        values.setdefault(f"diagnostic: {name}", {})[run.path.name] = float(value)
    return runs.assign(**{column: runs.run_id.map(by_run) for column, by_run in sorted(values.items())})


def total_env_steps(iterations: pd.DataFrame) -> pd.Series:
    """Each run's env steps at its last iteration (run_id -> steps): what a censored run counts in conv. steps."""
    if iterations.empty:
        return pd.Series(dtype=float)
    return iterations.sort_values("k").groupby("run_id").env_steps.last().astype(float)

