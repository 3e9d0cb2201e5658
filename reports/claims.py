"""A preset's declared hypotheses (`suite.hypotheses`) judged on a runs frame: per benchmark and env, each a verdict
with its statistic, the 95 % bootstrap interval and the numbers it rests on (no prose written after reading the tables).
Nothing here names an algorithm: the hypotheses name the configurations they compare.

Conventions (the report's METHOD repeats them):

- metrics: convergence iteration (a censored run counts as K; lower is better), training violation (lower is better),
  final return (higher is better).
- trends (kind `trend`): Kendall's τ-b between the varied parameter and the metric over runs; τ < 0 is "decreases".
  The interval resamples runs within each level (stratified percentile bootstrap, seeded).
- pairwise hypotheses (kinds `too-large` and `pairwise`): the probability of improvement P(X better than Y) (rliable,
  `reports.stats`), 0.5 a tie, with its stratified-bootstrap interval; a pairwise hypothesis's metrics are resampled
  together.
- verdict: *supported* when the interval lies on the hypothesis's side of the null (τ: its direction's side of 0; P:
  above 0.5), *contradicted* when it lies on the other side, or when every resample ties exactly (no difference at all:
  the hypothesis says "better", the data say "equal"), *inconclusive at N seeds* when it straddles the null.
  *not applicable* when the benchmark lacks the configurations; *no verdict* from smoke runs or below 2 seeds.
- a convergence hypothesis on runs none of which converged within K is *inconclusive (every run censored at K)*: their
  equal "K" is a bound, not a measurement, so it can neither support nor contradict "converges sooner".
- an inconclusive verdict says what its interval rules out, as an effect size on the probability-of-superiority scale
  (P itself; (1 ∓ τ)/2 for a trend, the probability that two runs at different levels are ordered as the hypothesis
  says, ties aside), with Vargha and Delaney's bounds (|P − 0.5| of 0.06 small, 0.14 medium, 0.21 large), and how many
  seeds per configuration would decide it (`seeds_to_decide`).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
import pandas as pd

from icrl_bench.reports.stats import POI_REPS, REPS, SEED, probability_of_improvement
from icrl_bench.suite.hypotheses import METRICS, Family, Hypothesis, Side, evaluate, format_value
from icrl_bench.suite.spec import json_key

SUPPORTED, CONTRADICTED, NOT_APPLICABLE = "supported", "contradicted", "not applicable"
NO_DIFFERENCE = "contradicted (no difference)"
CONCLUSIVE = (SUPPORTED, CONTRADICTED, NO_DIFFERENCE)
MIN_SEEDS = 2
POWER = 0.8
"""The chance of deciding that `seeds_to_decide` asks for."""
EFFECT_SIZES = (("small", 0.06), ("medium", 0.14), ("large", 0.21))
"""Vargha and Delaney's (2000) bounds on |P − 0.5|, P a probability of superiority."""
MAX_SEEDS = 100_000
_CONTEXT = ("learner", "learner_kwargs", "env_kwargs", "budget_iterations", "budget_steps_per_iter",
            "budget_eval_episodes", "budget_eval_every")
"""Runs-frame columns (those present) that must agree for two configurations to be compared: all but the algorithm."""


@dataclass(frozen=True)
class Group:
    """The finished runs of one configuration and the name the report gives it."""

    label: str
    runs: pd.DataFrame

    @property
    def seeds(self) -> int:
        return len(self.runs)


@dataclass(frozen=True)
class Config:
    """One configuration of a context: its algorithm, its parameters as a hypothesis reads them, its runs."""

    algo: str
    params: dict
    group: Group


def _context(row: pd.Series) -> str:
    return json_key({c: row[c] for c in _CONTEXT if c in row.index})


def _conv(runs: pd.DataFrame) -> np.ndarray:
    return runs.convergence_iteration.fillna(runs.budget_iterations.astype(float)).to_numpy(dtype=float)


def _violation(runs: pd.DataFrame) -> np.ndarray:
    return runs.cumulative_train_violation.to_numpy(dtype=float)


def _return(runs: pd.DataFrame) -> np.ndarray:
    return runs.final_return.to_numpy(dtype=float)


VALUES = {"convergence": _conv, "train_violation": _violation, "final_return": _return}
"""Metric name (`suite.hypotheses.METRICS`) -> its per-run values."""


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


def seeds_to_decide(point: float, lo: float, hi: float, null: float, seeds: int, power: float = POWER) -> int | None:
    """The seeds per configuration at which an interval like this one would exclude the null with probability `power`,
    were the observed effect the true one; None when the observed effect is nil (no number of seeds decides it then).

    The interval's half on the null's side, h, is read as 1.96 standard errors of the point at `seeds`; a standard
    error shrinks as 1/√n, and a normal point estimate at n' seeds lies beyond 1.96 of its standard errors from the null
    with probability `power` when |point − null| = (z_0.975 + z_power) · (h / z_0.975) · √(seeds / n'), so
    n' = seeds · ((z_0.975 + z_power) / z_0.975 · h / |point − null|)², rounded up. (For a difference of two normal
    means with known σ this is the textbook 2 ((z_0.975 + z_power) σ / δ)² per group.)
    """
    effect = point - null
    if not math.isfinite(effect) or effect == 0.0:
        return None
    half = point - lo if effect > 0 else hi - point
    z = NormalDist().inv_cdf(0.975)
    needed = seeds * ((z + NormalDist().inv_cdf(power)) / z * half / abs(effect)) ** 2
    return max(seeds + 1, min(MAX_SEEDS, math.ceil(needed - 1e-9)))


def _excluded(bound: float) -> str:
    """The effect sizes beyond a bound on the probability-of-superiority scale (`bound` − 0.5 away from a tie)."""
    sizes = [name for name, limit in EFFECT_SIZES if bound - 0.5 < limit]
    return "" if not sizes else {3: "a small or larger", 2: "a medium or larger", 1: "a large"}[len(sizes)]


def rules_out(stat: str, point: float, lo: float, hi: float, null: float, claim_above: bool, seeds: int) -> str:
    """What an inconclusive interval rules out, as an effect size, and the seeds that would decide it (see the module
    docstring): `P between 0.38 and 0.71: rules out a large effect either way; ...`."""
    if stat == "P":
        p_lo, p_hi, scale = lo, hi, ""
    else:  # τ -> the probability that two runs at different levels are ordered as the hypothesis says
        p_lo, p_hi = sorted(((1 + t) / 2 if claim_above else (1 - t) / 2) for t in (lo, hi))
        scale = f" (P(two runs ordered as it says) {p_lo:.2f} to {p_hi:.2f})"
    favour, against = _excluded(p_hi), _excluded(1 - p_lo)
    if favour == against:
        ruled = f"rules out {favour} effect either way" if favour else "rules out no effect size either way"
    else:
        ruled = (f"rules out {f'{favour} effect' if favour else 'no effect size'} for it and "
                 f"{f'{against} one' if against else 'none'} against it")
    n = seeds_to_decide(point, lo, hi, null, seeds)
    if n is None:
        decide = "no number of seeds decides it at the observed effect (none)"
    else:
        toward = SUPPORTED if (point > null) == claim_above else CONTRADICTED
        decide = (f"about {'more than ' if n == MAX_SEEDS else ''}{n:,} seeds per configuration would decide it "
                  f"({POWER:.0%} of the time, at the observed {stat} = {point:.2f}: {toward})")
    return f"{stat} between {lo:.2f} and {hi:.2f}{scale}: {ruled}; {decide}"


def _withheld(groups: list[Group]) -> str | None:
    """Why no verdict may be drawn from these configurations (smoke runs, too few seeds), or None."""
    if any("smoke" in g.runs and g.runs.smoke.astype(bool).any() for g in groups):
        return "no verdict (smoke run)"
    fewest = min(g.seeds for g in groups)
    return f"no verdict ({fewest} seed{'s' * (fewest != 1)})" if fewest < MIN_SEEDS else None


def _censored(groups: list[Group]) -> str | None:
    """The verdict of a convergence hypothesis when no run of these configurations converged within K, else None."""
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


def _row(h: Hypothesis, comparison: str, result: str, numbers: str, point: float = math.nan, lo: float = math.nan,
         hi: float = math.nan, ruled: str = "") -> dict:
    return {"claim": h.id, "says": h.says, "comparison": comparison, "verdict": result, "numbers": numbers,
            "point": point, "lo": lo, "hi": hi, "rules_out": ruled}


def _judged(h: Hypothesis, stat: str, groups: list[Group], metric: str, point: float, lo: float, hi: float,
            null: float, claim_above: bool) -> tuple[str, str]:
    """(verdict, what it rules out) of one interval: withheld, censored, or from the interval."""
    seeds = min(g.seeds for g in groups)
    censored = _censored(groups) if metric == "convergence" else None
    if censored and not _withheld(groups):
        return censored, "nothing: every run is censored at K, so a larger K would decide it, not more seeds"
    result = _withheld(groups) or censored or verdict(point, lo, hi, null, claim_above, seeds)
    ruled = rules_out(stat, point, lo, hi, null, claim_above, seeds) if result.startswith("inconclusive") else ""
    return result, ruled


_UNDEFINED = "convergence undefined: the env declares no target"


def _trend_rows(h: Hypothesis, family: Family, levels: dict[float, Group], reps: int, seed: int) -> Iterator[dict]:
    """A trend over one family (level -> configuration)."""
    rhos, sym, metric = sorted(levels), family.symbol, h.metrics[0]
    comparison = f"{sym} ∈ {{{', '.join(f'{r:g}' for r in rhos)}}}: {levels[rhos[0]].label} … {levels[rhos[-1]].label}"
    groups, values = list(levels.values()), VALUES[metric]
    if metric == "convergence" and _undefined(groups):
        yield _row(h, comparison, NOT_APPLICABLE, _UNDEFINED)
        return
    point, (lo, hi) = trend({r: values(levels[r].runs) for r in rhos}, reps, seed)
    means = "; ".join(f"{r:g}: {_num(float(np.mean(values(levels[r].runs))))}" for r in rhos)
    numbers = (f"{_interval('Kendall τ', point, lo, hi)}, {sum(g.seeds for g in groups)} runs; "
               f"{METRICS[metric].mean} by {sym}: {means}")
    result, ruled = _judged(h, "τ", groups, metric, point, lo, hi, 0.0, h.direction == "increases")
    yield _row(h, comparison, result, numbers, point, lo, hi, ruled)


def _pairwise(h: Hypothesis, x: Group, y: Group, metrics: Sequence[str], reps: int, seed: int,
              comparison: str) -> Iterator[dict]:
    """One row per metric: P(x better than y), the metrics resampled together."""
    signs = {m: 1.0 if METRICS[m].higher else -1.0 for m in metrics}
    est = probability_of_improvement({m: [(signs[m] * VALUES[m](x.runs), signs[m] * VALUES[m](y.runs))] for m in metrics},
                                     reps=reps, seed=seed)
    for m in metrics:
        what = f"{comparison}: {METRICS[m].better}"
        if m == "convergence" and _undefined([x, y]):
            yield _row(h, what, NOT_APPLICABLE, _UNDEFINED)
            continue
        point, (lo, hi) = est[m]
        numbers = (f"{_interval('P', point, lo, hi)}; means {_num(float(np.mean(VALUES[m](x.runs))))} vs "
                   f"{_num(float(np.mean(VALUES[m](y.runs))))}; {x.seeds} vs {y.seeds} seeds")
        result, ruled = _judged(h, "P", [x, y], m, point, lo, hi, 0.5, True)
        yield _row(h, what, result, numbers, point, lo, hi, ruled)


def _same(a: Mapping, b: Mapping) -> bool:
    """Equal parameter sets, floats up to rounding (a matched parameter is computed)."""
    return a.keys() == b.keys() and all(math.isclose(a[k], v, abs_tol=1e-12) if isinstance(v, float) else a[k] == v
                                        for k, v in b.items())


def _has(params: Mapping, wanted: Mapping) -> bool:
    """`params` has every wanted parameter at its value (floats up to rounding)."""
    return all(k in params and _same({k: params[k]}, {k: v}) for k, v in wanted.items())


def _params(row: pd.Series, h: Hypothesis) -> dict:
    """A configuration's parameters as `h` reads them: its declared defaults under the spec's."""
    return {**h.defaults, **dict(row.params)}


def _configs(ctx: pd.DataFrame, h: Hypothesis) -> list[Config]:
    """The configurations of one context, by label."""
    by = "config_id" if "config_id" in ctx else "config"
    configs = [Config(g.algo.iloc[0], _params(g.iloc[0], h), Group(g.config.iloc[0], g)) for _, g in ctx.groupby(by)]
    return sorted(configs, key=lambda c: c.group.label)


def _families(family: Family, configs: list[Config]) -> list[dict[float, Group]]:
    """Configurations of the family's algorithm that differ only in the varied parameter, as level -> configuration;
    the joining algorithm's configuration with the same other parameters (less `join.without`) joins at its level."""
    grids: dict[str, tuple[dict, dict[float, Group]]] = {}
    for c in configs:
        if c.algo == family.algo and family.vary in c.params and _has(c.params, family.params):
            rest = {k: v for k, v in c.params.items() if k != family.vary}
            grids.setdefault(json_key(rest), (rest, {}))[1][float(c.params[family.vary])] = c.group
    out = []
    for rest, grid in grids.values():
        join = family.join
        if join is None:
            out.append(grid)
            continue
        base = {k: v for k, v in rest.items() if k not in join.without}
        zero = [c.group for c in configs if c.algo == join.algo and c.params == base]
        out.append({join.level: zero[0], **grid} if zero and join.level not in grid else grid)
    return out


def _too_large(h: Hypothesis, family: Family, levels: dict[float, Group], reps: int, seed: int) -> Iterator[dict]:
    """The best of the smaller levels (by the metric's mean) against the largest, on the metric; the best among the
    smaller levels whose final policies meet the constraint in every seed where some do (a return bought by violating
    is no evidence that a large level costs return), else among all of them, and the comparison says so. Not applicable
    where only the largest level meets it: a feasible policy's value against violating ones tests nothing."""
    metric, sym = h.metrics[0], family.symbol
    largest = max(levels)
    smaller = [r for r in levels if r != largest]
    feasible = [r for r in smaller if _meets(levels[r].runs)]
    if not feasible and _meets(levels[largest].runs):
        yield _row(h, f"smaller {sym} vs largest {levels[largest].label}", NOT_APPLICABLE,
                   f"only the largest {sym}'s final policies meet the constraint in every seed; a smaller {sym}'s higher "
                   f"return is bought by violating it")
        return
    sign = 1.0 if METRICS[metric].higher else -1.0
    best = max(feasible or smaller, key=lambda r: (sign * float(np.mean(VALUES[metric](levels[r].runs))), -r))
    which = f"best feasible smaller {sym}" if feasible else f"best smaller {sym} (none meets the constraint)"
    yield from _pairwise(h, levels[best], levels[largest], [metric], reps, seed,
                         f"{which} {levels[best].label} vs largest {levels[largest].label}")


def _side(side: Side, configs: list[Config]) -> list[Config]:
    return [c for c in configs if c.algo == side.algo and _has(c.params, side.params)]


def _matched(b: Side, a: Config, candidates: list[Config]) -> Config | None:
    """b's configuration matched to `a`: a's parameters less `b.without`, each `b.match` set from a's (None when an
    expression cannot be evaluated on a's parameters, or no candidate has them)."""
    try:
        want = {k: v for k, v in a.params.items() if k not in b.without} | {
            k: evaluate(text, a.params) for k, text in b.match.items()}
    except (KeyError, ZeroDivisionError):  # a lacks a parameter the rule reads: no configuration is its match
        return None
    return next((c for c in candidates if _same(c.params, want)), None)


def _best(configs: list[Config]) -> Config:
    """The `best` pick (`suite.hypotheses.PICKS`): the best mean final return among the configurations whose final
    policies meet the constraint in every seed; if none does, the least mean final violation."""
    feasible = [c for c in configs if _meets(c.group.runs)]
    if feasible:
        return max(feasible, key=lambda c: (float(np.mean(_return(c.group.runs))), c.group.label))
    return min(configs, key=lambda c: (float(np.mean(c.group.runs.final_violation)), c.group.label))


def _pairwise_rows(h: Hypothesis, configs: list[Config], poi_reps: int, seed: int) -> Iterator[dict]:
    """Each a against its b (each of b's, its matched one, or b's pick)."""
    assert h.a is not None and h.b is not None
    xs, ys, b = _side(h.a, configs), _side(h.b, configs), h.b
    if b.pick:
        if xs and ys:
            best = _best(ys)
            named = ", ".join(f"{k} = {format_value(best.params.get(k, math.nan))}" for k in b.by)
            for x in xs:
                yield from _pairwise(h, x.group, best.group, h.metrics, poi_reps, seed,
                                     f"{x.group.label} vs {b.pick} {named or b.algo}: {best.group.label}")
        return
    for x in xs:
        for y in [m for m in [_matched(b, x, ys)] if m is not None] if b.matched else ys:
            yield from _pairwise(h, x.group, y.group, h.metrics, poi_reps, seed, f"{x.group.label} vs {y.group.label}")


def _context_rows(h: Hypothesis, ctx: pd.DataFrame, reps: int, poi_reps: int, seed: int) -> Iterator[dict]:
    """The rows of one hypothesis on one context (learner, budget, kwargs)."""
    configs = _configs(ctx, h)
    if h.family is None:
        yield from _pairwise_rows(h, configs, poi_reps, seed)
        return
    for levels in _families(h.family, configs):
        if len(levels) >= 2:
            yield from (_trend_rows(h, h.family, levels, reps, seed) if h.kind == "trend"
                        else _too_large(h, h.family, levels, poi_reps, seed))


def _env_rows(done: pd.DataFrame, hypotheses: Sequence[Hypothesis], reps: int, poi_reps: int,
              seed: int) -> Iterator[dict]:
    """Every hypothesis on one env (within each context); `not applicable` where no configurations fit."""
    found = set()
    for _, ctx in done.groupby(done.apply(_context, axis=1), sort=True):
        for h in hypotheses:
            for row in _context_rows(h, ctx, reps, poi_reps, seed):
                found.add(h.id)
                yield row
    for h in hypotheses:
        if h.id not in found:
            yield _row(h, "—", NOT_APPLICABLE, h.reason_missing)


COLUMNS = ["benchmark", "env_id", "claim", "says", "comparison", "verdict", "numbers", "point", "lo", "hi", "rules_out"]


def claims_frame(runs: pd.DataFrame, hypotheses: Sequence[Hypothesis], reps: int = REPS, poi_reps: int = POI_REPS,
                 seed: int = SEED) -> pd.DataFrame:
    """One row per (benchmark, env, hypothesis, comparison): verdict, numbers, point and interval of its statistic, and
    what an inconclusive one rules out; hypotheses in their declared order.

    :param runs: `suite.tables.runs_frame` (finished runs are used); an optional bool `smoke` column marks smoke runs
    :param hypotheses: what to judge on every benchmark of `runs` (a preset's `hypotheses`)
    """
    rows = []
    done = runs[runs.status == "done"]
    order = {h.id: i for i, h in enumerate(hypotheses)}
    for (bench, env_id), g in done.groupby(["benchmark", "env_id"], sort=True) if hypotheses else ():
        for row in _env_rows(g, hypotheses, reps, poi_reps, seed):
            rows.append({"benchmark": bench, "env_id": env_id, **row})
    frame = pd.DataFrame(rows, columns=COLUMNS)
    frame = frame.sort_values(["benchmark", "env_id", "claim"], key=lambda c: c.map(order) if c.name == "claim" else c,
                              kind="stable")
    return frame.reset_index(drop=True)


CLAIM_COLUMNS = ["claim", "env", "comparison", "verdict", "numbers", "if inconclusive: what it rules out, seeds to decide"]


def claim_rows(frame: pd.DataFrame) -> list[list[str]]:
    """Cells of the claims table, in `CLAIM_COLUMNS` order ("—" where a verdict is no inconclusive one)."""
    return [[f"{r.claim} {r.says}", str(r.env_id), str(r.comparison), str(r.verdict), str(r.numbers), r.rules_out or "—"]
            for _, r in frame.iterrows()]


def conclusive_envs(frame: pd.DataFrame) -> set[tuple[str, str]]:
    """(benchmark, env) pairs with at least one supported or contradicted verdict."""
    hit = frame[frame.verdict.isin(CONCLUSIVE)]
    return set(zip(hit.benchmark, hit.env_id, strict=True))
