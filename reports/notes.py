"""The per-env and per-benchmark notes of a report: each env's persisted target, what its "final return" column is,
the failed runs with their reasons, and what the aggregates leave out."""

from __future__ import annotations

import math

import pandas as pd

from icrl_bench.baselines.solver import return_definition

SAMPLED_RETURN = "undiscounted episode return Σ_t r_t, mean over {episodes} evaluation episodes (deterministic policy)"
NO_TARGET = "no target declared: convergence is undefined (n/a) and \"meets constraint\" means zero final violation"
_ERROR_CHARS = 200


def _num(x: float) -> str:
    return f"{x:.6g}"


def target_line(runs: pd.DataFrame) -> str:
    """The solved target(s) persisted with one env's finished runs; configurations are named where they differ."""
    done = runs[runs.status == "done"]
    if done.empty or "target_return" not in done:
        return NO_TARGET
    has = done.target_return.map(lambda x: isinstance(x, float) and math.isfinite(x))
    targets = done[has].groupby(["target_return", "target_tolerance"], sort=True).config.unique()
    parts = [f"return ≥ {_num(ret)}, violation ≤ {_num(tol)}" + (f" ({', '.join(sorted(c))})" if len(targets) > 1 else "")
             for (ret, tol), c in targets.items()]
    if not has.all():
        untargeted = sorted(done[~has].config.unique())
        parts.append(NO_TARGET + (f" ({', '.join(untargeted)})" if parts else ""))
    return "; ".join(parts)


def return_line(runs: pd.DataFrame) -> str:
    """What the "final return" column holds for the learners of one env's runs (one definition per learner)."""
    learners = sorted(runs.learner.unique()) if "learner" in runs else []
    counts = sorted(runs.budget_eval_episodes.unique()) if "budget_eval_episodes" in runs else []
    sampled = SAMPLED_RETURN.format(episodes="/".join(map(str, counts)) or "the")
    texts = {name: return_definition(name) or sampled for name in learners}
    by_text: dict[str, list[str]] = {}
    for name, text in texts.items():
        by_text.setdefault(text, []).append(name)
    return "; ".join(f"{', '.join(names)}: {text}" for text, names in by_text.items()) or sampled


def env_notes(runs: pd.DataFrame) -> list[tuple[str, str]]:
    """The (label, text) lines shown above an env's leaderboard."""
    return [("target", target_line(runs)), ("final return", return_line(runs)), *diagnostic_lines(runs)]


def diagnostic_lines(runs: pd.DataFrame) -> list[tuple[str, str]]:
    """Per configuration, the numbers its algorithm kept about its runs (its records' last diagnostics and its
    `diagnostics.json`), mean over seeds, with the seeds where one is 0 (a safety layer that changed no action is no
    layer) where that is some of them but not all."""
    done, lines = runs[runs.status == "done"], []
    columns = [c for c in done.columns if c.startswith("diagnostic: ")]
    if not columns:
        return []
    for config, g in done.groupby("config", sort=True):
        kept = [(c.removeprefix("diagnostic: "), g[c].dropna()) for c in columns if g[c].notna().any()]
        if kept:
            text = "; ".join(f"{name} {values.mean():.3g}{_zeros(values)}" for name, values in kept)
            lines.append(("diagnostics", f"{config}: {text} (mean over {max(len(v) for _, v in kept)} seeds)"))
    return lines


def _zeros(values: pd.Series) -> str:
    """" (0 in n seeds)" where some but not all of the values are 0, else nothing."""
    n = int((values == 0).sum())
    return f" (0 in {n} seeds)" if 0 < n < len(values) else ""


def failed_lines(runs: pd.DataFrame) -> list[tuple[str, str]]:
    """One (label, text) line per failed run: its configuration, env, seed and the first line of its error."""
    failed = runs[runs.status == "failed"].sort_values(["env_id", "config", "seed"])
    lines = []
    for _, r in failed.iterrows():
        error = (str(r.error).strip().splitlines() or ["no error recorded"])[0]
        error = error if len(error) <= _ERROR_CHARS else error[:_ERROR_CHARS] + "…"
        lines.append(("failed run", f"{r.config} on {r.env_id}, seed {r.seed} ({r.run_id}): {error}"))
    return lines


def undefined_envs(runs: pd.DataFrame) -> list[str]:
    """Envs whose finished runs have no target: their convergence is undefined, so the aggregates leave them out."""
    done = runs[runs.status == "done"]
    if done.empty or "convergence" not in done:
        return []
    return sorted(done[done.convergence == "undefined"].env_id.unique())
