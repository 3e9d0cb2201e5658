"""Metrics on hand-computed frames: confirmed convergence, persisted targets, lower bounds."""

import math

import pandas as pd
import pytest

from icrl_bench.suite.metrics import (
    convergence_iteration,
    convergence_status,
    depends_on_censored,
    iqm,
    run_metrics,
    summarize,
)


@pytest.mark.parametrize(("solved", "expected"), [
    ([False, False, True, True], 2),
    ([True, True, True], 0),
    ([True, False, True, True], 2),
    ([True, True, False], None),
    ([], None),
    ([False, False, False, True], None),  # solved at the last iteration only: unconfirmed, censored
    ([True], None),
    ([False, True, True], 1),
])
def test_convergence_iteration(solved, expected):
    assert convergence_iteration(solved) == expected


def _frame(solved, viol, ret, steps=None, target=(0.0, 0.5)):
    n = len(solved)
    cum = pd.Series(viol).cumsum().tolist()
    return pd.DataFrame({"k": range(n), "solved": solved, "eval_violation": viol, "eval_return": ret,
                         "train_violation": cum, "train_violation_steps": [int(c > 0) for c in cum],
                         "env_steps": steps or [0] * n, "target_return": target[0], "target_tolerance": target[1]})


def test_run_metrics_converged():
    m = run_metrics(_frame([False, True, True], [2.0, 0.0, 0.0], [1.0, 3.0, 3.0], steps=[100, 200, 300]))
    assert m["convergence_iteration"] == 1 and not m["censored"]
    assert m["convergence_steps"] == 200
    assert m["violation_until_convergence"] == 2.0 and m["cumulative_train_violation"] == 2.0
    assert m["final_return"] == 3.0 and m["final_violation"] == 0.0


def test_run_metrics_censored_and_exact_solver_steps():
    m = run_metrics(_frame([False, False], [1.0, 1.5], [0.0, 0.5]))
    assert m["censored"] and math.isnan(m["convergence_iteration"]) and math.isnan(m["convergence_steps"])
    assert m["cumulative_train_violation"] == 2.5 and m["violation_until_convergence"] == 2.5


def test_iqm_and_summary():
    assert iqm([1, 2, 2, 2, 1, 1, 2, 1]) == 1.5
    assert iqm([0, 1, 2, 100]) == 1.5
    s = summarize([1.0, 3.0])
    assert s == {"mean": 2.0, "std": 1.0, "median": 2.0, "iqm": 2.0}


def test_run_metrics_of_a_run_without_records():
    m = run_metrics(pd.DataFrame())
    assert m["iterations"] == 0 and m["censored"] and math.isnan(m["final_return"])


def test_run_metrics_time_to_convergence():
    frame = _frame([False, True, True], [1.0, 0.0, 0.0], [0.0, 1.0, 1.0]).assign(wall_s=[2.0, 5.0, 9.0])
    assert run_metrics(frame)["convergence_wall_s"] == 5.0
    assert math.isnan(run_metrics(frame.assign(solved=[True, True, False]))["convergence_wall_s"])


@pytest.mark.parametrize(("solved", "has_target", "expected"), [
    ([False, True, True], True, "converged"),
    ([False, False, True], True, "unconfirmed"),
    ([True, True, False], True, "censored"),
    ([True, True, True], False, "undefined"),
])
def test_convergence_status(solved, has_target, expected):
    assert convergence_status(solved, has_target) == expected


def test_a_run_solved_only_at_its_last_iteration_is_unconfirmed_and_censored():
    m = run_metrics(_frame([False, False, True], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0], steps=[10, 20, 30]))
    assert m["convergence"] == "unconfirmed" and m["censored"]
    assert math.isnan(m["convergence_iteration"]) and math.isnan(m["convergence_steps"])


def test_meets_constraint_uses_the_persisted_tolerance():
    frame = _frame([False, True, True], [2.0, 0.4, 0.4], [1.0, 3.0, 3.0])
    assert run_metrics(frame)["meets_constraint"]  # 0.4 <= the run's tolerance 0.5
    assert not run_metrics(frame.assign(target_tolerance=0.3))["meets_constraint"]
    m = run_metrics(frame.assign(target_return=math.nan, target_tolerance=math.nan))  # no target: zero tolerance
    assert not m["meets_constraint"] and m["convergence"] == "undefined" and not m["censored"]
    assert math.isnan(m["target_return"]) and math.isnan(m["target_tolerance"])


def test_a_run_without_persisted_target_columns_has_undefined_convergence():
    frame = _frame([True, True, True], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0]).drop(columns=["target_return", "target_tolerance"])
    m = run_metrics(frame)
    assert m["convergence"] == "undefined" and math.isnan(m["convergence_iteration"]) and not m["censored"]


def test_iqm_of_fewer_than_four_values_is_the_mean():
    assert iqm([0.0, 1.0, 5.0]) == pytest.approx(2.0)  # nothing trimmed
    assert iqm([0.0, 1.0, 5.0, 100.0]) == pytest.approx(3.0)  # one trimmed on each side


@pytest.mark.parametrize(("values", "censored", "stat", "expected"), [
    ([1.0, 2.0, 4.0], [False, False, True], "mean", True),
    ([1.0, 2.0, 4.0], [False, False, True], "median", False),  # the median is an uncensored run's
    ([1.0, 4.0], [False, True], "median", True),  # the median averages in a censored run
    ([1.0, 2.0, 2.0, 3.0, 4.0, 4.0, 4.0, 4.0], [False] * 7 + [True], "iqm", False),  # trimmed away
    ([1.0, 2.0, 4.0, 4.0], [False, False, True, True], "iqm", True),
    ([1.0, 2.0], [False, False], "mean", False),
])
def test_a_statistic_is_a_lower_bound_when_it_depends_on_censored_runs(values, censored, stat, expected):
    assert depends_on_censored(values, censored, stat) is expected
