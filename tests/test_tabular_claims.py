"""The paper's tabular claims as measured by the suite (Figs 2b, 3a, 3b): these can fail, and would be reported."""

import pandas as pd
import pytest

from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.runner import run_benchmark
from icrl_bench.suite.spec import load_preset
from icrl_bench.suite.store import ResultsStore
from icrl_bench.suite.tables import iterations_frame, runs_frame


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    store = ResultsStore(tmp_path_factory.mktemp("tabular"))
    specs = load_preset("tabular").expand(seeds=2, resolve=ALGORITHMS.resolve)
    specs = [s for s in specs if s.params.get("lam0", 0.0) == 0.0]  # the paper's runs; the lam0 controls: test_lam0_control
    assert run_benchmark(specs, store, quiet=True).ok
    return store


def test_lagrangian_duality_gap_goes_to_zero(store):
    it = iterations_frame(store)
    lag = it[it.algo == "lagrangian"].sort_values("k")
    assert lag.dual_gap.iloc[0] > 0.5
    assert lag.groupby("seed").dual_gap.last().abs().max() < 1e-9
    assert (lag.groupby("seed").dual_gap.diff().dropna() <= 1e-12).all()  # never increases


def test_larger_rho0_converges_no_later_and_violates_no_more(store):
    runs = runs_frame(store)
    multiplier = runs[runs.algo.isin(["lagrangian", "al-rl"])]
    multiplier = multiplier.assign(rho0=multiplier["params.rho0"].fillna(0.0))  # the Lagrangian as AL-RL at rho0 = 0
    assert not multiplier.censored.any()
    by_rho = multiplier.groupby("rho0")[["convergence_iteration", "cumulative_train_violation"]].mean().sort_index()
    assert list(by_rho.index) == [0.0, 0.05, 0.1, 0.2, 0.5, 1.0]
    assert by_rho.convergence_iteration.is_monotonic_decreasing
    assert by_rho.cumulative_train_violation.is_monotonic_decreasing
    assert by_rho.convergence_iteration.iloc[0] > by_rho.convergence_iteration.iloc[-1]


def test_every_converged_policy_is_the_lp_optimum(store):
    runs = runs_frame(store)
    conv = runs[~runs.censored]
    optimum = iterations_frame(store).optimum.iloc[0]
    assert (conv.final_violation == 0).all()
    assert pd.Series(conv.final_return - optimum).abs().max() < 1e-6
