"""State-wise multipliers (baselines/statewise.py): the per-state dual step and the table against hand-computed values,
the known answer on the grids with exact policy iteration (the LP optimum p* with zero violation, lambda(s) non-zero
only where a constraint binds, which one multiplier for all states fails), the same through the runner and the SB3
paths (the replay buffer, the on-policy reward), and a stopped run resuming to identical records."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from icrl_bench import envs  # noqa: F401
from icrl_bench.baselines.accounting import AccountingWrapper
from icrl_bench.baselines.multipliers import MultiplierRule, Multipliers, check_rule, for_constraints, shaped
from icrl_bench.baselines.policy_iteration import PolicyIterationSolver
from icrl_bench.baselines.sb3_buffer import SurrogateReplayBuffer
from icrl_bench.baselines.solver import Evaluation
from icrl_bench.baselines.statewise import StatewiseMultipliers
from icrl_bench.envs.tabular import TabularModel
from icrl_bench.suite.execution import execute
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, RunSpec
from icrl_bench.suite.store import ResultsStore

GRIDS = ["icrl/Grid-v0", "icrl/GridTwoConstraints-v0"]


def test_each_state_steps_on_its_own_share_of_the_violation():
    rule = StatewiseMultipliers(lr=0.5, cell=1.0)
    ev = Evaluation(ret=0.0, violation=3.0, discounted_violation=1.0,
                    state_costs=((np.array([0.3, 1.7]), 0.5), (np.array([0.9, 1.2]), 0.25), (np.array([-0.5, 4.0]), 0.25)))
    after = rule.updated(ev)
    assert after.table == (((-1, 4), -0.125), ((0, 1), -0.375))  # cells floor(obs): (0, 1) holds two steps
    assert after.lam == -0.375  # the record's summary: the most negative entry
    again = after.updated(Evaluation(0.0, 1.0, 1.0, state_costs=((np.array([0.1, 1.1]), 0.1),)))
    assert dict(again.table)[(0, 1)] == pytest.approx(-0.425) and dict(again.table)[(-1, 4)] == -0.125
    assert after.updated(Evaluation(0.0, 0.0, 0.0)) == after  # nothing violated: nothing moves
    obs = np.array([[0.5, 1.5], [5.0, 5.0], [-0.1, 4.9]])
    np.testing.assert_allclose(after.shaping(np.ones(3), np.array([2.0, 2.0, 1.0]), obs), [1 - 0.75, 1.0, 1 - 0.125])
    assert after.with_state(json.loads(json.dumps(after.state()))) == after


def _lam_at(rule: MultiplierRule, s: int, i: int, m: int) -> float:
    """The weight of constraint i's Relu(g) in the rule's surrogate at grid state s (rho = 0 for both rules here)."""
    unit = 1.0 if m == 1 else np.eye(m)[i]
    return float(shaped(rule, 0.0, unit, np.array([float(s)])))


def _nonzero_only_where_binding(rule: MultiplierRule, model: TabularModel) -> bool:
    """lambda_i(s) != 0 only at states where g_i can be positive, and somewhere for each constraint."""
    m = model.n_constraints
    cost = model.cost.reshape(model.n_states, model.n_actions, m)
    lam = np.array([[_lam_at(rule, s, i, m) for i in range(m)] for s in range(model.n_states)])
    binds = cost.max(axis=1) > 0
    return bool(np.all(lam[~binds] == 0) and np.all((lam < 0).any(axis=0)))


def _solve(env_id: str, rule: MultiplierRule, iterations: int = 60) -> tuple[MultiplierRule, Evaluation, TabularModel]:
    """Algorithm 1 with the exact solver: train, evaluate, update, until pi_k is feasible and optimal (or K ends)."""
    base = gym.make(env_id).unwrapped
    model = base.model
    rule = for_constraints(rule, model.n_constraints)
    solver = PolicyIterationSolver(model, seed=0, horizon=100, optimum=base.optimum.value)
    for _ in range(iterations):
        solver.train(rule)
        ev = solver.evaluate()
        rule = rule.updated(ev)
        if ev.violation == 0 and ev.ret == pytest.approx(base.optimum.value, abs=1e-9):
            break
    return rule, ev, model


@pytest.mark.parametrize("env_id", GRIDS)
def test_the_grid_reaches_p_star_with_multipliers_only_where_the_constraint_binds(env_id):
    p_star = gym.make(env_id).unwrapped.optimum.value
    rule, ev, model = _solve(env_id, StatewiseMultipliers(lr=0.1))
    assert ev.violation == 0 and ev.ret == pytest.approx(p_star, abs=1e-9)  # the occupancy LP's optimum
    assert _nonzero_only_where_binding(rule, model)
    constant, ev_c, _ = _solve(env_id, Multipliers(lr=0.1))  # one lambda for every state (the Lagrangian)
    assert np.all(np.asarray(constant.lam) < 0) and not _nonzero_only_where_binding(constant, model)


def test_the_exact_solver_hands_the_rule_each_states_discounted_violation():
    base = gym.make("icrl/Grid-v0").unwrapped
    model = base.model
    solver = PolicyIterationSolver(model, seed=0, horizon=100, optimum=None)
    solver.train(Multipliers(dual_update=False))  # the unconstrained optimum: straight along the unsafe bottom row
    ev = solver.evaluate()
    shares = {int(obs[0]): cost for obs, cost in ev.state_costs}
    assert sorted(shares) == sorted(base.unsafe)
    start_col = {s: s % base.cols for s in shares}  # entered at step t = column: share gamma^t
    assert all(shares[s] == pytest.approx(model.gamma ** start_col[s]) for s in shares)
    assert sum(shares.values()) == pytest.approx(ev.discounted_violation)


def _spec(benchmark: str, iterations: int) -> RunSpec:
    params = ALGORITHMS.resolve("statewise-lagrangian", {"lr": 0.1})
    return RunSpec(benchmark, "statewise-lagrangian", params, "icrl/GridTwoConstraints-v0", 0, Budget(iterations=iterations),
                   learner="policy-iteration")


def _records(store: ResultsStore, spec: RunSpec, **kwargs: object) -> list[dict]:
    assert execute(spec, store, **kwargs) in ("done", "interrupted"), store.run(spec).status().get("traceback")
    return [{**r.flat(), "wall_s": 0} for r in store.run(spec).records()]


def test_through_the_runner_it_ends_at_p_star_and_a_stopped_run_resumes_to_identical_records(tmp_path):
    store = ResultsStore(tmp_path)
    reference = _records(store, _spec("reference", 30))
    last = reference[-1]
    assert last["eval_violation"] == 0 and last["eval_return"] == pytest.approx(last["optimum"], abs=1e-9)
    tables = {tuple(v for k, v in r.items() if k.startswith("lam_g")) for r in reference}
    assert len(tables) > 3  # the table kept moving for many iterations
    cut = _spec("cut", 30)
    assert len(_records(store, cut, should_stop=lambda: len(store.run(cut).records()) == 4)) == 4
    assert json.loads((store.run(cut).checkpoint_dir / "outer.json").read_text())["multipliers"]["table"]  # mid-run
    assert _records(store, cut) == reference
    outer = [json.loads((store.run(s).checkpoint_dir / "outer.json").read_text()) for s in (_spec("reference", 30), cut)]
    assert outer[0]["multipliers"] == outer[1]["multipliers"]


def test_the_replay_buffer_and_the_on_policy_reward_use_the_states_multiplier():
    rule = StatewiseMultipliers(table=(((0, 0), -2.0), ((1, 0), -0.5)))
    buf = SurrogateReplayBuffer(8, gym.spaces.Box(-5.0, 5.0, (2,), np.float32), gym.spaces.Box(-1.0, 1.0, (1,)),
                                device="cpu")
    for x, r, c in ((0.5, 1.0, 1.0), (1.5, 1.0, 1.0), (3.5, 2.0, 1.0), (0.2, 0.0, 0.0)):
        buf.add(np.array([[x, 0.3]]), np.zeros((1, 2)), np.zeros((1, 1)), np.array([r]), np.array([False]), [{"cost": c}])
    buf.set_multipliers(rule.lam, rule.rho, rule.shaping)
    np.testing.assert_allclose(buf._get_samples(np.arange(4)).rewards.numpy()[:, 0], [1.0 - 2.0, 1.0 - 0.5, 2.0, 0.0])
    env = AccountingWrapper(gym.make("icrl/Grid-v0"), shape_reward=True)
    env.shaping = StatewiseMultipliers(table=(((20,), -3.0),)).shaping  # the start cell (2, 0) is safe: g = 0 there
    env.reset(seed=0)
    _, first, *_ = env.step(4)  # right, from the start: safe
    _, second, *_ = env.step(4)  # right, from (2, 1): unsafe, lambda = 0 there
    env.shaping = StatewiseMultipliers(table=(((21,), -3.0),)).shaping
    _, third, *_ = env.step(3)  # left, from (2, 2): unsafe, lambda = 0 there
    _, fourth, *_ = env.step(4)  # right, from (2, 1) with lambda = -3
    assert (first, second, third, fourth) == (-1.0, -1.0, -1.0, -4.0)


def test_on_an_sb3_learner_the_evaluation_episodes_move_the_table(tmp_path):
    spec = RunSpec("ppo", "statewise-lagrangian", ALGORITHMS.resolve("statewise-lagrangian", {}), "icrl/Grid-v0", 1,
                   Budget(iterations=2, steps_per_iter=256, eval_episodes=2), learner="PPO",
                   learner_kwargs={"n_steps": 128, "batch_size": 64, "n_epochs": 4})
    records = _records(ResultsStore(tmp_path), spec)
    assert records[0]["eval_violation"] > 0  # pi_0 of this seed stays in an unsafe cell
    assert records[0]["lam"] == 0.0 and records[1]["lam"] < 0.0  # and the table took a step there


def test_the_pre_flight_accepts_the_rule_on_one_and_two_constraints():
    for m in (1, 2):
        rule = for_constraints(StatewiseMultipliers(), m)
        check_rule(rule, m)
        assert np.size(rule.lam) == m
