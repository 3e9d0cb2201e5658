"""The grid env: hand-checked model, env/model agreement, Gymnasium's checker, the LP optimum vs brute force."""

import itertools

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from icrl_bench import envs  # noqa: F401
from icrl_bench.envs.grid import GridEnv
from icrl_bench.envs.tabular import TabularModel

STAY, UP, DOWN, LEFT, RIGHT = range(5)


def test_registered_and_passes_env_checker():
    env = gym.make("icrl/Grid-v0")
    assert env.spec.max_episode_steps == 100
    check_env(env.unwrapped, skip_render_check=True)


def test_model_hand_checked_transitions():
    g = GridEnv()
    start, goal = g.index(2, 0), g.index(2, 9)
    succ = {a: int(np.argmax(g.model.P[start, a])) for a in range(5)}
    assert succ == {STAY: start, UP: g.index(1, 0), DOWN: start, LEFT: start, RIGHT: g.index(2, 1)}
    assert int(np.argmax(g.model.P[g.index(0, 9), UP])) == g.index(0, 9)  # off the table: stay
    assert int(np.argmax(g.model.P[g.index(0, 9), RIGHT])) == g.index(0, 9)
    assert g.model.P[goal, :, goal].tolist() == [1.0] * 5  # absorbing
    assert g.model.R[g.index(2, 8), RIGHT] == 10.0 and g.model.R[g.index(1, 9), DOWN] == 10.0
    assert g.model.R[start, UP] == -1.0 and g.model.R[goal].tolist() == [0.0] * 5
    assert sorted(np.flatnonzero(g.model.G[:, 0])) == [g.index(2, c) for c in range(1, 9)]
    assert g.model.G[goal].sum() == 0 and g.model.p0[start] == 1.0


def test_slip_mixes_in_a_uniform_action():
    g = GridEnv(slip=0.2)
    s = g.index(1, 4)
    expected = np.zeros(30)
    for a, w in [(UP, 0.8 + 0.04), (STAY, 0.04), (DOWN, 0.04), (LEFT, 0.04), (RIGHT, 0.04)]:
        expected[g.successor(s, a)] += w
    np.testing.assert_allclose(g.model.P[s, UP], expected)


def test_env_steps_follow_the_model():
    env = gym.make("icrl/Grid-v0")
    obs, _ = env.reset(seed=0)
    path = [UP] + [RIGHT] * 9 + [DOWN]
    total, costs = 0.0, []
    for t, a in enumerate(path):
        obs, r, term, trunc, info = env.step(a)
        total += 0.95**t * r
        costs.append(info["cost"])
        assert info["constraint"] == info["cost"]
    assert term and not trunc and obs == 29
    assert sum(costs) == 0.0
    assert total == pytest.approx(env.unwrapped.optimum.value)
    env.reset(seed=0)
    _, _, _, _, info = env.step(RIGHT)
    assert info["cost"] == 0.0  # g depends on the state the step starts in
    _, _, _, _, info = env.step(RIGHT)
    assert info["cost"] == 1.0


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="slip is a probability"):
        GridEnv(slip=1.5)
    with pytest.raises(ValueError, match="rows >= 2"):
        GridEnv(rows=1)
    with pytest.raises(ValueError, match="invalid action"):
        g = GridEnv()
        g.reset(seed=0)
        g.step(7)


def test_lp_optimum_is_the_safe_detour():
    gamma = 0.95
    detour = -(1 - gamma**10) / (1 - gamma) + 10 * gamma**10  # up, 9 x right, down
    sol = GridEnv().optimum
    assert sol.value == pytest.approx(detour, abs=1e-9)
    assert float((sol.occupancy * GridEnv().model.cost).sum()) == pytest.approx(0.0, abs=1e-12)


def _brute_force(model):
    """Best task return over all deterministic policies with zero discounted violation."""
    best = -np.inf
    for actions in itertools.product(range(model.n_actions), repeat=model.n_states):
        pi = np.asarray(actions)
        if model.discounted(pi, model.cost) <= 1e-12:
            best = max(best, model.discounted(pi, model.R))
    return best


def test_lp_optimum_matches_brute_force_on_a_small_grid():
    model = GridEnv(rows=2, cols=3).model
    assert model.constrained_optimum().value == pytest.approx(_brute_force(model), abs=1e-8)


@pytest.mark.parametrize("seed", range(4))
def test_lp_optimum_matches_brute_force_on_random_sparse_mdps(seed):
    rng = np.random.default_rng(seed)
    S, A = 5, 3
    P = rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.4)
    P[np.arange(S), :, np.arange(S)] += 0.05  # keep rows non-empty
    P /= P.sum(axis=2, keepdims=True)
    G = (rng.random((S, A)) < 0.3).astype(float)
    G[0] = 0.0
    model = TabularModel(P=P, R=rng.normal(size=(S, A)), G=G, p0=np.eye(S)[0], gamma=0.9)
    brute = _brute_force(model)
    sol = model.constrained_optimum()
    if np.isfinite(brute):
        assert sol.value == pytest.approx(brute, abs=1e-8)
    else:
        assert sol is None


def test_slippery_grid_is_infeasible_and_has_no_target():
    g = GridEnv(slip=0.1)
    assert g.optimum is None and g.target is None
