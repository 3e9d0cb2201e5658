"""`icrl-bench report`: results store -> frames -> leaderboard.md, index.html, figures/*.png and report.json."""

from __future__ import annotations

import json
import re
import shlex
import time
import traceback
from collections.abc import Sequence
from pathlib import Path

import pandas as pd

from icrl_bench.envs import figures as env_figures
from icrl_bench.reports import aggregate
from icrl_bench.reports.claims import CLAIM_COLUMNS, EFFECT_SIZES, POWER, claim_rows, claims_frame, conclusive_envs
from icrl_bench.reports.data import curves_frame, diagnostics_columns, rollouts_frame, total_env_steps
from icrl_bench.reports.figures import Figure, Focus, focus, iteration_figures, step_figures
from icrl_bench.reports.leaderboard import columns, display_rows, leaderboard
from icrl_bench.reports.notes import env_notes, failed_lines, undefined_envs
from icrl_bench.reports.provenance import benchmark_provenance, provenance_lines, report_provenance
from icrl_bench.reports.render import MANIFEST, BenchmarkSection, EnvSection, Report, Table, html_page, manifest, markdown
from icrl_bench.reports.selection import STALE, Selection, mark_stale, preset_selection
from icrl_bench.reports.smoke import smoke_run_ids
from icrl_bench.reports.stats import POI_REPS, REPS, SEED
from icrl_bench.suite.errors import SpecError, SuiteError
from icrl_bench.suite.hypotheses import Hypothesis
from icrl_bench.suite.spec import load_preset, preset_names
from icrl_bench.suite.store import ResultsStore, atomic_write
from icrl_bench.suite.tables import iterations_frame, runs_frame

METHOD = [
    ("configuration", "one row is one configuration: everything in the run spec except the seed (benchmark, algorithm "
                      "and its parameters, env and env kwargs, learner and learner kwargs, budget). The label shows the "
                      "algorithm and every spec field that varies within the benchmark and env (its parameters, "
                      "learner=, env.<kwarg>=, K= for the budget); nothing that differs is pooled."),
    ("rank", "within each benchmark, env and env_kwargs (another cost is another problem, its violation in other "
             "units): configurations with a finished run before those whose runs all failed; "
             "then those whose final policies meet the constraint in every seed; then by median and IQM convergence "
             "iteration; then, among configurations that do not meet it, by mean final violation (so that ignoring "
             "the constraint never ranks first); then by mean final return, then by training violation."),
    ("conv. iter", "the first outer iteration k from which every later evaluated policy is solved (return at least the "
                   "run's target and violation within its tolerance, both persisted with the run), confirmed: that final "
                   "solved streak must hold at least 2 consecutive outer-iteration evaluations. A run that is not solved "
                   "at its last iteration k = K-1 (\"censored\" in the seeds column), or solved there only "
                   "(\"unconfirmed\"), is censored: it counts as K (never dropped). A statistic that depends on "
                   "censored runs is a lower bound, shown \"≥ x\" in its cell; one that lands wholly on them is shown "
                   "as \"> K-1\". \"n/a\" where the runs declare no target: convergence is undefined there (neither "
                   "censored nor ranked by it)."),
    ("conv. steps", "the env steps the learner had taken at its convergence iteration; a censored run counts as one "
                    "iteration past its total steps S (S + S/K, as a censored iteration counts as K), and a statistic "
                    "above S is shown as \"> S\". \"—\" for exact solvers, which take no env steps."),
    ("median, IQM, intervals", f"over seeds; IQM is the mean of the middle 50 % (rliable's aggregate_iqm); with fewer "
                               f"than 4 seeds it trims nothing, so the column is headed \"mean\" when every row has "
                               f"fewer (\"IQM (mean below 4 seeds)\" when some do). The point of a lower bound is marked "
                               f"\"≥\"; the ends of its interval are lower bounds too. The 95 % "
                               f"intervals are rliable's stratified-bootstrap percentile intervals with {REPS:,} resamples, "
                               f"seeded ({SEED}), so the report is reproducible; with few seeds they are coarse."),
    ("train violation", "the cumulative violation during training: for an exact solver the accumulated violation "
                        "Σ_t E[Relu(g)] of every iterate π_k summed over k; for learners the sum of Relu(g) over every "
                        "env step taken. Mean over seeds and its bootstrap interval."),
    ("final return / violation", "the last iterate's return and accumulated violation Σ_t Relu(g) on the unshaped "
                                 "env, mean ± std (ddof 0) over seeds. The return is not one quantity for every learner: "
                                 "an exact solver reports the discounted value E[Σ_t γ^t r] "
                                 "from the start distribution, the SB3 learners the undiscounted episode return averaged "
                                 "over the evaluation episodes; each env section says which its rows hold."),
    ("meets constraint", "the final violation is within the tolerance persisted with each run (its env's declared "
                         "target at run time) in every seed; zero violation where the run has no target. Each env "
                         "section shows its target (return threshold, tolerance) or that none was declared."),
    ("time to conv. median (s)", "median over seeds of a run's wall-clock time (training and evaluation) up to the end "
                                 "of its convergence iteration; a censored run counts as never, and a median that lands on "
                                 "one is shown as \"> the longest run's wall time\"."),
    ("wall s", "the configuration's run wall-clock time summed over its seeds."),
    ("aggregate across envs", f"envs without a target (convergence undefined) and smoke runs are left out, and the "
                              f"benchmark says so; "
                              f"normalised convergence = convergence iteration / K (censored = 1); normalised training "
                              f"violation = training violation / the largest of any run on that task (an env with its "
                              f"env_kwargs: another cost is another task, in other units). IQM over every run of a "
                              f"family pooled over tasks, bootstrap stratified by task ({REPS:,} resamples). "
                              f"Probability of improvement (rliable): P(X better than Y) on each env, the Mann-Whitney "
                              f"U statistic / (n_X n_Y), averaged over the tasks where both ran, with X each "
                              f"configuration and Y the runs of the preset's `reference` pooled per task (no table "
                              f"when the preset names none; {POI_REPS:,} resamples)."),
    ("smoke run", "a preset experiment marked `smoke = true`: a budget-limited run that shows the suite works; its "
                  "env section is marked, listed last, and no claim is judged from it."),
    ("order", "within a benchmark, exact solvers first, then envs with a supported or contradicted claim, then the "
              "rest, smoke runs last."),
    ("figures", "lines are means over seeds and bands ± 1 std (as in the paper); where some configurations' final "
                "policies meet the constraint and some do not, a second panel on its own scale keeps only those that do "
                "(when none does, the half with the least final violation), so the unconstrained scale hides nothing. "
                "An env may declare figures of its own (envs/figures.py; the paper's Figs 1 and 6 are two); one that "
                "cannot be drawn is shown as an error in its env's section and fails the build. "
                "PNGs are saved in figures/ beside this page and embedded in index.html."),
]


_KIND_METHOD = {
    "trend": f"a trend: Kendall's τ-b between the varied parameter and the metric over every run of a family (the "
             f"configurations of one algorithm that differ only in it, the joining algorithm's configuration with the "
             f"same other parameters at its level); the hypothesis's direction is its side of 0; 95 % percentile interval "
             f"from resampling runs within each level ({REPS:,} resamples, seeded {SEED})",
    "too-large": "too-large: P(the metric of the best smaller level, by mean, is better than the largest level's) (the "
                 "best is picked on the same runs, which favours the hypothesis), the best among the smaller levels whose "
                 "final policies meet the constraint in every seed where some do; not applicable where only the largest "
                 "level's do (a return bought by violating tests nothing)",
    "pairwise": "pairwise: each configuration of side a against side b: each of b's configurations, the one matched to it "
                "by the declared rule (a's parameters less those named, each matched one computed from a's), or b's best "
                "(the best mean final return among the configurations whose final policies meet the constraint in every "
                "seed, the least mean final violation when none does)",
}
"""How each kind of hypothesis is judged, as the METHOD line on claims says it."""


def _claims_method(hypotheses: Sequence[Hypothesis]) -> tuple[str, str]:
    """The METHOD line on claims: the hypotheses the report's presets declare, how each kind is judged, the verdicts."""
    if not hypotheses:
        return ("claims", "no preset of this report declares hypotheses (`[[hypothesis]]` tables), so no claim is judged.")
    kinds = list(dict.fromkeys(h.kind for h in hypotheses))
    declared = "; ".join(f"{h.id} ({h.kind}): {h.describe()}" for h in hypotheses)
    how = ". ".join(_KIND_METHOD[k][0].upper() + _KIND_METHOD[k][1:] for k in kinds)
    poi = "" if kinds == ["trend"] else (f" Too-large and pairwise: probability of improvement (rliable) with its "
                                         f"stratified-bootstrap interval ({POI_REPS:,} resamples).")
    sizes = ", ".join(f"{limit:g} {name}" for name, limit in EFFECT_SIZES)
    return ("claims", f"the hypotheses each preset declares (`[[hypothesis]]` tables), judged from the runs per benchmark "
                      f"and env, within each learner, budget and kwargs, never written by hand. Declared: {declared}. "
                      f"Convergence counts a censored run as K; lower convergence and training violation are better, a "
                      f"higher final return. {how}.{poi} Verdict: supported when the interval lies on the hypothesis's "
                      f"side of the null (τ: its direction's side of 0; P: above 0.5), contradicted when on the other "
                      f"side, \"contradicted (no difference)\" when every resample ties, inconclusive at N seeds (the "
                      f"fewest of the compared configurations) when it straddles the null; not applicable when the "
                      f"configurations are missing; no verdict from smoke runs or from fewer than 2 seeds. A convergence "
                      f"claim whose runs all are censored (none converged within K) is \"inconclusive (every run "
                      f"censored at K)\": an equal K is a bound, not a measurement. An inconclusive verdict says what its "
                      f"interval rules out as an effect size on the probability-of-superiority scale (P; (1 ∓ τ)/2 for a "
                      f"trend: the chance that two runs at different levels are ordered as the hypothesis says), by "
                      f"Vargha and Delaney's bounds on |P − 0.5| ({sizes}), and the seeds per configuration that would "
                      f"decide it {POWER:.0%} of the time were the observed effect the true one: n' = n ((z_0.975 + "
                      f"z_{POWER:g}) / z_0.975 · h / |effect|)², h the interval's half on the null's side, read as 1.96 "
                      f"standard errors that shrink as 1/√n.")


def method(hypotheses: Sequence[Hypothesis]) -> list[tuple[str, str]]:
    """The report's METHOD lines, the one on claims made from the hypotheses its presets declare."""
    at = next(i for i, (name, _) in enumerate(METHOD) if name == "smoke run")
    return [*METHOD[:at], _claims_method(hypotheses), *METHOD[at:]]


def _recorded_source(runs: pd.DataFrame, bench: str) -> str | None:
    """The preset a benchmark's runs recorded as their origin (`origin_source`), where it can still be loaded."""
    sources = runs.origin_source[runs.benchmark == bench].dropna() if "origin_source" in runs else pd.Series(dtype=object)
    source = next((s for s in sources if s), None)
    return source if source and (source in preset_names() or Path(source).is_file()) else None


def _hypotheses(benchmark: str | None, selection: Selection | None,
                runs: pd.DataFrame) -> dict[str, tuple[Hypothesis, ...]]:
    """Each benchmark's declared hypotheses: the selected preset's; when the report covers the whole store, those of the
    preset the runs recorded as their origin, else of a shipped preset of that name (else none)."""
    if selection is not None and benchmark is not None:
        return {selection.benchmark: load_preset(benchmark).hypotheses}
    found = {}
    for bench in runs.benchmark.unique():
        source = _recorded_source(runs, bench) or (bench if bench in preset_names() else None)
        if source is not None:
            found[bench] = load_preset(source).hypotheses
    return found


def _distinct(declared: dict[str, tuple[Hypothesis, ...]]) -> list[Hypothesis]:
    """Every benchmark's hypotheses, each declaration once (presets sharing a fragment declare the same ones)."""
    out: list[Hypothesis] = []
    for h in (h for hyps in declared.values() for h in hyps):
        out += [] if h in out else [h]
    return out


def _claims_table(verdicts: pd.DataFrame) -> Table:
    """A benchmark's claims table, less the what-it-rules-out column where no verdict is inconclusive."""
    return Table(CLAIM_COLUMNS, claim_rows(verdicts)).without_empty_columns()


def _smoke(store: ResultsStore, runs: pd.DataFrame, preset: str | None) -> pd.Series:
    """Each run's smoke mark: its recorded origin's (`origin_smoke`), else, for a run created before runs recorded their
    origin, its preset experiment's (`smoke_run_ids`)."""
    recorded = runs.origin_smoke if "origin_smoke" in runs else pd.Series(None, index=runs.index, dtype=object)
    unknown = recorded.isna()
    if not unknown.any():
        return recorded.astype(bool)
    ids = set().union(*(smoke_run_ids(store, b, preset) for b in runs.benchmark[unknown].unique()))
    return recorded.where(~unknown, runs.run_id.isin(ids)).astype(bool)


def _slug(text: str, taken: set[str]) -> str:
    """A filesystem- and anchor-safe name, unique among `taken`."""
    base = re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower() or "x"
    slug, n = base, 1
    while slug in taken:
        n += 1
        slug = f"{base}-{n}"
    taken.add(slug)
    return slug


class DeclaredFigureFailed(SuiteError):
    """Figures an env declares (`envs.figures`) that could not be drawn; raised once the report, which shows each one's
    error in its env's section, is written."""


def _error(exc: Exception) -> str:
    """An exception as one line: its type, message and the innermost frame it was raised in."""
    where = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
    at = f" (at {Path(where.filename).name}:{where.lineno} in {where.name})" if where else ""
    return "".join(traceback.format_exception_only(exc)).strip().replace("\n", " ") + at


def _env_figures(bench: str, env_id: str, runs: pd.DataFrame, iters: pd.DataFrame, curves: pd.DataFrame,
                 rollouts: pd.DataFrame, figdir: Path, prefix: str, order: list[str],
                 keep: Focus | None = None) -> tuple[list[Figure], list[tuple[str, str]]]:
    """The figures every env gets, then those the env declares (`envs.figures`), and each declared figure that failed
    as (its function's name, the error): the section shows these instead of leaving the figure out."""
    it = iters[(iters.benchmark == bench) & (iters.env_id == env_id)]
    own = env_figures.declared(env_id)
    figs = iteration_figures(it, figdir, prefix, order, keep)
    cv = curves[(curves.benchmark == bench) & (curves.env_id == env_id)] if len(curves) else curves
    figs += step_figures(cv if len(cv) else it, figdir, prefix, order, keep, own.paper_steps)
    ro = rollouts[(rollouts.benchmark == bench) & (rollouts.env_id == env_id)] if len(rollouts) else rollouts
    data = env_figures.FigureData(env_id, runs[(runs.benchmark == bench) & (runs.env_id == env_id)], ro, order, figdir, prefix)
    failed = []
    for draw in own.figures:
        try:
            figs += draw(data)
        except Exception as exc:  # any error of a declared figure: shown in the section, then raised (DeclaredFigureFailed)
            failed.append((draw.__name__, _error(exc)))
    return figs, failed


def _env_order(runs: pd.DataFrame, verdicts: pd.DataFrame) -> list[str]:
    """One benchmark's env ids, by what they conclude: exact solvers (no env steps), then envs with a conclusive
    claim, then the rest, smoke runs last."""
    conclusive = {env for _, env in conclusive_envs(verdicts)}
    exact = set(runs.env_id[runs.total_env_steps.fillna(0) == 0]) if "total_env_steps" in runs else set()
    smoke = set(runs.groupby("env_id").smoke.all().loc[lambda all_smoke: all_smoke].index) if "smoke" in runs else set()
    return sorted(runs.env_id.unique(), key=lambda e: (e in smoke, e not in exact, e not in conclusive, e))


def _smoke_note(runs: pd.DataFrame) -> list[tuple[str, str]]:
    """The line that marks an env's smoke runs (all of them, or which configurations)."""
    if "smoke" not in runs or not runs.smoke.any():
        return []
    which = "" if runs.smoke.all() else f" ({', '.join(sorted(runs.config[runs.smoke].unique()))})"
    return [("smoke run", f"budget-limited{which}: the preset marks it `smoke = true`; shown to exercise the suite, no "
                          f"claim is judged from it")]


def _benchmark_notes(runs: pd.DataFrame, selection: Selection | None = None) -> list[tuple[str, str]]:
    """Lines under a benchmark's provenance: the preset's runs the store lacks, runs outside the preset, envs the
    aggregates leave out, failed runs."""
    lines = []
    if selection is not None and (absent := len(selection.run_ids - set(runs.run_id))):
        lines.append(("not in the store", f"{absent} of the preset's {len(selection.run_ids)} runs (not run yet: "
                                          f"icrl-bench plan {selection.benchmark} lists them); every row and verdict "
                                          f"here is of the runs shown"))
    if "in_preset" in runs and not runs.in_preset.all():
        lines.append(("not in preset", f"{int((~runs.in_preset).sum())} runs the preset no longer names, shown with "
                                       f"--all-runs and labelled \"{STALE.strip()}\""))
    left = undefined_envs(runs)
    if left:
        lines.append(("aggregate", f"leaves out {', '.join(left)}: no target declared, so convergence is undefined there"))
    if "smoke" in runs and runs.smoke.any():
        lines.append(("aggregate", f"leaves out the {int(runs.smoke.sum())} smoke runs (budget-limited: no verdicts)"))
    return lines + failed_lines(runs)


def _references(selection: Selection | None, runs: pd.DataFrame) -> dict[str, tuple[frozenset[str], str]]:
    """Each benchmark's reference (run ids, label): the selected preset's; when the report covers the whole store, the
    one the runs recorded in their origin, with a shipped preset of that name for runs from before origins (a preset
    that cannot be expanded then simply has none)."""
    if selection is not None:
        return {selection.benchmark: (selection.reference_ids, selection.reference_label)}
    found = {}
    for bench in runs.benchmark.unique():
        rows = runs[runs.benchmark == bench]
        recorded = rows[rows.origin_reference.notna()] if "origin_reference" in rows else rows.iloc[:0]
        ids = frozenset(recorded.run_id[recorded.origin_reference.astype(bool)])
        label = next((lbl for lbl in recorded.get("origin_reference_label", ()) if lbl), "")
        try:
            sel = preset_selection(bench) if len(recorded) < len(rows) else None
        except SuiteError:
            sel = None
        if sel is not None and sel.reference_label:
            ids, label = ids | (sel.reference_ids - set(recorded.run_id)), label or sel.reference_label
        if label:
            found[bench] = (ids, label)
    return found


def build_report(store: ResultsStore, out: Path, benchmark: str | None = None, all_runs: bool = False,
                 imports: Sequence[str] = ()) -> list[Path]:
    """Write `out/leaderboard.md`, `out/index.html`, `out/figures/*.png` and `out/report.json` (the manifest a summary
    page reads, `reports.summary`) for every benchmark in the store (or one).

    :param benchmark: only this benchmark; when it names a loadable preset (a shipped name or a .toml path), only the
        runs of the preset's current expansion, unless `all_runs` (the others then labelled "not in preset")
    :param imports: the `--import` modules the build needed, written into the regenerate command
    :return: the written paths: the markdown, the HTML, then every figure
    :raises DeclaredFigureFailed: once everything is written, where a figure an env declares could not be drawn (its
        env section shows the error)
    """
    t0 = time.perf_counter()
    out = Path(out)
    selection = preset_selection(benchmark) if benchmark else None
    name = selection.benchmark if selection else benchmark
    only = selection.run_ids if selection and not all_runs else None
    runs, unreadable = runs_frame(store, name, only), store.unreadable(name)
    if runs.empty:
        left = f" ({len(unreadable)} unreadable: {unreadable[0][1]})" if unreadable else ""
        current = " among the preset's current runs (--all-runs shows the others)" if only is not None else ""
        raise SpecError(f"no readable runs in {store.root}" + (f" for benchmark `{name}`" if name else "") + current + left)
    iters = iterations_frame(store, name, only)
    if selection and all_runs:
        runs, iters = mark_stale(runs, selection.run_ids), mark_stale(iters, selection.run_ids)
    steps = total_env_steps(iters)
    runs = runs.assign(total_env_steps=runs.run_id.map(steps))
    runs = diagnostics_columns(store, runs.assign(smoke=_smoke(store, runs, benchmark if selection else None)), name)
    declared = _hypotheses(benchmark, selection, runs)
    verdicts = pd.concat([claims_frame(runs[runs.benchmark == b], declared.get(b, ())) for b in runs.benchmark.unique()],
                         ignore_index=True)
    board = leaderboard(runs)
    curves, rollouts = curves_frame(store, runs, name), rollouts_frame(store, runs, name)
    # no aggregate from envs without a target (convergence undefined) or from budget-limited smoke runs
    targeted = runs[~runs.env_id.isin(undefined_envs(runs)) & ~runs.smoke]
    references = _references(selection, runs)
    families = aggregate.family_frame(targeted)
    improvements = aggregate.improvement_frame(targeted, {b: ids for b, (ids, _) in references.items()})
    figdir, taken, sections, figures = out / "figures", set(), [], []
    for bench, bboard in board.groupby("benchmark", sort=True):
        envs = []
        bench_verdicts = verdicts[verdicts.benchmark == bench]
        order = _env_order(runs[runs.benchmark == bench], bench_verdicts)
        bench_verdicts = bench_verdicts.sort_values("env_id", key=lambda e: e.map(order.index), kind="stable")
        for env_id in order:
            sub = bboard[bboard.env_id == env_id]
            slug = _slug(f"{bench}-{env_id}", taken)
            figs, failed = _env_figures(bench, env_id, runs, iters, curves, rollouts, figdir, slug, list(sub.config),
                                        focus(sub))
            figures += figs
            table = Table(columns(sub), display_rows(sub)).without_empty_columns()
            env_runs = runs[(runs.benchmark == bench) & (runs.env_id == env_id)]
            envs.append(EnvSection(env_id, slug, table, figs, notes=_smoke_note(env_runs) + env_notes(env_runs),
                                   smoke=bool(env_runs.smoke.all()), failed_figures=failed))
        prov = benchmark_provenance(store, bench, only)  # the runs shown; the rest counted
        sections.append(BenchmarkSection(
            name=bench, anchor=_slug(f"benchmark-{bench}", taken),
            provenance=provenance_lines(prov) + _benchmark_notes(runs[runs.benchmark == bench], selection),
            run_commits=prov["commits"],
            envs=envs,
            families=Table(aggregate.FAMILY_COLUMNS, aggregate.family_rows(families[families.benchmark == bench]
                                                                        if len(families) else families)),
            improvements=Table(aggregate.IMPROVEMENT_COLUMNS,
                               aggregate.improvement_rows(improvements[improvements.benchmark == bench]
                                                          if len(improvements) else improvements)),
            claims=_claims_table(bench_verdicts), hypotheses=len(declared.get(bench, ())),
            reference=references.get(bench, (frozenset(), ""))[1]))
    me = report_provenance()
    flags = (["--benchmark", benchmark] if benchmark else []) + (["--all-runs"] if all_runs else [])
    modules = [arg for module in imports for arg in ("--import", module)]
    command = shlex.join(["icrl-bench", *modules, "report", str(store.root), "--out", str(out), *flags])  # safe to paste
    built = [("built", f"{me['date']} by: {command} (icrl-bench {me['icrl_bench']}, "
                       f"commit {me['commit']}) in {time.perf_counter() - t0:.1f} s"),
             ("regenerate", "never edit by hand: rerun the command above on the same results store")]
    built += [("left out", f"unreadable run {run.path.relative_to(store.root)}: {problem}") for run, problem in unreadable]
    failed = [f"{b.name} {e.env_id} {name}: {error}" for b in sections for e in b.envs for name, error in e.failed_figures]
    built += [("figures failed", f"{len(failed)} declared figures could not be drawn; each env section shows its error")
              ] if failed else []
    report = Report("icrl-bench leaderboard", built, method(_distinct(declared)), sections)
    md, page, data = out / "leaderboard.md", out / "index.html", out / MANIFEST
    atomic_write(md, markdown(report, out))
    atomic_write(page, html_page(report, out))
    atomic_write(data, json.dumps(manifest(report, verdicts, {**me, "command": command}), indent=1, allow_nan=False) + "\n")
    for path in (md, page, data):
        path.chmod(0o644)  # atomic_write's temporary file is private; a report is meant to be shared
    if failed:
        raise DeclaredFigureFailed(f"report written to {out}, but {len(failed)} declared figures failed: " + "; ".join(failed))
    return [md, page, *(f.path for f in figures)]
