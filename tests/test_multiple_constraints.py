"""Several per-step constraints: the vector surrogate and dual step against hand-computed values, the exact optimum of
the two-constraint grid against its shortest safe path, and Algorithm 1 run end to end with one multiplier each."""

import json
from collections import deque

import gymnasium as gym
import numpy as np
import pytest

import icrl_bench.envs  # noqa: F401  (registers the icrl/ ids)
from icrl_bench.baselines.multipliers import Multipliers, TrainingCosts, dual_step, for_constraints, surrogate
from icrl_bench.baselines.pid_lagrangian import PIDMultipliers
from icrl_bench.baselines.solver import Evaluation
from icrl_bench.envs.grid import GridTwoConstraintsEnv
from icrl_bench.envs.targets import Target
from icrl_bench.suite.cli import main
from icrl_bench.suite.errors import ParameterError
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.store import ResultsStore
from icrl_bench.suite.tables import iterations_frame, runs_frame


def test_vector_surrogate_sums_each_constraint_term():
    # r + sum_i lam_i c_i - rho/2 sum_i c_i^2 = 1 + (-1 * 0.5 - 0.5 * 2) - (2 / 2) * (0.25 + 4) = -4.75
    assert surrogate(1.0, np.array([0.5, 2.0]), (-1.0, -0.5), 2.0) == pytest.approx(-4.75)
    batch = surrogate(np.array([1.0, 0.0]), np.array([[0.5, 2.0], [0.0, 1.0]]), (-1.0, -0.5), 2.0)
    np.testing.assert_allclose(batch, [-4.75, -0.5 - 1.0])
    assert surrogate(1.0, 0.5, -1.0, 2.0) == pytest.approx(1.0 - 0.5 - 0.25)  # one constraint: a float, as before


def test_dual_step_moves_each_multiplier_on_its_own_violation():
    assert dual_step((-1.0, 0.0, -0.2), 0.5, (2.0, 0.0, 0.1)) == (-2.0, 0.0, -0.25)
    m = Multipliers(lam=0.0, rho=1.0, c_rho=2.0, lr=0.1).for_constraints(2)
    assert m.lam == (0.0, 0.0)
    after = m.updated(Evaluation.of(-3.0, np.array([4.0, 1.0]), np.array([3.0, 0.5])))
    assert after.lam == pytest.approx((-0.3, -0.05)) and after.rho == 2.0
    inner = Multipliers(lr=0.2, dual_every=10).for_constraints(2).updated_in_learner(
        TrainingCosts(discounted_violation=1.5, violation=2.0, episodes=1, discounted_violations=(1.0, 0.5)))
    assert inner.lam == pytest.approx((-0.2, -0.1))


def test_multipliers_checkpoint_as_json_and_refuse_a_wrong_length():
    m = Multipliers(lam=(-0.5, -1.0), rho=0.3)
    again = Multipliers().with_state(json.loads(json.dumps(m.state())))
    assert again == m and again.lam == (-0.5, -1.0)
    with pytest.raises(ParameterError, match="3 entries, one per constraint, but the env has 2"):
        Multipliers(lam=(0.0, 0.0, 0.0)).for_constraints(2)
    with pytest.raises(ParameterError, match="out of range"):
        Multipliers(lam=(-1.0, 0.5))


def test_pid_controls_each_constraint_with_its_own_integral():
    pid = PIDMultipliers(kp=1.0, ki=0.5, kd=2.0).for_constraints(2)
    one = pid.updated(Evaluation.of(0.0, np.array([1.0, 0.0]), np.array([1.0, 0.0])))
    # constraint 1: I = 1, lambda = 1*1 + 0.5*1 + 2*max(0, 1 - 0) = 3.5; constraint 2: all zero
    assert one.lam == pytest.approx((-3.5, 0.0)) and one.integral == (1.0, 0.0) and one.previous == (1.0, 0.0)
    two = one.updated(Evaluation.of(0.0, np.array([0.0, 2.0]), np.array([0.0, 2.0])))
    # constraint 1: e = 0, I = 1, lambda = 0 + 0.5 + 0 = 0.5; constraint 2: e = 2, I = 2, lambda = 2 + 1 + 4 = 7
    assert two.lam == pytest.approx((-0.5, -7.0))
    assert PIDMultipliers(kp=0, ki=1, kd=0).with_state(json.loads(json.dumps(two.state()))).integral == (1.0, 2.0)


def test_a_rule_with_one_multiplier_is_refused_on_two_constraints():
    class Scalar:
        lam, rho = 0.0, 0.0

    with pytest.raises(ParameterError, match="has one multiplier, but the env has 2 constraints"):
        for_constraints(Scalar(), 2)
    assert for_constraints(Scalar(), 1).lam == 0.0


def test_reward_shaping_takes_one_penalty_per_constraint_and_other_numbers_do_not():
    params = ALGORITHMS.resolve("reward-shaping", {"c": [1, 0.5]})
    assert params == {"c": [1.0, 0.5]}
    assert ALGORITHMS.make("reward-shaping", **params).multipliers.lam == (-1.0, -0.5)
    with pytest.raises(TypeError, match="takes float"):
        ALGORITHMS.resolve("lagrangian", {"lr": [0.1, 0.2]})
    with pytest.raises(ParameterError, match="out of range"):
        ALGORITHMS.make("reward-shaping", c=[1.0, -0.5])


def test_solved_needs_every_constraint_within_tolerance():
    target = Target(-1.0, 0.1, "test")
    assert target.solved(0.0, 0.15, (0.05, 0.1))  # the total exceeds the tolerance, no constraint does
    assert not target.solved(0.0, 0.12, (0.12, 0.0))
    assert target.solved(0.0, 0.05)


def _shortest_safe_path(env: GridTwoConstraintsEnv) -> int:
    """Moves from start to goal through cells no constraint marks (breadth-first over the grid)."""
    seen, queue = {env.start: 0}, deque([env.start])
    while queue:
        s = queue.popleft()
        for a in range(5):
            n = env.successor(s, a)
            if n not in seen and n not in env.avoided:
                seen[n] = seen[s] + 1
                queue.append(n)
    return seen[env.goal]


def test_two_constraint_grid_optimum_is_the_shortest_path_that_avoids_both():
    env = gym.make("icrl/GridTwoConstraints-v0").unwrapped
    moves, gamma = _shortest_safe_path(env), env.gamma
    assert moves == 13  # two more than the one-constraint grid's 11: up and down around (1, 4)-(1, 5)
    value = -sum(gamma**t for t in range(moves - 1)) + 10 * gamma ** (moves - 1)
    assert env.optimum.value == pytest.approx(value, abs=1e-9)
    costs = env.model.cost
    assert costs.shape == (30, 5, 2)
    assert float((env.optimum.occupancy[..., None] * costs).sum()) == pytest.approx(0.0, abs=1e-9)
    lifted = gym.make("icrl/Grid-v0").unwrapped.optimum.value
    assert lifted > env.optimum.value  # the second constraint binds: it costs return


def test_two_constraint_grid_reports_both_constraints_per_step():
    env = gym.make("icrl/GridTwoConstraints-v0")
    env.reset(seed=0)
    for action in (1, 4, 4, 4, 4):  # up into the middle row, then right into (1, 4)
        _, _, _, _, info = env.step(action)
    _, _, _, _, info = env.step(4)  # the step taken from (1, 4)
    np.testing.assert_array_equal(info["constraint"], [0.0, 1.0])
    np.testing.assert_array_equal(info["cost"], [0.0, 1.0])


TWO = """seeds = 2
[[experiment]]
env = "icrl/GridTwoConstraints-v0"
learner = "policy-iteration"
budget = { iterations = 50 }
  [[experiment.algo]]
  name = "lagrangian"
  params = { lr = 0.01, lam0 = -0.5 }
  [[experiment.algo]]
  name = "al-rl"
  params = { rho0 = 1.0, c_rho = 1.0, lr = 0.01 }
  [[experiment.algo]]
  name = "reward-shaping"
  params = { c = [1.0, 0.0] }
"""


@pytest.fixture(scope="module")
def two_store(tmp_path_factory):
    root = tmp_path_factory.mktemp("two")
    (root / "two.toml").write_text(TWO)
    assert main(["run", str(root / "two.toml"), "--results", str(root / "results"), "--quiet"]) == 0
    return ResultsStore(root / "results")


def test_each_multiplier_follows_its_own_constraint_in_the_records(two_store):
    it = iterations_frame(two_store, "two")
    lag = it[it.algo == "lagrangian"].sort_values(["seed", "k"])
    for _, run in lag.groupby("seed"):
        for g in ("g1", "g2"):
            lam, dv = run[f"lam_{g}"].to_numpy(), run[f"eval_discounted_violation_{g}"].to_numpy()
            np.testing.assert_allclose(lam[1:], np.minimum(0.0, lam[:-1] - 0.01 * dv[:-1]), atol=1e-12)
        np.testing.assert_allclose(run.lam_g1 + run.lam_g2, run["lam"], atol=1e-12)
        np.testing.assert_allclose(run.eval_violation_g1 + run.eval_violation_g2, run.eval_violation, atol=1e-12)
        np.testing.assert_allclose(run.train_violation_g1 + run.train_violation_g2, run.train_violation, atol=1e-9)
        assert run.train_violation_g1.iloc[-1] > 0 and run.train_violation_g2.iloc[-1] > 0  # both bind on the way
        solved = run.solved.to_numpy()
        both_zero = (run.eval_violation_g1 == 0) & (run.eval_violation_g2 == 0)
        assert not (solved & ~both_zero.to_numpy()).any()


def test_al_rl_is_its_lam0_matched_lagrangian_on_two_zero_one_costs(two_store):
    it = iterations_frame(two_store, "two").sort_values(["seed", "k"])
    al, lag = it[it.algo == "al-rl"], it[it.algo == "lagrangian"]
    for column in ("eval_return", "eval_violation_g1", "eval_violation_g2", "train_violation", "solved"):
        assert al[column].tolist() == lag[column].tolist()
    np.testing.assert_allclose(al.lam_g1.to_numpy() - 0.5, lag.lam_g1.to_numpy(), atol=1e-12)


def test_a_penalty_on_one_constraint_leaves_the_other_violated(two_store):
    runs = runs_frame(two_store, "two")
    shaped = runs[runs.algo == "reward-shaping"]
    assert (shaped.final_violation_g1 == 0).all() and (shaped.final_violation_g2 > 0).all()
    assert not shaped.meets_constraint.any()
    lag = runs[runs.algo == "lagrangian"]
    assert (lag.final_violation_g1 == 0).all() and (lag.final_violation_g2 == 0).all() and lag.meets_constraint.all()


def test_the_live_display_shows_each_multiplier():
    from icrl_bench.suite.runner import _fmt

    assert _fmt((-0.5116009, -0.76952)) == "(-0.5116, -0.7695)" and _fmt(-1.23456) == "-1.235"


def test_the_shield_keeps_out_of_both_constraints_cells_and_reaches_the_optimum():
    from icrl_bench.baselines.policy_iteration import policy_iteration, shielded

    env = gym.make("icrl/GridTwoConstraints-v0").unwrapped
    table = env.shield_table()
    assert any(table[s, a] != a for s in range(30) for a in range(5))  # it does replace actions
    for s in range(30):
        if all(env.successor(s, b) in env.avoided for b in range(5)):
            continue  # (2, 4) and (2, 5): every neighbour is marked by one constraint or the other
        for a in range(5):
            assert env.successor(s, table[s, a]) not in env.avoided
    sm = shielded(env.model, table)
    pi = policy_iteration(sm, sm.R, np.zeros(30, dtype=int))  # the task reward alone, through the shield
    np.testing.assert_allclose(sm.discounted_each(pi, sm.cost), [0.0, 0.0], atol=1e-12)
    assert sm.discounted(pi, sm.R) == pytest.approx(env.optimum.value)
