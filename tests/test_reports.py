"""Reports on hand-made stores written through the real store API: leaderboard frame, censoring, rank, escaping, files."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from icrl_bench.reports import stats
from icrl_bench.reports.build import DeclaredFigureFailed, build_report
from icrl_bench.reports.leaderboard import display_rows, leaderboard
from icrl_bench.suite.records import IterationRecord
from icrl_bench.suite.spec import Budget, RunSpec
from icrl_bench.suite.store import ResultsStore
from icrl_bench.suite.tables import runs_frame

K = 4


def _record(k: int, solved: bool, violation: float, ret: float, steps: int = 0,
            target: tuple[float, float] = (-3.0, 0.5)) -> IterationRecord:
    return IterationRecord(k=k, env_steps=steps * (k + 1), wall_s=0.01 * (k + 1), eval_return=ret,
                           eval_violation=violation, eval_discounted_violation=violation, train_violation=float(k),
                           train_violation_steps=k, solved=solved, target_return=target[0], target_tolerance=target[1],
                           diagnostics={"lam": -0.1 * k, "rho": 1.0})


def add_run(store: ResultsStore, algo: str, params: dict, seed: int, solved: list[bool], final_violation: float = 0.0,
            final_return: float = -2.0, steps_per_iter: int = 0, env_id: str = "icrl/Grid-v0", benchmark: str = "hand",
            curve: bool = False, target: tuple[float, float] = (-3.0, 0.5), **spec_fields) -> RunSpec:
    """One finished run: `solved[k]` per iteration, the last iterate with the given return and violation."""
    spec = RunSpec(benchmark, algo, params, env_id, seed, Budget(len(solved), steps_per_iter),
                   **{"learner": "policy-iteration", **spec_fields})
    return write_run(store, spec, solved, final_violation, final_return, curve, target)


def write_run(store: ResultsStore, spec: RunSpec, solved: list[bool], final_violation: float = 0.0,
              final_return: float = -2.0, curve: bool = False, target: tuple[float, float] = (-3.0, 0.5)) -> RunSpec:
    """`spec` as a finished run with hand-made records (see `add_run`)."""
    seed, steps_per_iter = spec.seed, spec.budget.steps_per_iter
    run = store.run(spec)
    run.write_spec(spec)
    n = len(solved)
    run.write_records([_record(k, s, final_violation if k == n - 1 else 1.0, final_return + (n - 1 - k) * 0.1 * (seed + 1),
                               steps_per_iter, target) for k, s in enumerate(solved)])
    if curve:
        run.write_curve([{"k": k, "env_steps": steps_per_iter * k + j * steps_per_iter // 4,
                          "eval_return": math.sin(k + j / 4) + 0.1 * seed, "eval_violation": 1.0 / (1 + k + j / 4)}
                         for k in range(n) for j in range(4)])
    run.write_status({"status": "done", "wall_s": 0.5, "started": "2026-01-01T00:00:00+00:00",
                      "finished": "2026-01-01T00:00:01+00:00",
                      "provenance": {"commit": "abc123", "dirty": False, "icrl_bench": "0.1.0", "python": "3.11.7",
                                     "libraries": {"numpy": "2.4.6"}, "machine": {"cpu": "test cpu", "cores": 2}}})
    return spec


@pytest.fixture
def store(tmp_path: Path) -> ResultsStore:
    """Three configurations over three seeds: fast and feasible, slow and feasible, never converging and infeasible."""
    s = ResultsStore(tmp_path / "results")
    for seed in range(3):
        add_run(s, "lagrangian", {"lr": 0.01}, seed, [False, False, True, True])
        add_run(s, "al-rl", {"rho0": 1.0}, seed, [False, True, True, True])
        add_run(s, "reward-shaping", {"c": 0.1}, seed, [False] * K, final_violation=8.0, final_return=-0.1)
    return s


def test_leaderboard_ranks_feasible_first_then_by_convergence(store: ResultsStore) -> None:
    board = leaderboard(runs_frame(store), reps=200)
    assert list(board.config) == ["al-rl", "lagrangian", "reward-shaping"]  # nothing varies: no parameter shown
    assert list(board["rank"]) == [1, 2, 3]
    assert list(board.feasible) == [True, True, False]
    al = board.iloc[0]
    assert (al.conv_median, al.conv_iqm, al.seeds, al.censored) == (1.0, 1.0, 3, 0)
    assert al.train_violation_mean == pytest.approx(3.0)  # train_violation of the last record, k = 3


def test_among_configurations_that_miss_the_constraint_the_one_closer_to_it_ranks_first(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "results")
    for seed in range(3):  # both never solved; the unconstrained one has the higher return and violates more
        add_run(s, "unconstrained", {}, seed, [False] * K, final_violation=8.0, final_return=-0.1)
        add_run(s, "lagrangian", {"lr": 0.01}, seed, [False] * K, final_violation=2.0, final_return=-5.0)
    board = leaderboard(runs_frame(s), reps=200)
    assert list(board.config) == ["lagrangian", "unconstrained"] and not board.feasible.any()


def test_ranks_restart_for_each_env_variant_whose_violation_is_another_measure(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "results")
    for seed in range(2):
        for cost, violation in (("indicator", 5.0), ("depth", 0.5)):
            for algo, scale in (("lagrangian", 1.0), ("unconstrained", 2.0)):
                add_run(s, algo, {}, seed, [False] * K, final_violation=violation * scale, env_kwargs={"cost": cost})
    board = leaderboard(runs_frame(s), reps=100)
    ranked = list(zip(board.config, board["rank"], strict=True))
    assert ranked == [("lagrangian env.cost=depth", 1), ("unconstrained env.cost=depth", 2),
                      ("lagrangian env.cost=indicator", 1), ("unconstrained env.cost=indicator", 2)]


def test_censored_runs_are_counted_and_shown_as_greater_than(store: ResultsStore) -> None:
    board = leaderboard(runs_frame(store), reps=200)
    rs = board[board.algo == "reward-shaping"].iloc[0]
    assert rs.seeds == 3 and rs.censored == 3 and rs.conv_median == K  # counted as K, not dropped
    cells = dict(zip(["rank", "config", "seeds", "median", "iqm"], display_rows(board)[2][:5], strict=True))
    assert cells["median"] == cells["iqm"] == f"> {K - 1}"
    assert cells["seeds"] == "3 (3 censored)"


def test_bootstrap_intervals_are_seeded_and_leave_the_global_generator_alone() -> None:
    np.random.seed(123)
    before = np.random.get_state()[1].copy()
    a = stats.seed_statistics({"x": [1, 2, 3, 10, 10]}, {"x": ["median", "iqm", "mean"]}, reps=300)
    b = stats.seed_statistics({"x": [1, 2, 3, 10, 10]}, {"x": ["median", "iqm", "mean"]}, reps=300)
    assert a == b
    assert (np.random.get_state()[1] == before).all()
    assert a["x_median"][0] == 3.0 and a["x_mean"][0] == pytest.approx(5.2)
    assert a["x_iqm"][0] == pytest.approx(5.0)  # middle 50 % of [1, 2, 3, 10, 10]: 25 % trimmed mean
    lo, hi = a["x_mean"][1]
    assert 1.0 <= lo < 5.2 < hi <= 10.0
    assert stats.seed_statistics({"x": [4, 4, 4]}, {"x": ["iqm"]})["x_iqm"] == (4.0, (4.0, 4.0))


def test_probability_of_improvement_matches_the_hand_count() -> None:
    # X beats Y in 8 of 9 pairs (3 > 2.5 loses only to nothing; 1 < 2.5, 1 < 2 ...): count by hand
    x, y = [3.0, 4.0, 1.0], [0.0, 0.5, 2.0]
    expected = sum(a > b for a in x for b in y) / 9
    point, (lo, hi) = stats.probability_of_improvement({"m": [(x, y)]}, reps=100)["m"]
    assert point == pytest.approx(expected) and lo <= point <= hi


def test_report_writes_markdown_html_and_figures(store: ResultsStore, tmp_path: Path) -> None:
    out = tmp_path / "site"
    written = build_report(store, out)
    md, page, figures = written[0], written[1], written[2:]
    assert md == out / "leaderboard.md" and page == out / "index.html"
    assert figures and all(p.exists() and p.suffix == ".png" and p.parent == out / "figures" for p in figures)
    text, html = md.read_text(), page.read_text()
    assert "| 1 | al-rl |" in text and f"> {K - 1}" in text and "How these numbers were computed" in text
    for p in figures:
        assert f"figures/{p.name}" in text and f'data-file="figures/{p.name}"' in html
    assert html.count('src="data:image/png;base64,') == len(figures)
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", html)  # offline: nothing fetched from elsewhere
    assert "abc123" in text and "test cpu" in html  # provenance header
    assert 'name="viewport"' in html


LAZY = ("rliable", "arch", "statsmodels", "matplotlib", "seaborn")
_BUILD = ("import sys; from icrl_bench.reports.build import build_report; from icrl_bench.suite.store import ResultsStore; "
          "build_report(ResultsStore(sys.argv[1]), sys.argv[2]); print(' '.join(m for m in sys.argv[3:] if m in sys.modules))")


def test_a_report_imports_no_rliable_and_a_rebuild_with_unchanged_figures_no_matplotlib(store: ResultsStore,
                                                                                      tmp_path: Path) -> None:
    def imported() -> list[str]:
        done = subprocess.run([sys.executable, "-c", _BUILD, str(store.root), str(tmp_path / "site"), *LAZY],
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        return done.stdout.split()

    first = imported()  # reports.stats needs no rliable; figures drawn (seaborn imports statsmodels)
    assert "matplotlib" in first and "rliable" not in first and "arch" not in first
    assert imported() == []  # the same runs: every figure fresh beside its data digest


def test_names_from_results_are_escaped(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "r")
    evil = "<script>alert(1)</script>"
    for seed in range(2):
        add_run(s, evil, {"note": "a|b & <i>"}, seed, [False, True, True])
        add_run(s, evil, {"note": "plain"}, seed, [True, True, True])
    md, page = build_report(s, tmp_path / "out")[:2]
    html = page.read_text()
    assert "<script" not in html and "<i>" not in html
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in html
    text = md.read_text()
    assert "<script" not in text and "&lt;script>alert(1)&lt;/script>" in text
    assert r"a\|b &amp; &lt;i>" in text  # a pipe would split the markdown cell


def test_deep_learner_store_gets_step_figures_and_steps_columns(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "r")
    for seed in range(3):
        add_run(s, "al-rl", {"rho0": 0.5}, seed, [False, True, True, True], steps_per_iter=1000, curve=True,
                env_id="icrl/Pendulum-v0", benchmark="deep")
        add_run(s, "lagrangian", {}, seed, [False] * 4, steps_per_iter=1000, curve=True, env_id="icrl/Pendulum-v0",
                benchmark="deep")
    written = build_report(s, tmp_path / "out")
    names = {p.name for p in written[2:]}
    assert {"deep-icrl-pendulum-v0_return_steps.png", "deep-icrl-pendulum-v0_violation_steps.png"} <= names
    text = written[0].read_text()
    assert "time to conv. median (s)" in text
    assert r"conv. steps median \[95% CI\]" in text  # brackets escaped: they render as text on a code-hosting site
    assert "| 1 | al-rl | 3 | 1.0 | 1.0 | 2,000 | 2,000 |" in text
    assert "| 2 | lagrangian | 3 (3 censored) | > 3 | > 3 | > 4,000 | > 4,000 |" in text  # counted past their 4,000 steps
    # a benchmark of no preset names no reference, so nothing is compared against one (tests/test_claims.py: the table)
    assert "The preset names no \\`reference\\`, so no configuration is compared against one." in text


def test_solved_only_at_the_last_iteration_is_unconfirmed_and_censored_in_steps(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "r")
    for seed, solved in enumerate([[False, False, False, True], [False, False, False, True], [False] * 4]):
        add_run(s, "al-rl", {"rho0": 0.5}, seed, solved, steps_per_iter=1000, env_id="icrl/Pendulum-v0", benchmark="deep")
    board = leaderboard(runs_frame(s).assign(total_env_steps=4000), reps=200)
    row = dict(zip(["rank", "config", "seeds", "median", "iqm", "steps median"], display_rows(board)[0][:6], strict=True))
    assert row["seeds"] == "3 (1 censored, 2 unconfirmed)"  # one solved evaluation confirms nothing
    assert row["median"] == f"> {K - 1}" and row["steps median"] == "> 4,000"


def _cells(board, row: int = 0) -> dict[str, str]:
    """One leaderboard row's cells by column name."""
    from icrl_bench.reports.leaderboard import columns

    return dict(zip(columns(board), display_rows(board)[row], strict=True))


def test_a_statistic_over_censored_runs_is_shown_as_a_lower_bound_and_an_iqm_of_three_seeds_as_a_mean(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "r")
    for seed, solved in enumerate([[False, True, True, True], [False, False, True, True], [False] * 4]):
        add_run(s, "al-rl", {"rho0": 0.5}, seed, solved)
    board = leaderboard(runs_frame(s), reps=200)
    cells = _cells(board)
    assert "conv. iter mean [95% CI]" in cells and not any("IQM" in c for c in cells)  # 3 seeds: nothing trimmed
    assert cells["conv. iter median [95% CI]"].startswith("2.0 ")  # the middle run converged: exact
    assert cells["conv. iter mean [95% CI]"].startswith("≥ 2.3 ")  # (1 + 2 + 4) / 3 counts the censored run as K
    assert cells["seeds"] == "3 (1 censored)"


def test_the_iqm_column_keeps_its_name_with_four_seeds(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "r")
    for seed in range(4):
        add_run(s, "al-rl", {"rho0": 0.5}, seed, [False, True, True, True])
    cells = _cells(leaderboard(runs_frame(s), reps=200))
    assert cells["conv. iter IQM [95% CI]"] == "1.0"


def test_meets_constraint_and_the_env_target_come_from_the_persisted_target(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "r")
    for seed in range(2):  # the grid's live target tolerates no violation; these runs persisted a tolerance of 0.5
        add_run(s, "al-rl", {"rho0": 0.5}, seed, [False, True, True], final_violation=0.3, target=(-3.0, 0.5))
    board = leaderboard(runs_frame(s), reps=200)
    assert _cells(board)["meets constraint"] == "yes"
    text = build_report(s, tmp_path / "out")[0].read_text()
    assert "- **target**: return ≥ -3, violation ≤ 0.5\n" in text
    assert "- **final return**: policy-iteration: discounted value" in text


def test_an_env_without_a_target_has_undefined_convergence_and_leaves_the_aggregates(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "r")
    nan = (math.nan, math.nan)
    for seed in range(2):
        add_run(s, "al-rl", {"rho0": 0.5}, seed, [False] * K, target=nan)
        add_run(s, "lagrangian", {}, seed, [False] * K, target=nan)
    board = leaderboard(runs_frame(s), reps=200)
    cells = _cells(board)
    assert cells["conv. iter median [95% CI]"] == "n/a" and cells["seeds"] == "2"  # not censored
    assert not board.convergence_defined.any() and (board.censored == 0).all()
    text = build_report(s, tmp_path / "out")[0].read_text()
    assert "- **target**: no target declared: convergence is undefined (n/a)" in text
    assert "- **aggregate**: leaves out icrl/Grid-v0: no target declared" in text
    assert "| al-rl | 1 | 0.50" not in text  # no 0.5 "tie" from runs that cannot converge


def _unfinished_run(store: ResultsStore, spec: RunSpec, status: dict) -> None:
    """`spec` in the store with no records: only its spec and `status` (a failed or a still running run)."""
    run = store.run(spec)
    run.write_spec(spec)
    run.write_status(status)


def _failed_run(store: ResultsStore, spec: RunSpec, error: str) -> None:
    _unfinished_run(store, spec, {"status": "failed", "error": error, "traceback": "Traceback ...", "wall_s": 0.1})


def test_a_configuration_whose_runs_all_failed_ranks_last_and_its_failures_are_listed(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "r")
    nan = (math.nan, math.nan)
    for seed in range(2):  # no target: convergence undefined, so only failure status and return can order the rows
        add_run(s, "lagrangian", {}, seed, [False] * K, target=nan, final_violation=0.0)
        _failed_run(s, RunSpec("hand", "al-rl", {"rho0": 0.5}, "icrl/Grid-v0", seed, Budget(K), learner="policy-iteration"),
                    "RuntimeError: the learner diverged\nmore detail")
    board = leaderboard(runs_frame(s), reps=200)
    assert list(board.algo) == ["lagrangian", "al-rl"] and bool(board.iloc[1].all_failed)
    assert _cells(board, 1)["seeds"] == "0, 2 failed"
    assert set(list(_cells(board, 1).values())[3:]) == {"—"}  # no statistic, not "meets constraint: no", "wall s: 0.0"
    text = build_report(s, tmp_path / "out")[0].read_text()
    assert text.count("- **failed run**: al-rl on icrl/Grid-v0, seed") == 2
    assert "RuntimeError: the learner diverged" in text and "more detail" not in text


def test_a_partial_store_says_in_the_table_which_runs_are_not_finished(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "r")
    running = [("lagrangian", {}, 2)] + [("al-rl", {"rho0": 0.5}, seed) for seed in range(3)]
    for seed in range(2):
        add_run(s, "lagrangian", {}, seed, [False, True, True])
    for algo, params, seed in running:  # lagrangian: 2 done, 1 still running; al-rl: all 3 running
        _unfinished_run(s, RunSpec("hand", algo, params, "icrl/Grid-v0", seed, Budget(3),
                                   learner="policy-iteration"), {"status": "running"})
    board = leaderboard(runs_frame(s), reps=200)
    assert _cells(board, 0)["seeds"] == "2, 1 unfinished"
    assert _cells(board, 1)["seeds"] == "0, 3 unfinished" and _cells(board, 1)["meets constraint"] == "—"


def test_a_preset_report_shows_only_its_current_configurations_unless_asked(tmp_path: Path) -> None:
    from icrl_bench.suite.registry import ALGORITHMS
    from icrl_bench.suite.spec import load_preset

    s = ResultsStore(tmp_path / "r")
    current = [spec for spec in load_preset("tabular").expand(resolve=ALGORITHMS.resolve) if spec.seed == 0][:2]
    for spec in current:
        write_run(s, spec, [False] * spec.budget.iterations)
    stale = RunSpec("tabular", "al-rl", ALGORITHMS.resolve("al-rl", {"rho0": 123.0}), "icrl/Grid-v0", 0, current[0].budget,
                    learner="policy-iteration")
    write_run(s, stale, [False] * stale.budget.iterations)
    text = build_report(s, tmp_path / "a", benchmark="tabular")[0].read_text()
    assert "| al-rl" not in text and current[0].algo in text
    n = len(load_preset("tabular").expand(resolve=ALGORITHMS.resolve))  # the preset's runs the store lacks are said
    assert f"- **not in the store**: {n - 2} of the preset's {n} runs (not run yet: icrl-bench plan tabular" in text
    text = build_report(s, tmp_path / "b", benchmark="tabular", all_runs=True, imports=["my_algos"])[0].read_text()
    assert "| al-rl (not in preset) |" in text and "- **not in preset**: 1 runs" in text
    assert "icrl-bench --import my\\_algos report" in text and "--benchmark tabular --all-runs" in text


def test_each_env_section_says_which_return_its_learners_report(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "r")
    for seed in range(2):  # one env, two learners: the exact solver's discounted value beside an SB3 episode return
        add_run(s, "al-rl", {"rho0": 0.5}, seed, [False, True, True])
        add_run(s, "al-rl", {"rho0": 0.5}, seed, [False, True, True], learner="PPO")
    text = build_report(s, tmp_path / "out")[0].read_text()
    assert ("- **final return**: PPO: undiscounted episode return Σ\\_t r\\_t, mean over 5 evaluation episodes "
            "(deterministic policy); policy-iteration: discounted value") in text
    assert "| al-rl learner=PPO |" in text and "| al-rl learner=policy-iteration |" in text


def test_a_preset_path_that_is_no_file_is_an_error_not_an_unfiltered_report(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "r")
    add_run(s, "al-rl", {"rho0": 0.5}, 0, [False, True, True])
    with pytest.raises(ValueError, match="does not exist"):
        build_report(s, tmp_path / "out", benchmark=str(tmp_path / "gone.toml"))


def test_runs_of_one_env_judged_by_different_targets_say_so(tmp_path: Path) -> None:
    s = ResultsStore(tmp_path / "r")
    add_run(s, "al-rl", {"rho0": 0.5}, 0, [False, True, True], target=(-3.0, 0.5))
    add_run(s, "al-rl", {"rho0": 0.5}, 1, [False, True, True], target=(-1.0, 0.0))  # the env's target changed since
    text = build_report(s, tmp_path / "out")[0].read_text()
    assert ("- **target**: return ≥ -3, violation ≤ 0.5 (al-rl); return ≥ -1, violation ≤ 0 (al-rl)"
            in text)


def test_a_preset_whose_reference_matches_none_of_its_runs_is_refused_as_run_refuses_it(
        finished: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from icrl_bench.suite.cli import main
    from icrl_bench.suite.errors import SpecError

    preset = tmp_path / "tiny.toml"  # the preset `finished` ran, its reference named since: a λ0 no run has
    preset.write_text('reference = { name = "lagrangian", params = { lam0 = 5.0 } }\n' + preset.read_text())
    with pytest.raises(SpecError, match=r"reference `lagrangian lam0=5` matches none of the preset's `lagrangian` runs"):
        build_report(ResultsStore(finished), tmp_path / "out", benchmark=str(preset))
    capsys.readouterr()
    assert main(["report", str(finished), "--benchmark", str(preset), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "matches none" in err and len(err.splitlines()) == 1 and not (tmp_path / "out").exists()
    assert main(["run", str(preset), "--results", str(tmp_path / "r"), "--quiet"]) == 2  # `run` says the same
    assert capsys.readouterr().err.strip().splitlines()[-1].endswith(err.split("matches none", 1)[1])


def test_the_header_counts_only_the_runs_shown_and_says_how_many_the_preset_left_out(tmp_path: Path) -> None:
    from icrl_bench.suite.registry import ALGORITHMS
    from icrl_bench.suite.spec import load_preset

    s = ResultsStore(tmp_path / "r")
    spec = load_preset("tabular").expand(resolve=ALGORITHMS.resolve)[0]
    write_run(s, spec, [False] * spec.budget.iterations)
    for rho0 in (123.0, 456.0):  # runs the preset does not name (any more)
        stale = RunSpec("tabular", "al-rl", ALGORITHMS.resolve("al-rl", {"rho0": rho0}), "icrl/Grid-v0", 7, spec.budget,
                        learner="policy-iteration")
        write_run(s, stale, [False] * stale.budget.iterations)
    text = build_report(s, tmp_path / "a", benchmark="tabular")[0].read_text()
    assert "- **runs**: 1 done\n" in text
    assert ("- **not shown**: 2 runs of benchmark tabular in the store are outside the preset's current runs (--all-runs "
            "shows them)") in text
    assert f"- **seeds**: 1 (seed {spec.seed})\n" in text  # the seeds of the runs shown, not the others' 7
    text = build_report(s, tmp_path / "b", benchmark="tabular", all_runs=True)[0].read_text()
    assert "- **runs**: 3 done\n" in text and "not shown" not in text
    assert f"- **seeds**: 2 (seeds {spec.seed}, 7)\n" in text


def test_the_header_says_seed_0_where_one_seed_ran_not_seeds_0(finished: Path, tmp_path: Path) -> None:
    text = build_report(ResultsStore(finished), tmp_path / "out")[0].read_text()
    assert "- **seeds**: 1 (seed 0)\n" in text and "- **seeds**: 0\n" not in text


def test_a_declared_figure_that_cannot_be_drawn_is_shown_in_its_section_and_fails_the_build(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from icrl_bench.suite.cli import main

    s = ResultsStore(tmp_path / "r")
    for seed in range(2):  # half-cheetah runs that kept no rollout of their final policy: its v_x(t) has nothing to draw
        add_run(s, "lagrangian", {}, seed, [False, True, True], steps_per_iter=100, env_id="icrl/ConstrainedHalfCheetah-v0")
    with pytest.raises(DeclaredFigureFailed, match=r"velocity_fig6: ValueError: no run of this env kept a rollout"):
        build_report(s, tmp_path / "out")
    md, html = (tmp_path / "out" / "leaderboard.md").read_text(), (tmp_path / "out" / "index.html").read_text()
    assert "**figure failed: velocity\\_fig6**: ValueError: no run of this env kept a rollout" in md  # written, and says so
    assert '<p class="failed" role="alert"><b>figure failed: velocity_fig6</b>: ValueError: no run' in html
    assert "- **figures failed**: 1 declared figures could not be drawn" in md
    assert "_return_steps.png" in md  # the figures every env gets are still drawn
    capsys.readouterr()
    assert main(["report", str(s.root), "--out", str(tmp_path / "cli")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "1 declared figures failed: hand icrl/ConstrainedHalfCheetah-v0 velocity_fig6" in err


LINEAR_PRESET = """seeds = 1
[[experiment]]
env = "icrl/LinearSystem-v0"
learner = "PPO"
budget = { iterations = 2, steps_per_iter = 500, eval_episodes = 1, eval_every = 500 }
learner_kwargs = { n_steps = 250, batch_size = 50, n_epochs = 1, policy_kwargs = { net_arch = [8] } }
  [[experiment.algo]]
  name = "lagrangian"
  params = { lr = 10.0 }
  [[experiment.algo]]
  name = "al-rl"
  params = { rho0 = 1.0, lr = 10.0 }
"""
"""The linear preset's PPO runs cut to 1,000 steps each: real runs that keep their final policy's rollout."""


@pytest.mark.slow
def test_the_linear_system_report_has_fig1_with_the_learned_policies(tmp_path: Path) -> None:
    from icrl_bench.suite.cli import main

    preset = tmp_path / "lin.toml"
    preset.write_text(LINEAR_PRESET)
    assert main(["run", str(preset), "--results", str(tmp_path / "r"), "--quiet"]) == 0
    written = build_report(ResultsStore(tmp_path / "r"), tmp_path / "out", benchmark=str(preset))
    (fig1,) = [p for p in written if p.name.endswith("_fig1.png")]
    text = written[0].read_text()
    assert "**Linear system: K\\*, K~ and the learned policies (paper Fig 1)**" in text and f"figures/{fig1.name}" in text
    assert "No rollout kept" not in text  # both configurations' final policies drawn beside K* and K~
    assert Image.open(fig1).size[0] >= 1200
