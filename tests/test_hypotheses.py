"""Hypotheses as data (issue 25): the schema and its mistakes, the paper's C1..C5 declared by the presets that reproduce
it and judged exactly as the hard-coded claims were, a user's own hypothesis in a report, and what an inconclusive
verdict rules out (with the seeds that would decide it, on cases whose answer is known)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from statistics import NormalDist

import numpy as np
import pandas as pd
import pytest
from _claims_cases import CASES, COMPARED, POI_REPS, REPS

from icrl_bench.reports.build import build_report
from icrl_bench.reports.claims import claims_frame, rules_out, seeds_to_decide
from icrl_bench.reports.stats import probability_of_improvement
from icrl_bench.suite.cli import main
from icrl_bench.suite.hypotheses import METRICS, evaluate, parse_expression
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.runner import run_benchmark
from icrl_bench.suite.spec import PresetError, format_param, json_key, load_preset, preset_names
from icrl_bench.suite.store import ResultsStore
from icrl_bench.suite.tables import runs_frame

FROZEN = json.loads((Path(__file__).parent / "data" / "claims_c1_c5.json").read_text())
"""Today's claims rows, frozen by running the hard-coded `claims_frame` (commit b7a6260, before the claims became
data) on each case of tests/_claims_cases.py and on the tabular preset at 2 seeds (tests/data/claims_c1_c5.json)."""
PAPER = load_preset("_paper-claims").hypotheses
REPRODUCING = ("tabular", "tabular2", "linear", "pendulum", "car-following", "cheetah", "highway", "paper", "quick")
PER_STEP = load_preset("_per-step-baselines").hypotheses
RUNNING_PER_STEP = ("tabular", "tabular2", "quick", "linear", "pendulum", "car-following", "highway")
"""The presets that run IPO or state-wise multipliers beside AL-RL (quick through its include of tabular)."""


def _same_rows(got: pd.DataFrame, frozen: list[dict]) -> None:
    pd.testing.assert_frame_equal(got[COMPARED].reset_index(drop=True), pd.DataFrame(frozen, columns=COMPARED),
                                  check_dtype=False)


@pytest.mark.parametrize("case", sorted(CASES))
def test_the_declared_c1_to_c5_give_todays_rows_on_hand_made_frames(case: str) -> None:
    _same_rows(claims_frame(pd.DataFrame(CASES[case]()), PAPER, reps=REPS, poi_reps=POI_REPS), FROZEN[case])


def _labelled_as_frozen(runs: pd.DataFrame) -> pd.DataFrame:
    """The runs with the configuration labels the runs frame gave when the rows were frozen (the algorithm, rho0 and
    c_rho where it has them, and every parameter that varies among its configurations), so that the comparison is of
    the claims and not of how `suite.tables` labels configurations today."""
    varying = {algo: {k for k in set().union(*g.params) if len({json_key(p.get(k)) for p in g.params}) > 1}
               for algo, g in runs.groupby("algo")}
    shown = {algo: sorted(keys | {"rho0", "c_rho"}) for algo, keys in varying.items()}
    return runs.assign(config=[" ".join([r.algo, *(format_param(k, r.params[k]) for k in shown[r.algo] if k in r.params)])
                               for r in runs.itertuples()])


def test_the_declared_c1_to_c5_give_todays_rows_on_the_tabular_preset(tmp_path: Path) -> None:
    """Every configuration of the tabular preset (its λ0 controls and reward shaping too) at 2 seeds, the report's
    resamples: claim, comparison, verdict, numbers and interval as the hard-coded claims gave them."""
    store = ResultsStore(tmp_path)
    frozen_algos = ["lagrangian", "al-rl", "reward-shaping", "safety-layer"]  # the preset's algorithms when frozen
    specs = load_preset("tabular").expand(algos=frozen_algos, seeds=2, resolve=ALGORITHMS.resolve)
    assert run_benchmark(specs, store, quiet=True).ok
    frame = claims_frame(_labelled_as_frozen(runs_frame(store)), PAPER)
    _same_rows(frame, FROZEN["tabular store, 2 seeds"])
    assert set(frame.claim) == {"C1", "C2", "C3", "C4", "C5"} and len(frame) == 23


def test_the_presets_that_reproduce_the_paper_declare_c1_to_c5_and_the_others_none() -> None:
    assert [h.id for h in PAPER] == ["C1", "C2", "C3", "C4", "C5"]
    for name in preset_names():
        declared = (PAPER if name in REPRODUCING else ()) + (PER_STEP if name in RUNNING_PER_STEP else ())
        assert load_preset(name).hypotheses == declared, name
    assert "_paper-claims" not in preset_names()  # a fragment to include, not a preset to run
    assert PAPER[3].b is not None and dict(PAPER[3].b.match) == {"lam0": "lam0 - rho0 / 2"}


def _preset(tmp_path: Path, body: str, name: str = "mine") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(body)
    return path


GRID = """seeds = 3
[[experiment]]
env = "icrl/Grid-v0"
learner = "policy-iteration"
budget = { iterations = 6 }
  [[experiment.algo]]
  name = "reward-shaping"
  params = { c = 1.0 }
  [[experiment.algo]]
  name = "unconstrained"
"""
OWN = """
[[hypothesis]]
id = "H1"
says = "reward shaping at c = 1 violates less in training than unconstrained"
kind = "pairwise"
metrics = ["train_violation"]
a = { algo = "reward-shaping", params = { c = 1.0 } }
b = { algo = "unconstrained" }
"""


def test_every_mistake_of_every_hypothesis_is_said_at_once_one_line_each(tmp_path: Path) -> None:
    body = GRID.replace('env = "icrl/Grid-v0"', 'env = "icrl/Grid-v0"\nbudgett = 3') + OWN + """
[[hypothesis]]
id = "H2"
says = "bad"
kind = "trend"
metric = "speed"
direction = "down"
family = { algo = "al-rl", vary = "rho0", colour = "red", join = { algo = "lagrangian", level = "zero" } }
a = { algo = "al-rl" }

[[hypothesis]]
id = "H1"
says = 3
kind = "pairwise"
metrics = ["convergence", "convergence"]
a = { algo = "al-rl", match = { lam0 = "0" } }
b = { algo = "lagrangian", match = { lam0 = "__import__('os').system('x')", lr = "lr ** 2" }, pick = "best" }

[[hypothesis]]
id = "H4"
says = "a kind nobody knows"
kind = "trnd"
"""
    path = _preset(tmp_path, body)
    with pytest.raises(PresetError) as caught:
        load_preset(str(path))
    lines = str(caught.value).splitlines()
    at = f"preset file {path}, [[hypothesis]]"
    expected = [
        f"{at} 2 (`H2`): metric 'speed' is not one of convergence, train_violation, final_return.",
        f"{at} 2 (`H2`): `direction` = 'down' must be one of decreases, increases",
        f"{at} 2 (`H2`): `a` is not read by a trend hypothesis (it reads metric, direction, family)",
        f"{at} 2 (`H2`), `family`: unknown key `colour`. Valid: algo, join, params, symbol, vary.",
        f"{at} 2 (`H2`), `family`.join: `level` must be an integer or a number, got 'zero'",
        f"{at} 3 (`H1`): `says` must be a string, got 3",
        f"{at} 3 (`H1`): `metrics` must be a non-empty array of distinct metric names",
        f"{at} 3 (`H1`), `a`: `match` only for side `b` (matched to each a, or picked)",
        f"{at} 3 (`H1`), `b`: `pick` and `match`/`without` exclude each other: b is either picked among its "
        f"configurations or matched to each a",
        f"{at} 4 (`H4`): `kind` = 'trnd': Did you mean `trend`? Valid: trend, too-large, pairwise.",
    ]
    for line in expected:
        assert line in lines, line
    assert any(line.startswith(f"preset file {path}, [[experiment]] 1") and "budgett" in line for line in lines)
    assert any("`b`: match `lam0`: `__import__('os').system('x')` may hold only" in line for line in lines)
    assert any("`b`: match `lr`: `lr ** 2` may hold only" in line for line in lines)
    assert len(lines) == len(set(lines)) >= len(expected) + 3


def test_a_hypothesis_declared_twice_differently_is_a_mistake_and_a_shared_one_is_kept_once(tmp_path: Path) -> None:
    twice = load_preset(str(_preset(tmp_path, 'include = ["tabular", "_paper-claims"]\n')))
    assert twice.hypotheses == PAPER + PER_STEP  # tabular's own (C1..C5, B1, B2), C1..C5 again kept once
    clash = OWN.replace('"H1"', '"C4"')
    with pytest.raises(PresetError, match="hypothesis `C4` is declared twice, differently"):
        load_preset(str(_preset(tmp_path, 'include = ["_paper-claims"]\n' + GRID + clash, "clash")))
    with pytest.raises(PresetError, match="id `H1` is declared twice"):
        load_preset(str(_preset(tmp_path, GRID + OWN + OWN, "again")))


def test_a_match_rule_is_arithmetic_over_parameter_names_and_nothing_else() -> None:
    assert evaluate("lam0 - rho0 / 2", {"lam0": -1.0, "rho0": 3.0}) == -2.5
    assert evaluate("-(a + 2) * b", {"a": 1, "b": 0.5}) == -1.5
    for text in ("f(x)", "a.b", "a ** 2", "a < b", "True", "'s'", "[a]", "a if b else c", "lambda: 1"):
        with pytest.raises(ValueError):
            parse_expression(text)
    with pytest.raises(KeyError):
        evaluate("rho0 / 2", {})


def test_a_users_own_hypothesis_gets_its_verdict_in_the_report(tmp_path: Path) -> None:
    path = _preset(tmp_path, GRID + OWN)
    results = tmp_path / "results"
    assert main(["run", str(path), "--results", str(results), "--quiet"]) == 0
    text = build_report(ResultsStore(results), tmp_path / "out", benchmark=str(path))[0].read_text()
    claims = text.split("### mine — claims")[1].split("### mine — icrl/Grid-v0")[0]
    rows = [line for line in claims.splitlines() if line.startswith("| H1")]
    assert rows == ["| H1 reward shaping at c = 1 violates less in training than unconstrained | icrl/Grid-v0 | "
                    "reward-shaping vs unconstrained: less train violation | supported | P = 1.00 \\[1.00, 1.00\\]; "
                    "means 0 vs 48; 3 vs 3 seeds |"]
    assert "Declared: H1 (pairwise): reward-shaping with c=1 beats unconstrained on train\\_violation" in text
    assert "C1" not in text  # no paper claim is judged where the preset does not declare it

    (tmp_path / "plain").mkdir()
    none = _preset(tmp_path / "plain", GRID)  # the same benchmark and runs, under a preset that declares nothing
    text = build_report(ResultsStore(results), tmp_path / "out2", benchmark=str(none))[0].read_text()
    assert "The preset declares no hypotheses" in text and "| H1" not in text
    assert "no preset of this report declares hypotheses" in text


def test_the_smoke_mark_is_read_from_the_runs_origin(tmp_path: Path) -> None:
    """Runs created by an experiment marked `smoke = true` stay smoke runs (their origin says so) when the preset no
    longer marks it; the mark enters no run id, so the same runs are shown."""
    smoke = _preset(tmp_path, GRID.replace("budget =", "smoke = true\nbudget =") + OWN)
    results = tmp_path / "results"
    assert main(["run", str(smoke), "--results", str(results), "--quiet"]) == 0
    unmarked = _preset(tmp_path, GRID + OWN)  # the same file, the mark removed
    text = build_report(ResultsStore(results), tmp_path / "out", benchmark=str(unmarked))[0].read_text()
    assert "| no verdict (smoke run) |" in text and "(smoke run: budget-limited, no verdicts)" in text


def test_seeds_to_decide_is_the_textbook_sample_size_for_a_difference_of_normal_means() -> None:
    """Two normal samples of n with σ = 1 and a true difference δ: the 95 % interval of the difference of means is
    δ ± 1.96 √(2/n); the sample size at which it excludes 0 with 80 % power is 2 ((z_0.975 + z_0.8) / δ)² per group."""
    z, z80 = NormalDist().inv_cdf(0.975), NormalDist().inv_cdf(0.8)
    for n, delta in ((10, 0.5), (6, 1.0), (20, 0.3)):
        half = z * math.sqrt(2 / n)
        textbook = math.ceil(2 * ((z + z80) / delta) ** 2)
        assert seeds_to_decide(delta, delta - half, delta + half, 0.0, n) == textbook
        assert seeds_to_decide(-delta, -delta - half, -delta + half, 0.0, n) == textbook  # either side
    assert seeds_to_decide(0.5, 0.3, 0.7, 0.5, 6) is None  # no effect: no number of seeds decides it


def test_at_the_seeds_it_asks_for_the_interval_of_p_decides_about_80_percent_of_the_time() -> None:
    """Normal samples with a known shift δ = 1 (P(X > Y) = Φ(δ/√2) = 0.76): the seeds asked for from an interval at 6
    seeds (exact normal quantiles, so the observed effect is the true one), 13, give intervals of P that exclude 0.5 in
    about 80 % of 200 fresh draws at that size: 69 % measured, the normal approximation being somewhat optimistic for a
    bounded P at a dozen seeds; the bounds say "in the right region", not "exact"."""
    n, delta = 6, 1.0
    quantiles = np.array([NormalDist().inv_cdf((i + 0.5) / n) for i in range(n)])
    point, (lo, hi) = probability_of_improvement({"m": [(quantiles + delta, quantiles)]}, reps=500)["m"]
    assert lo <= 0.5 <= hi  # inconclusive at 6 seeds
    wanted = seeds_to_decide(point, lo, hi, 0.5, n)
    assert wanted is not None and 10 <= wanted <= 40
    rng = np.random.default_rng(0)
    decided = 0
    for _ in range(200):
        x, y = rng.normal(delta, 1.0, wanted), rng.normal(0.0, 1.0, wanted)
        decided += probability_of_improvement({"m": [(x, y)]}, reps=300, seed=int(rng.integers(1 << 30)))["m"][1][0] > 0.5
    assert 0.6 <= decided / 200 <= 0.95


def test_an_inconclusive_verdict_says_what_its_interval_rules_out() -> None:
    text = rules_out("P", 0.52, 0.38, 0.66, 0.5, True, 6)
    assert text.startswith("P between 0.38 and 0.66: rules out a large effect for it and a medium or larger one "
                           "against it; about ")
    assert rules_out("P", 0.5, 0.45, 0.55, 0.5, True, 6).startswith(
        "P between 0.45 and 0.55: rules out a small or larger effect either way; no number of seeds")
    assert "rules out no effect size either way" in rules_out("P", 0.6, 0.2, 0.9, 0.5, True, 4)
    # τ for "decreases": τ in [-0.3, 0.1] is P(ordered as it says) in [0.45, 0.65]
    assert rules_out("τ", -0.1, -0.3, 0.1, 0.0, False, 5).startswith(
        "τ between -0.30 and 0.10 (P(two runs ordered as it says) 0.45 to 0.65): rules out a large effect for it and a "
        "small or larger one against it; about ")
    frame = claims_frame(pd.DataFrame(CASES["everything"]()), PAPER, reps=REPS, poi_reps=POI_REPS)
    inconclusive = frame.verdict.str.startswith("inconclusive")
    assert inconclusive.any() and (frame.rules_out[inconclusive] != "").all() and (frame.rules_out[~inconclusive] == "").all()
    assert frame.rules_out[inconclusive].str.contains("seeds per configuration would decide it").all()


def test_every_metric_has_its_values() -> None:
    from icrl_bench.reports.claims import VALUES

    assert set(VALUES) == set(METRICS)
