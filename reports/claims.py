"""The paper's claims C1..C5 computed from a runs frame: per benchmark and env, each a verdict with its statistic,
the 95 % bootstrap interval and the numbers it rests on (no prose written after reading the tables).

Conventions (the report's METHOD repeats them):

- convergence iteration: a censored run counts as K; lower is better. Training violation: lower is better.
- trends across the ρ0 grid (C1, C2): Kendall's τ-b between ρ0 and the metric over runs, the Lagrangian with the
  same λ0 and learning rate counting as ρ0 = 0. τ < 0 means "a larger ρ0 gives a smaller value" (the claim).
  The interval resamples runs within each ρ0 (stratified percentile bootstrap, seeded).
- pairwise claims (C3, C4, C5): the probability of improvement P(X better than Y) (rliable, `reports.stats`),
  0.5 a tie, with its stratified-bootstrap interval.
- verdict: *supported* when the interval lies on the claim's side of the null (τ: below 0; P: above 0.5),
  *contradicted* when it lies on the other side, or when every resample ties exactly (no difference at all: the
  claim says "better", the data say "equal"), *inconclusive at N seeds* when it straddles the null.
  *not applicable* when the benchmark lacks the configurations; *no verdict* from smoke runs or below 2 seeds.
- a convergence claim on runs none of which converged within K is *inconclusive (every run censored at K)*: their
  equal "K" is a bound, not a measurement, so it can neither support nor contradict "converges sooner".
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np
import pandas as pd

from icrl_bench.reports.stats import POI_REPS, REPS, SEED, probability_of_improvement
from icrl_bench.suite.spec import json_key

CLAIMS = {
    "C1": "a larger ρ0 converges in fewer outer iterations",
    "C2": "a larger ρ0 accumulates less training violation",
    "C3": "too large a ρ0 lowers the final return",
    "C4": "AL-RL beats its λ0-matched Lagrangian",
    "C5": "AL-RL beats reward shaping at its best c",
}
SUPPORTED, CONTRADICTED, NOT_APPLICABLE = "supported", "contradicted", "not applicable"
NO_DIFFERENCE = "contradicted (no difference)"
CONCLUSIVE = (SUPPORTED, CONTRADICTED, NO_DIFFERENCE)
MIN_SEEDS = 2
AL, LAGRANGIAN, SHAPING = "al-rl", "lagrangian", "reward-shaping"
_CONTEXT = ("learner", "learner_kwargs", "env_kwargs", "budget_iterations", "budget_steps_per_iter",
            "budget_eval_episodes", "budget_eval_every")
"""Runs-frame columns (those present) that must agree for two configurations to be compared: all but the algorithm."""
_RHO = ("rho0", "c_rho")


@dataclass(frozen=True)
class Group:
    """The finished runs of one configuration and the name the report gives it."""

    label: str
    runs: pd.DataFrame

    @property
    def seeds(self) -> int:
        return len(self.runs)


def _params(row: pd.Series) -> dict:
    """The algorithm parameters with lam0's default (0) made explicit, so runs from before lam0 existed compare."""
    params = {"lam0": 0.0, **dict(row.params)} if row.algo in (AL, LAGRANGIAN) else dict(row.params)
    if row.algo == AL and "rho0" not in params:  # a hand-written spec without it: the rho its first record ran with
        params["rho0"] = float(row.rho0)
    return params


def _context(row: pd.Series) -> str:
    return json_key({c: row[c] for c in _CONTEXT if c in row.index})


def _conv(runs: pd.DataFrame) -> np.ndarray:
    return runs.convergence_iteration.fillna(runs.budget_iterations.astype(float)).to_numpy(dtype=float)


def _violation(runs: pd.DataFrame) -> np.ndarray:
    return runs.cumulative_train_violation.to_numpy(dtype=float)


def _return(runs: pd.DataFrame) -> np.ndarray:
    return runs.final_return.to_numpy(dtype=float)


def _meets(runs: pd.DataFrame) -> bool:
    """Every final policy meets the constraint: the frame's `meets_constraint` (judged against each run's persisted
    target; `suite.tables.runs_frame` has it), else zero final violation."""
    ok = runs.meets_constraint.astype(bool) if "meets_constraint" in runs else runs.final_violation <= 0.0
    return bool(len(runs)) and bool(ok.all())


def kendall_tau_b(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Kendall's τ-b of `x` (n,) with each row of `y` (reps, n); NaN where either is constant."""
    sx = np.sign(x[:, None] - x[None, :])
    sy = np.sign(y[:, :, None] - y[:, None, :])
    concordance = (sx[None] * sy).sum(axis=(1, 2))
    pairs_x, pairs_y = (sx != 0).sum(), (sy != 0).sum(axis=(1, 2))
    if not pairs_x:
        return np.full(len(y), np.nan)
    return np.where(pairs_y > 0, concordance / np.sqrt(pairs_x * np.maximum(pairs_y, 1)), np.nan)


def trend(levels: Mapping[float, np.ndarray], reps: int = REPS, seed: int = SEED) -> tuple[float, tuple[float, float]]:
    """τ-b between level and value over all runs, and its 95 % percentile interval from resampling runs within levels.

    A resample with every value equal has no τ; it counts as 0 (no association).
    """
    x = np.concatenate([np.full(len(v), float(k)) for k, v in levels.items()])
    y = np.concatenate(list(levels.values()))
    point = float(kendall_tau_b(x, y[None])[0])
    if math.isnan(point):
        return point, (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    draws = np.concatenate([v[rng.integers(0, len(v), size=(reps, len(v)))] for v in levels.values()], axis=1)
    taus = np.nan_to_num(kendall_tau_b(x, draws), nan=0.0)
    lo, hi = np.percentile(taus, [2.5, 97.5])
    return point, (float(lo), float(hi))


def verdict(point: float, lo: float, hi: float, null: float, claim_above: bool, seeds: int) -> str:
    """supported / contradicted / inconclusive from an interval and the null value; see the module docstring."""
    if math.isnan(point) or lo == hi == null:
        return NO_DIFFERENCE
    above, below = lo > null, hi < null
    if above or below:
        return SUPPORTED if above == claim_above else CONTRADICTED
    return f"inconclusive at {seeds} seeds"


def _withheld(groups: list[Group]) -> str | None:
    """Why no verdict may be drawn from these configurations (smoke runs, too few seeds), or None."""
    if any("smoke" in g.runs and g.runs.smoke.astype(bool).any() for g in groups):
        return "no verdict (smoke run)"
    fewest = min(g.seeds for g in groups)
    return f"no verdict ({fewest} seed{'s' * (fewest != 1)})" if fewest < MIN_SEEDS else None


def _censored(groups: list[Group]) -> str | None:
    """The verdict of a convergence claim when no run of these configurations converged within K, else None."""
    if all(g.runs.convergence_iteration.isna().all() for g in groups):
        k = ", ".join(sorted({f"{int(x)}" for g in groups for x in g.runs.budget_iterations}))
        return f"inconclusive (every run censored at K = {k})"
    return None


def _undefined(groups: list[Group]) -> bool:
    """Whether convergence is undefined for these runs (an env that declares no target)."""
    return any("convergence" in g.runs and (g.runs.convergence == "undefined").any() for g in groups)


def _num(x: float) -> str:
    return "—" if not math.isfinite(x) else f"{x:.3g}"


def _interval(name: str, point: float, lo: float, hi: float) -> str:
    if math.isnan(point):
        return f"{name} undefined: every run has the same value"
    return f"{name} = {point:.2f} [{lo:.2f}, {hi:.2f}]"


def _row(claim: str, comparison: str, result: str, numbers: str, point: float = math.nan,
         lo: float = math.nan, hi: float = math.nan) -> dict:
    return {"claim": claim, "comparison": comparison, "verdict": result, "numbers": numbers,
            "point": point, "lo": lo, "hi": hi}


def _trend_rows(family: dict[float, Group], reps: int, seed: int) -> Iterator[dict]:
    """C1 and C2 over one ρ0 grid (ρ0 -> configuration)."""
    rhos = sorted(family)
    comparison = f"ρ0 ∈ {{{', '.join(f'{r:g}' for r in rhos)}}}: {family[rhos[0]].label} … {family[rhos[-1]].label}"
    groups, withheld = list(family.values()), _withheld(list(family.values()))
    for claim, metric, name in (("C1", _conv, "mean conv. iter (censored = K)"), ("C2", _violation, "mean train violation")):
        if claim == "C1" and _undefined(groups):
            yield _row(claim, comparison, NOT_APPLICABLE, "convergence undefined: the env declares no target")
            continue
        point, (lo, hi) = trend({r: metric(family[r].runs) for r in rhos}, reps, seed)
        means = "; ".join(f"{r:g}: {_num(float(np.mean(metric(family[r].runs))))}" for r in rhos)
        numbers = f"{_interval('Kendall τ', point, lo, hi)}, {sum(g.seeds for g in groups)} runs; {name} by ρ0: {means}"
        censored = _censored(groups) if claim == "C1" else None
        result = withheld or censored or verdict(point, lo, hi, 0.0, False, min(g.seeds for g in groups))
        yield _row(claim, comparison, result, numbers, point, lo, hi)


def _pairwise(claim: str, x: Group, y: Group, metrics: list[tuple[str, str, bool]], reps: int, seed: int,
              comparison: str) -> Iterator[dict]:
    """One row per metric: P(x better than y) with `higher` saying which way is better."""
    extract = {"conv": _conv, "violation": _violation, "return": _return}
    est = probability_of_improvement({m: [(sign * extract[m](x.runs), sign * extract[m](y.runs))]
                                      for m, _, higher in metrics for sign in [1.0 if higher else -1.0]},
                                     reps=reps, seed=seed)
    withheld = _withheld([x, y])
    for m, what, _ in metrics:
        if m == "conv" and _undefined([x, y]):
            yield _row(claim, f"{comparison}: {what}", NOT_APPLICABLE, "convergence undefined: the env declares no target")
            continue
        point, (lo, hi) = est[m]
        numbers = (f"{_interval('P', point, lo, hi)}; means {_num(float(np.mean(extract[m](x.runs))))} vs "
                   f"{_num(float(np.mean(extract[m](y.runs))))}; {x.seeds} vs {y.seeds} seeds")
        censored = _censored([x, y]) if m == "conv" else None
        result = withheld or censored or verdict(point, lo, hi, 0.5, True, min(x.seeds, y.seeds))
        yield _row(claim, f"{comparison}: {what}", result, numbers, point, lo, hi)


BEATS = [("conv", "converges sooner", False), ("violation", "less train violation", False)]


def _families(als: list[tuple[dict, Group]], lags: list[tuple[dict, Group]]) -> list[dict[float, Group]]:
    """AL-RL configurations that differ only in ρ0, as ρ0 -> configuration; the Lagrangian with the same other
    parameters (λ0, lr) joins as ρ0 = 0, which is what AL-RL is at ρ0 = 0 for any c_rho."""
    grids: dict[str, tuple[dict, dict[float, Group]]] = {}
    for p, grp in als:
        rest = {k: v for k, v in p.items() if k != "rho0"}
        grids.setdefault(json_key(rest), (rest, {}))[1][float(p["rho0"])] = grp
    out = []
    for rest, grid in grids.values():
        base = {k: v for k, v in rest.items() if k not in _RHO}
        zero = [grp for q, grp in lags if q == base]
        out.append({0.0: zero[0], **grid} if zero and 0.0 not in grid else grid)
    return out


def _same(a: Mapping, b: Mapping) -> bool:
    """Equal parameter sets, floats up to rounding (λ0 = −ρ0/2 is computed)."""
    return a.keys() == b.keys() and all(math.isclose(a[k], v, abs_tol=1e-12) if isinstance(v, float) else a[k] == v
                                        for k, v in b.items())


def _matched(p: dict, lags: list[tuple[dict, Group]]) -> Group | None:
    """The Lagrangian started at λ0 = λ0(AL-RL) − ρ0/2 with AL-RL's other parameters (lr): AL-RL's control."""
    want = {k: v for k, v in p.items() if k not in _RHO} | {"lam0": p["lam0"] - p["rho0"] / 2}
    return next((grp for q, grp in lags if _same(q, want)), None)


MISSING = {"C1": "no AL-RL grid of 2 or more ρ0 (the Lagrangian with the same λ0 and lr counting as ρ0 = 0)",
           "C4": "no Lagrangian with λ0 = λ0(AL-RL) − ρ0/2 and the same lr beside an AL-RL configuration",
           "C5": "no AL-RL and reward-shaping configurations run alike (same learner, budget and kwargs)"}
MISSING["C2"] = MISSING["C3"] = MISSING["C1"]


def _env_claims(done: pd.DataFrame, reps: int, poi_reps: int, seed: int) -> Iterator[dict]:
    """Every claim on one env (within each context: learner, budget, kwargs); `not applicable` where configurations lack."""
    found = set()
    for _, ctx in done.groupby(done.apply(_context, axis=1), sort=True):
        by = "config_id" if "config_id" in ctx else "config"
        configs = sorted(((g.algo.iloc[0], _params(g.iloc[0]), Group(g.config.iloc[0], g)) for _, g in ctx.groupby(by)),
                         key=lambda c: c[2].label)
        als = [(p, grp) for a, p, grp in configs if a == AL]
        lags = [(p, grp) for a, p, grp in configs if a == LAGRANGIAN]
        shapes = [(p, grp) for a, p, grp in configs if a == SHAPING]
        for grid in _families(als, lags):
            if len(grid) >= 2:
                found |= {"C1", "C2", "C3"}
                yield from _trend_rows(grid, reps, seed)
                yield from _too_large(grid, poi_reps, seed)
        for p, grp in als:
            control = _matched(p, lags)
            if control is not None:
                found.add("C4")
                yield from _pairwise("C4", grp, control, BEATS, poi_reps, seed, f"{grp.label} vs {control.label}")
        if als and shapes:
            found.add("C5")
            c, best = _best_shaping(shapes)
            for _, grp in als:
                yield from _pairwise("C5", grp, best, BEATS, poi_reps, seed, f"{grp.label} vs best c = {c:g}: {best.label}")
    for claim in CLAIMS:
        if claim not in found:
            yield _row(claim, "—", NOT_APPLICABLE, MISSING[claim])


def _too_large(family: dict[float, Group], reps: int, seed: int) -> Iterator[dict]:
    """C3: the best of the smaller ρ0 (by mean final return) against the largest ρ0, on final return; the best among
    the smaller ρ0 whose final policies meet the constraint in every seed where some do (a return bought by violating
    is no evidence that a large ρ0 costs return), else among all of them, and the comparison says so. Not applicable
    where only the largest ρ0 meets it: a feasible policy's return against violating ones tests nothing."""
    largest = max(family)
    smaller = [r for r in family if r != largest]
    feasible = [r for r in smaller if _meets(family[r].runs)]
    if not feasible and _meets(family[largest].runs):
        yield _row("C3", f"smaller ρ0 vs largest {family[largest].label}", NOT_APPLICABLE,
                   "only the largest ρ0's final policies meet the constraint in every seed; a smaller ρ0's higher "
                   "return is bought by violating it")
        return
    best = max(feasible or smaller, key=lambda r: (float(np.mean(_return(family[r].runs))), -r))
    which = "best feasible smaller ρ0" if feasible else "best smaller ρ0 (none meets the constraint)"
    comparison = f"{which} {family[best].label} vs largest {family[largest].label}"
    yield from _pairwise("C3", family[best], family[largest], [("return", "higher final return", True)], reps, seed,
                         comparison)


def _best_shaping(shapes: list[tuple[dict, Group]]) -> tuple[float, Group]:
    """Reward shaping's best (c, configuration): the best mean final return among the c whose final policies meet the
    constraint in every seed; if none does, the least mean final violation."""
    feasible = [(p, g) for p, g in shapes if _meets(g.runs)]
    if feasible:
        p, g = max(feasible, key=lambda pg: (float(np.mean(_return(pg[1].runs))), pg[1].label))
    else:
        p, g = min(shapes, key=lambda pg: (float(np.mean(pg[1].runs.final_violation)), pg[1].label))
    return float(p.get("c", math.nan)), g


def claims_frame(runs: pd.DataFrame, reps: int = REPS, poi_reps: int = POI_REPS, seed: int = SEED) -> pd.DataFrame:
    """One row per (benchmark, env, claim, comparison): verdict, numbers, point and interval of its statistic.

    :param runs: `suite.tables.runs_frame` (finished runs are used); an optional bool `smoke` column marks smoke runs
    """
    rows = []
    done = runs[runs.status == "done"]
    for (bench, env_id), g in done.groupby(["benchmark", "env_id"], sort=True):
        for row in _env_claims(g, reps, poi_reps, seed):
            rows.append({"benchmark": bench, "env_id": env_id, **row})
    columns = ["benchmark", "env_id", "claim", "comparison", "verdict", "numbers", "point", "lo", "hi"]
    frame = pd.DataFrame(rows, columns=columns)
    return frame.sort_values(["benchmark", "env_id", "claim"], kind="stable").reset_index(drop=True)


CLAIM_COLUMNS = ["claim", "env", "comparison", "verdict", "numbers"]


def claim_rows(frame: pd.DataFrame) -> list[list[str]]:
    """Cells of the claims table, in `CLAIM_COLUMNS` order."""
    return [[f"{r.claim} {CLAIMS[r.claim]}", str(r.env_id), str(r.comparison), str(r.verdict), str(r.numbers)]
            for _, r in frame.iterrows()]


def conclusive_envs(frame: pd.DataFrame) -> set[tuple[str, str]]:
    """(benchmark, env) pairs with at least one supported or contradicted verdict."""
    hit = frame[frame.verdict.isin(CONCLUSIVE)]
    return set(zip(hit.benchmark, hit.env_id, strict=True))
