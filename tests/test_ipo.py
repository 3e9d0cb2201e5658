"""IPO's per-step log barrier (baselines/ipo.py): the extended barrier's shape, its optimum against a known answer on
a one-step problem solved by the exact solver (approached from inside as t grows, error about 1/t), the grid's
constrained optimum reached through the real runner as t grows, and a stopped run resuming to identical records."""

from __future__ import annotations

import numpy as np
import pytest

from icrl_bench.baselines.ipo import BarrierRule, extended_log_barrier
from icrl_bench.baselines.multipliers import MultiplierRule, Multipliers, check_rule, for_constraints, shaped
from icrl_bench.baselines.policy_iteration import PolicyIterationSolver
from icrl_bench.baselines.solver import Evaluation
from icrl_bench.envs.tabular import TabularModel
from icrl_bench.suite.execution import execute
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, RunSpec
from icrl_bench.suite.store import ResultsStore

B, EPS = 1.0, 0.1
ACTIONS = np.linspace(0.0, 2.0, 20001)  # a in [0, 2] in steps of 1e-4
TS = [10.0 * 2.0**j for j in range(8)]  # t = 10 (= 1/eps) ... 1280


def _bandit(shift: float = 0.0) -> TabularModel:
    """One state, gamma = 0: reward a, constraint g = a - b - shift (Relu(g) is the violation)."""
    n = len(ACTIONS)
    return TabularModel(P=np.ones((1, n, 1)), R=ACTIONS[None], G=(ACTIONS - B - shift)[None], p0=np.ones(1), gamma=0.0)


def _optimum_of(rule: MultiplierRule) -> tuple[float, float]:
    """The exact solver's optimum of the rule's surrogate on the bandit: its return a* and violation Relu(a* - b)."""
    solver = PolicyIterationSolver(_bandit(), seed=0, horizon=1, optimum=None)
    solver.train(rule)
    ev = solver.evaluate()
    return ev.ret, ev.violation


def _approaches_from_inside(path: list[tuple[float, float]], target: float) -> bool:
    """Every optimum strictly inside the barrier (violation < eps), the returns rising monotonically to `target` and
    the error below `target` shrinking like 1/t (t * error within 5 % of 1, the analytic constant)."""
    returns = [ret for ret, _ in path]
    inside = all(violation < EPS for _, violation in path)
    monotone = all(a <= b for a, b in zip(returns, returns[1:], strict=False))
    rate = all(abs(t * (target - ret) - 1.0) < 0.05 for t, ret in zip(TS, returns, strict=True))
    return inside and monotone and rate and all(ret <= target for ret in returns)


def test_the_extended_barrier_is_the_log_barrier_inside_and_its_tangent_beyond():
    t = 4.0
    z = np.array([-2.0, -0.5, -1 / t**2, 0.0, 3.0])
    psi = extended_log_barrier(z, t)
    assert psi[:3] == pytest.approx(-np.log(-z[:3]) / t)
    assert psi[3:] == pytest.approx(t * z[3:] + (2 * np.log(t) + 1) / t)  # finite where log(-z) is not
    h = 1e-7  # C^1 at the joint: the slope is t on both sides
    joint = -1 / t**2
    assert (extended_log_barrier(joint, t) - extended_log_barrier(joint - h, t)) / h == pytest.approx(t, rel=1e-4)
    assert (extended_log_barrier(joint + h, t) - extended_log_barrier(joint, t)) / h == pytest.approx(t, rel=1e-4)
    rule = BarrierRule(t=t, eps=0.5)
    r, cost = np.zeros(4), np.array([0.0, 0.1, 0.4, 2.0])
    # a safe step is unshaped; inside, (1/t) log(1 - c/eps); past eps a finite penalty with slope t/eps
    expected = [0.0, np.log(1 - 0.1 / 0.5) / t, np.log(1 - 0.4 / 0.5) / t]
    assert shaped(rule, r, cost, np.zeros((4, 1)))[:3] == pytest.approx(expected)
    assert np.isfinite(shaped(rule, r, cost, np.zeros((4, 1)))[3])


def test_the_barrier_optimum_approaches_the_constrained_optimum_from_inside_as_t_grows():
    """On max a s.t. Relu(a - b) < eps the barrier's optimum is a*(t) = b + eps - 1/t (t >= 1/eps): feasible at every
    t, rising to the optimum b + eps of Relu(g) <= eps (the suite's occupancy LP on the shifted constraint), error
    1/t. Without the barrier the optimum is a = 2, which violates."""
    relaxed = _bandit(EPS).constrained_optimum()
    assert relaxed is not None and relaxed.value == pytest.approx(B + EPS)
    path = [_optimum_of(BarrierRule(t=t, eps=EPS)) for t in TS]
    assert _approaches_from_inside(path, relaxed.value), path
    assert path[-1][0] == pytest.approx(B + EPS - 1 / TS[-1], abs=2e-4)  # the analytic a*(t), to the action grid
    do_nothing = [_optimum_of(Multipliers(dual_update=False)) for _ in TS]
    assert do_nothing[0] == pytest.approx((2.0, 1.0)) and not _approaches_from_inside(do_nothing, relaxed.value)


def test_t_grows_over_outer_iterations_and_a_small_t_is_a_weak_linear_penalty():
    rule = BarrierRule(t=0.05, c_t=2.0, eps=EPS)
    assert _optimum_of(rule)[1] > EPS  # t < eps: the extension's slope t/eps < 1 does not stop reward slope 1
    ts = []
    for _ in range(4):
        ts.append(rule.t)
        rule = rule.updated(Evaluation(ret=0.0, violation=1.0, discounted_violation=1.0))
    assert ts == [0.05, 0.1, 0.2, 0.4]


def _records(store: ResultsStore, spec: RunSpec, **kwargs: object) -> list[dict]:
    assert execute(spec, store, **kwargs) in ("done", "interrupted")
    return [{**r.flat(), "wall_s": 0} for r in store.run(spec).records()]


def _spec(benchmark: str, iterations: int = 12) -> RunSpec:
    params = ALGORITHMS.resolve("ipo", {"t0": 0.01, "c_t": 2.0, "eps": EPS})
    return RunSpec(benchmark, "ipo", params, "icrl/Grid-v0", 0, Budget(iterations=iterations), learner="policy-iteration")


def test_ipo_reaches_the_grid_optimum_as_t_grows_and_stays_feasible(tmp_path):
    records = _records(ResultsStore(tmp_path), _spec("ipo"))
    violating = [r["eval_violation"] > 0 for r in records]
    first = violating.index(False)
    assert first > 0 and not any(violating[first:])  # violates while t is small, then feasible at every larger t
    assert all(r["eval_return"] == pytest.approx(r["optimum"], abs=1e-9) for r in records[first:])  # p*, exactly
    assert [r["t"] for r in records] == [0.01 * 2.0**k for k in range(len(records))]  # t, not a multiplier, recorded
    assert not any("lam" in r or "rho" in r for r in records)


def test_a_stopped_ipo_run_resumes_to_the_uninterrupted_records(tmp_path):
    store = ResultsStore(tmp_path)
    reference = _records(store, _spec("reference", 8))
    cut = _spec("cut", 8)
    stopped = _records(store, cut, should_stop=lambda: len(store.run(cut).records()) == 3)
    assert len(stopped) == 3
    assert _records(store, cut) == reference


def test_the_pre_flight_accepts_the_rule_on_one_and_two_constraints():
    for m in (1, 2):
        rule = for_constraints(BarrierRule(), m)
        check_rule(rule, m)
        assert np.size(rule.lam) == m
