"""`icrl-bench report`: results store -> frames -> leaderboard.md, index.html and figures/*.png."""

from __future__ import annotations

import re
import shlex
import time
from pathlib import Path

import pandas as pd

from reports import aggregate
from reports.data import curves_frame, rollouts_frame, total_env_steps, violation_tolerances
from reports.figures import Figure, iteration_figures, linear_system_from_envs, step_figures, velocity_figure
from reports.leaderboard import COLUMNS, display_rows, leaderboard
from reports.provenance import benchmark_provenance, provenance_lines, report_provenance
from reports.render import BenchmarkSection, EnvSection, Report, Table, html_page, markdown
from reports.stats import POI_REPS, REPS, SEED
from suite.store import ResultsStore, atomic_write
from suite.tables import iterations_frame, runs_frame

METHOD = [
    ("rank", "within each benchmark and env: configurations whose final policies meet the constraint in every seed "
             "first, then by median and IQM convergence iteration, then by mean final return, then by training violation."),
    ("conv. iter", "the first outer iteration k from which every later evaluated policy is solved (return at the env's "
                   "target and violation within its tolerance). A run that is not solved for good by its last iteration "
                   "k = K-1 is censored: it is counted as K (never dropped), so a statistic that includes censored runs "
                   "is a lower bound, and one that reaches K is shown as \"> K-1\"."),
    ("conv. steps", "the env steps the learner had taken at its convergence iteration; a censored run counts as one "
                    "iteration past its total steps S (S + S/K, as a censored iteration counts as K), and a statistic "
                    "above S is shown as \"> S\". \"—\" for exact solvers, which take no env steps."),
    ("median, IQM, intervals", f"over seeds; IQM is the mean of the middle 50 % (rliable's aggregate_iqm). The 95 % "
                               f"intervals are rliable's stratified-bootstrap percentile intervals with {REPS:,} resamples, "
                               f"seeded ({SEED}), so the report is reproducible; with few seeds they are coarse."),
    ("train violation", "the cumulative violation during training: for an exact solver the accumulated violation "
                        "Σ_t E[Relu(g)] of every iterate π_k summed over k; for learners the sum of Relu(g) over every "
                        "env step taken. Mean over seeds and its bootstrap interval."),
    ("final return / violation", "the last iterate's return and accumulated violation Σ_t Relu(g) on the unshaped "
                                 "env, mean ± std (ddof 0) over seeds."),
    ("meets constraint", "the final violation is within the env's tolerance (its declared target; 0 otherwise) in "
                         "every seed."),
    ("time to conv. median (s)", "median over seeds of a run's wall-clock time (training and evaluation) up to the end "
                                 "of its convergence iteration; a censored run counts as never, and a median that lands on "
                                 "one is shown as \"> the longest run's wall time\"."),
    ("wall s", "the configuration's run wall-clock time summed over its seeds."),
    ("aggregate across envs", f"normalised convergence = convergence iteration / K (censored = 1); normalised training "
                              f"violation = training violation / the largest of any run on that env. IQM over every run "
                              f"of a family pooled over envs, bootstrap stratified by env ({REPS:,} resamples). "
                              f"Probability of improvement (rliable): P(X better than Y) on each env, the Mann-Whitney "
                              f"U statistic / (n_X n_Y), averaged over the envs where both ran, with X an AL-RL "
                              f"configuration and Y every Lagrangian run ({POI_REPS:,} resamples)."),
    ("figures", "lines are means over seeds and bands ± 1 std (as in the paper); PNGs are saved in figures/ beside "
                "this page and embedded in index.html."),
]


def _slug(text: str, taken: set[str]) -> str:
    """A filesystem- and anchor-safe name, unique among `taken`."""
    base = re.sub(r"[^A-Za-z0-9]+", "-", text).strip("-").lower() or "x"
    slug, n = base, 1
    while slug in taken:
        n += 1
        slug = f"{base}-{n}"
    taken.add(slug)
    return slug


def _env_figures(bench: str, env_id: str, iters: pd.DataFrame, curves: pd.DataFrame, rollouts: pd.DataFrame,
                 figdir: Path, prefix: str, order: list[str]) -> list[Figure]:
    it = iters[(iters.benchmark == bench) & (iters.env_id == env_id)]
    figs = iteration_figures(it, figdir, prefix, order)
    cv = curves[(curves.benchmark == bench) & (curves.env_id == env_id)] if len(curves) else curves
    figs += step_figures(cv if len(cv) else it, figdir, prefix, order)
    ro = rollouts[(rollouts.benchmark == bench) & (rollouts.env_id == env_id)] if len(rollouts) else rollouts
    if len(ro) and "x_velocity" in ro and ro["x_velocity"].notna().any():  # the half-cheetah's v_x(t), Fig 6
        ro = ro[ro["x_velocity"].notna()]
        limit = float(ro["limit"].dropna().iloc[0]) if "limit" in ro and ro["limit"].notna().any() else 1.0
        figs.append(velocity_figure(ro, limit, figdir / f"{prefix}_velocity.png", order))
    return figs


def build_report(store: ResultsStore, out: Path, benchmark: str | None = None) -> list[Path]:
    """Write `out/leaderboard.md`, `out/index.html` and `out/figures/*.png` for every benchmark in the store (or one).

    :return: the written paths: the markdown, the HTML, then every figure
    """
    t0 = time.perf_counter()
    out = Path(out)
    runs, unreadable = runs_frame(store, benchmark), store.unreadable(benchmark)
    if runs.empty:
        left = f" ({len(unreadable)} unreadable: {unreadable[0][1]})" if unreadable else ""
        raise ValueError(f"no readable runs in {store.root}" + (f" for benchmark `{benchmark}`" if benchmark else "") + left)
    iters = iterations_frame(store, benchmark)
    steps = total_env_steps(iters)
    runs = runs.assign(total_env_steps=runs.run_id.map(steps))
    board = leaderboard(runs, violation_tolerances(sorted(runs.env_id.unique())))
    curves, rollouts = curves_frame(store, runs, benchmark), rollouts_frame(store, runs, benchmark)
    families, improvements = aggregate.family_frame(runs), aggregate.improvement_frame(runs)
    figdir, taken, sections, figures = out / "figures", set(), [], []
    for bench, bboard in board.groupby("benchmark", sort=True):
        envs = []
        for env_id, sub in bboard.groupby("env_id", sort=True):
            slug = _slug(f"{bench}-{env_id}", taken)
            figs = _env_figures(bench, env_id, iters, curves, rollouts, figdir, slug, list(sub.config))
            figures += figs
            envs.append(EnvSection(env_id, slug, Table(COLUMNS, display_rows(sub)).without_empty_columns(), figs))
        extra = []
        if any("linear" in e.lower() for e in bboard.env_id.unique()):
            fig = linear_system_from_envs(figdir / f"{_slug(bench + '-linear-system', taken)}.png")
            extra += [fig] if fig else []
        figures += extra
        sections.append(BenchmarkSection(
            name=bench, anchor=_slug(f"benchmark-{bench}", taken),
            provenance=provenance_lines(benchmark_provenance(store, bench)), envs=envs,
            families=Table(aggregate.FAMILY_COLUMNS, aggregate.family_rows(families[families.benchmark == bench])),
            improvements=Table(aggregate.IMPROVEMENT_COLUMNS,
                               aggregate.improvement_rows(improvements[improvements.benchmark == bench]
                                                          if len(improvements) else improvements)),
            figures=extra))
    me = report_provenance()
    flags = ["--benchmark", benchmark] if benchmark else []
    command = shlex.join(["icrl-bench", "report", str(store.root), "--out", str(out), *flags])  # safe to paste
    built = [("built", f"{me['date']} by: {command} (icrl-bench {me['icrl_bench']}, "
                       f"commit {me['commit']}) in {time.perf_counter() - t0:.1f} s"),
             ("regenerate", "never edit by hand: rerun the command above on the same results store")]
    built += [("left out", f"unreadable run {run.path.relative_to(store.root)}: {problem}") for run, problem in unreadable]
    report = Report("icrl-bench leaderboard", built, METHOD, sections)
    md, page = out / "leaderboard.md", out / "index.html"
    atomic_write(md, markdown(report, out))
    atomic_write(page, html_page(report, out))
    for path in (md, page):
        path.chmod(0o644)  # atomic_write's temporary file is private; a report is meant to be shared
    return [md, page, *(f.path for f in figures)]
