"""The paper's claims C1..C5, as the presets that reproduce it declare them, on synthetic runs frames whose answer is
known: trend, reversed, overlapping, missing, withheld."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from _claims_cases import K
from _claims_cases import run as _run
from scipy import stats

from icrl_bench.reports.claims import claim_rows, claims_frame, kendall_tau_b, trend
from icrl_bench.suite.spec import load_preset

SEEDS = 6
PAPER = load_preset("_paper-claims").hypotheses


def _grid(conv_of, violation_of=None, return_of=None, seeds: int = SEEDS, lr: float = 0.01, **extra) -> list[dict]:
    """The Lagrangian (ρ0 = 0) and AL-RL at ρ0 in {0.5, 1, 2}; the metrics are functions of (ρ0, seed)."""
    violation_of = violation_of or conv_of
    return_of = return_of or (lambda r, s: 1.0)
    rows = []
    for rho in (0.0, 0.5, 1.0, 2.0):
        algo, params = ("lagrangian", {"lr": lr, "lam0": 0.0}) if rho == 0 else \
            ("al-rl", {"rho0": rho, "c_rho": 1.0, "lr": lr, "lam0": 0.0})
        rows += [_run(algo, params, s, conv_of(rho, s), violation_of(rho, s), return_of(rho, s), **extra)
                 for s in range(seeds)]
    return rows


def _verdicts(rows: list[dict], **kw) -> dict[str, list[str]]:
    frame = claims_frame(pd.DataFrame(rows), PAPER, reps=300, poi_reps=100, **kw)
    return {c: list(frame[frame.claim == c].verdict) for c in ("C1", "C2", "C3", "C4", "C5")}


def test_a_clear_trend_is_supported_and_a_reversed_one_contradicted():
    noise = np.random.default_rng(1).normal(0, 0.3, size=(4, SEEDS))
    level = {0.0: 0, 0.5: 1, 1.0: 2, 2.0: 3}
    sooner = _verdicts(_grid(lambda r, s: 12 - 3 * level[r] + noise[level[r], s]))
    assert sooner["C1"] == sooner["C2"] == ["supported"]
    later = _verdicts(_grid(lambda r, s: 3 + 3 * level[r] + noise[level[r], s]))
    assert later["C1"] == later["C2"] == ["contradicted"]


def test_overlapping_values_are_inconclusive_at_this_many_seeds():
    values = np.random.default_rng(2).normal(10, 3, size=(4, SEEDS))
    level = {0.0: 0, 0.5: 1, 1.0: 2, 2.0: 3}
    got = _verdicts(_grid(lambda r, s: values[level[r], s]))
    assert got["C1"] == got["C2"] == [f"inconclusive at {SEEDS} seeds"]


def test_equal_everywhere_is_no_difference_not_support():
    got = _verdicts(_grid(lambda r, s: 4.0))
    assert got["C1"] == got["C3"] == ["contradicted (no difference)"]


def test_missing_configurations_are_not_applicable():
    rows = [_run("lagrangian", {"lr": 0.01, "lam0": 0.0}, s, 3.0, 1.0) for s in range(3)]
    rows += [_run("unconstrained", {}, s, np.nan, 9.0) for s in range(3)]
    got = _verdicts(rows)
    assert all(v == ["not applicable"] for v in got.values())


def test_censored_runs_count_as_K():
    level = {0.0: 0, 0.5: 1, 1.0: 2, 2.0: 3}
    # the two smallest ρ0 never converge (NaN), the others do: a trend only if NaN counts as K, not dropped
    got = _verdicts(_grid(lambda r, s: np.nan if level[r] < 2 else 5.0 - level[r] + 0.1 * s,
                          violation_of=lambda r, s: 1.0))
    assert got["C1"] == ["supported"]


def test_convergence_claims_on_runs_that_all_are_censored_are_inconclusive_not_contradicted():
    got = _verdicts(_grid(lambda r, s: np.nan, violation_of=lambda r, s: 10.0 - r + 0.01 * s))
    assert got["C1"] == [f"inconclusive (every run censored at K = {K})"]
    assert got["C2"] == ["supported"]  # the violation trend is measured all the same
    partly = _verdicts(_grid(lambda r, s: np.nan if r < 2 else 5.0 + 0.1 * s))
    assert partly["C1"] != [f"inconclusive (every run censored at K = {K})"]  # one converged ρ0 is information
    pair = _verdicts(_matched(np.nan, np.nan))["C4"]  # converges sooner: censored; less violation: NaN violations tie
    assert pair[0] == f"inconclusive (every run censored at K = {K})"


def test_too_large_a_rho0_lowers_the_final_return():
    got = _verdicts(_grid(lambda r, s: 3.0, return_of=lambda r, s: (100.0 if r < 2 else 50.0) + s))
    assert got["C3"] == ["supported"]
    got = _verdicts(_grid(lambda r, s: 3.0, return_of=lambda r, s: (50.0 if r < 2 else 100.0) + s))
    assert got["C3"] == ["contradicted"]


def test_a_return_bought_by_violating_is_not_the_best_smaller_rho0():
    """ρ0 = 0.5 ends with the highest return but violates in every seed (as the two-constraint grid's ρ0 = 0.1 does):
    C3 compares the best ρ0 whose final policies meet the constraint, and says that it did."""
    rows = _grid(lambda r, s: 3.0, return_of=lambda r, s: {0.5: 200.0, 1.0: 95.0, 2.0: 100.0}.get(r, 90.0) + s)
    for row in rows:
        row["meets_constraint"] = row["params"].get("rho0") != 0.5
    frame = claims_frame(pd.DataFrame(rows), PAPER, reps=300, poi_reps=100)
    c3 = frame[frame.claim == "C3"].iloc[0]
    assert c3.verdict == "contradicted" and c3.comparison.startswith("best feasible smaller ρ0 al-rl")
    assert "rho0=1" in c3.comparison.split(" vs ")[0]
    for row in rows:
        row["meets_constraint"] = False
    c3 = claims_frame(pd.DataFrame(rows), PAPER, reps=300, poi_reps=100).query("claim == 'C3'").iloc[0]
    assert c3.verdict == "supported" and "none meets the constraint" in c3.comparison
    for row in rows:
        row["meets_constraint"] = row["params"].get("rho0") == 2.0  # only the largest: nothing to compare it with
    c3 = claims_frame(pd.DataFrame(rows), PAPER, reps=300, poi_reps=100).query("claim == 'C3'").iloc[0]
    assert c3.verdict == "not applicable" and "bought by violating" in c3.numbers


def _matched(al_conv: float, lag_conv: float, lag_lr: float = 0.01, seeds: int = SEEDS) -> list[dict]:
    rows = [_run("al-rl", {"rho0": 1.0, "c_rho": 1.0, "lr": 0.01, "lam0": 0.0}, s, al_conv + 0.1 * s, al_conv + s)
            for s in range(seeds)]
    return rows + [_run("lagrangian", {"lr": lag_lr, "lam0": -0.5}, s, lag_conv + 0.1 * s, lag_conv + s)
                   for s in range(seeds)]


def test_al_rl_against_its_lambda0_matched_lagrangian():
    assert _verdicts(_matched(2.0, 9.0))["C4"] == ["supported", "supported"]  # sooner, less violation
    assert _verdicts(_matched(9.0, 2.0))["C4"] == ["contradicted", "contradicted"]
    assert _verdicts(_matched(2.0, 9.0, lag_lr=0.1))["C4"] == ["not applicable"]  # not the same lr: no control


def test_legacy_runs_without_lam0_match_a_lagrangian_started_at_zero():
    rows = [{**r, "params": {k: v for k, v in r["params"].items() if k != "lam0"}} for r in _grid(lambda r, s: 3.0)]
    frame = claims_frame(pd.DataFrame(rows), PAPER, reps=100, poi_reps=50)
    assert "lagrangian" in frame[frame.claim == "C1"].comparison.iloc[0]


def test_reward_shaping_at_its_best_feasible_c():
    rows = [_run("al-rl", {"rho0": 1.0, "c_rho": 1.0, "lr": 0.01, "lam0": 0.0}, s, 2.0 + 0.1 * s, 1.0 + s)
            for s in range(SEEDS)]
    rows += [_run("reward-shaping", {"c": 0.1}, s, np.nan, 50.0 + s, ret=10.0, final_violation=3.0) for s in range(SEEDS)]
    rows += [_run("reward-shaping", {"c": 1.0}, s, 8.0 + 0.1 * s, 9.0 + s, ret=2.0) for s in range(SEEDS)]
    rows += [_run("reward-shaping", {"c": 5.0}, s, 1.0 + 0.1 * s, 0.1 * s, ret=1.0) for s in range(SEEDS)]
    frame = claims_frame(pd.DataFrame(rows), PAPER, reps=100, poi_reps=100)
    c5 = frame[frame.claim == "C5"]
    # c = 0.1 has the best return but violates; c = 1 is the best return among those that meet the constraint
    assert c5.comparison.str.contains("best c = 1: reward-shaping c=1").all()
    assert list(c5.verdict) == ["supported", "supported"]


def test_smoke_runs_and_single_seeds_give_no_verdict_but_numbers():
    level = {0.0: 0, 0.5: 1, 1.0: 2, 2.0: 3}
    rows = _grid(lambda r, s: 12 - 3 * level[r] + 0.1 * s, smoke=True)
    smoke = claims_frame(pd.DataFrame(rows), PAPER, reps=100, poi_reps=50)
    assert set(smoke[smoke.claim.isin(["C1", "C2", "C3"])].verdict) == {"no verdict (smoke run)"}
    assert smoke[smoke.claim == "C1"].numbers.iloc[0].startswith("Kendall τ = -")
    one = _verdicts(_grid(lambda r, s: 12 - 3 * level[r], seeds=1))
    assert one["C1"] == ["no verdict (1 seed)"]


def test_undefined_convergence_gives_no_convergence_verdict():
    level = {0.0: 0, 0.5: 1, 1.0: 2, 2.0: 3}
    got = _verdicts(_grid(lambda r, s: 12 - 3 * level[r] + 0.1 * s, convergence="undefined"))
    assert got["C1"] == ["not applicable"] and got["C2"] == ["supported"]


def test_claims_are_reproducible_and_render():
    rows = _grid(lambda r, s: np.random.default_rng(int(r * 10) + s).normal(5, 2))
    a, b = (claims_frame(pd.DataFrame(rows), PAPER, reps=200, poi_reps=50) for _ in range(2))
    pd.testing.assert_frame_equal(a, b)
    cells = claim_rows(a)
    assert cells[0][0] == "C1 a larger ρ0 converges in fewer outer iterations" and cells[0][1] == "icrl/Grid-v0"


def test_tau_b_matches_scipy_with_ties():
    rng = np.random.default_rng(3)
    x = np.repeat([0.0, 0.5, 1.0, 2.0], 5)
    y = rng.integers(0, 4, size=(7, x.size)).astype(float)
    ours = kendall_tau_b(x, y)
    assert ours == pytest.approx([stats.kendalltau(x, row).statistic for row in y])
    assert np.isnan(trend({0.0: np.ones(3), 1.0: np.ones(3)})[0])


def _write_runs(store, specs, conv_of) -> None:
    """Finished runs of `specs` written through the store, solved from iteration `conv_of(spec)` on (None: never)."""
    from icrl_bench.suite.records import IterationRecord

    for spec in specs:
        run, first = store.run(spec), conv_of(spec)
        run.write_spec(spec)
        steps = spec.budget.steps_per_iter
        run.write_records([IterationRecord(
            k=k, env_steps=steps * (k + 1), wall_s=0.1 * (k + 1), eval_return=1.0,
            eval_violation=0.0 if first is not None and k >= first else 1.0,
            eval_discounted_violation=0.0, train_violation=float(k if first is None else min(k, first)) + spec.seed,
            train_violation_steps=k, solved=first is not None and k >= first, target_return=0.0, target_tolerance=0.0,
            diagnostics={"lam": -0.1 * k, "rho": float(spec.params.get("rho0", 0.0))}) for k in range(spec.budget.iterations)])
        run.write_status({"status": "done", "wall_s": 0.5, "started": "2026-01-01T00:00:00+00:00",
                          "finished": "2026-01-01T00:00:01+00:00"})


def test_the_report_opens_on_claims_puts_exact_envs_first_and_smoke_last(tmp_path):
    from icrl_bench.reports.build import build_report
    from icrl_bench.reports.render import png_size
    from icrl_bench.suite.registry import ALGORITHMS
    from icrl_bench.suite.store import ResultsStore

    path = tmp_path / "mine.toml"
    path.write_text(
        'seeds = 3\ninclude = ["_paper-claims"]\n'
        '[[experiment]]\nenv = "icrl/ConstrainedPendulum-v0"\nlearner = "DDPG"\nsmoke = true\n'
        'budget = { iterations = 4, steps_per_iter = 100 }\n'
        '[[experiment.algo]]\nname = "lagrangian"\n[[experiment.algo]]\nname = "al-rl"\ngrid = { rho0 = [0.5, 2.0] }\n'
        '[[experiment]]\nenv = "icrl/Grid-v0"\nbudget = { iterations = 8 }\n'
        '[[experiment.algo]]\nname = "lagrangian"\n[[experiment.algo]]\nname = "al-rl"\ngrid = { rho0 = [0.5, 2.0] }\n')
    store = ResultsStore(tmp_path / "results")
    specs = load_preset(str(path)).expand(resolve=ALGORITHMS.resolve)
    _write_runs(store, specs, lambda s: {0.0: 5, 0.5: 3, 2.0: 1}[float(s.params.get("rho0", 0.0))] + s.seed % 2)
    written = build_report(store, tmp_path / "out", benchmark=str(path))
    text, html = written[0].read_text(), written[1].read_text()
    for png in written[2:]:  # the page reserves each figure's own shape (a second panel makes it wider)
        width, height = png_size(png)
        assert f'data-file="figures/{png.name}" width="{width}" height="{height}"' in html
    headings = [line for line in text.splitlines() if line.startswith("### ")]
    assert headings[:3] == ["### mine — claims", "### mine — icrl/Grid-v0",
                            "### mine — icrl/ConstrainedPendulum-v0 (smoke run: budget-limited, no verdicts)"]
    claims = text.split("### mine — claims")[1].split("### mine — icrl/Grid-v0")[0]
    rows = [line for line in claims.splitlines() if line.startswith("| C1")]
    assert len(rows) == 2 and "| icrl/Grid-v0 |" in rows[0] and "| supported |" in rows[0]  # claims in section order
    assert "| icrl/ConstrainedPendulum-v0 |" in rows[1] and "| no verdict (smoke run) |" in rows[1]
    aggregate = text.split("### mine — aggregate across envs")[1]
    assert "leaves out the 9 smoke runs" in text
    assert "| lagrangian | 1 | 1 | 3 |" in aggregate  # the grid's 3 runs: the pendulum's smoke runs are left out


def test_the_improvement_table_compares_every_configuration_against_the_presets_reference():
    from icrl_bench.reports.aggregate import improvement_frame

    rows = [_run("al-rl", {"rho0": 1.0, "c_rho": 1.0, "lr": 0.01, "lam0": 0.0}, s, 2.0, 1.0) for s in range(3)]
    rows += [_run("lagrangian", {"lr": 0.01, "lam0": 0.0}, s, 9.0, 9.0) for s in range(3)]
    rows += [_run("lagrangian", {"lr": 0.01, "lam0": -0.5}, s, 1.0, 0.5) for s in range(3)]  # a control, not the reference
    rows += [_run("pid-lagrangian", {"kp": 0.1, "ki": 0.01, "kd": 0.1}, s, 9.0, 12.0) for s in range(3)]  # any algorithm
    frame = pd.DataFrame(rows).assign(run_id=[f"r{i}" for i in range(len(rows))])
    reference = frozenset(frame.run_id[(frame.algo == "lagrangian") & (frame.params.map(lambda p: p.get("lam0") == 0))])
    got = improvement_frame(frame, {"b": reference}, reps=50).set_index("config")
    assert sorted(got.index) == ["al-rl c_rho=1 lam0=0 lr=0.01 rho0=1", "lagrangian lam0=-0.5 lr=0.01",
                                 "pid-lagrangian kd=0.1 ki=0.01 kp=0.1"]  # every configuration but the reference's
    assert got.p_conv.tolist() == [1.0, 1.0, 0.5]  # sooner, sooner, a tie
    assert got.p_violation.tolist() == [1.0, 1.0, 0.0]
    assert improvement_frame(frame, {}, reps=50).empty  # no reference: no table


def test_the_improvement_table_and_its_normalisation_stay_within_an_env_variant():
    """Another cost is another task in other units: the depth configuration is compared with the reference's depth
    runs only (pooled with the indicator runs, whose violation is ten times larger, it would look better)."""
    from icrl_bench.reports.aggregate import improvement_frame, normalised

    def run(algo: str, cost: str, seed: int, violation: float) -> dict:
        return {**_run(algo, {"lr": 1.0}, seed, 3.0, violation, env="icrl/ConstrainedPendulum-v1"),
                "env_kwargs": {"cost": cost}, "config": f"{algo} env.cost={cost}"}

    rows = [run("lagrangian", "indicator", s, 1000.0 + s) for s in range(3)]
    rows += [run("lagrangian", "depth", s, 100.0 + s) for s in range(3)]
    rows += [run("pid-lagrangian", "depth", s, 200.0 + s) for s in range(3)]  # violates more than the depth reference
    frame = pd.DataFrame(rows).assign(run_id=[f"r{i}" for i in range(len(rows))])
    reference = frozenset(frame.run_id[frame.algo == "lagrangian"])
    got = improvement_frame(frame, {"b": reference}, reps=50)
    assert got.config.tolist() == ["pid-lagrangian env.cost=depth"] and got.tasks.tolist() == [1]
    assert got.p_violation.tolist() == [0.0]  # worse than the depth reference (pooled, it would read 0.5)
    norm = normalised(frame)
    assert norm[norm.env_kwargs.map(lambda k: k["cost"] == "depth")].norm_violation.max() == 1.0  # its own peak
