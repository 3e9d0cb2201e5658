"""Policy iteration against value iteration, its tie-breaking, and the shield of the tabular safety layer."""

import numpy as np
import pytest

from icrl_bench.baselines.policy_iteration import policy_iteration, shielded, value_iteration
from icrl_bench.envs.grid import GridEnv
from icrl_bench.envs.tabular import TabularModel


def _random_model(seed: int, S: int = 12, A: int = 4) -> TabularModel:
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S))
    P /= P.sum(axis=2, keepdims=True)
    return TabularModel(P=P, R=rng.random((S, A)), G=np.zeros((S, A)), p0=np.full(S, 1 / S), gamma=0.9)


@pytest.mark.parametrize("seed", range(5))
def test_policy_iteration_matches_value_iteration_on_random_mdps(seed):
    m = _random_model(seed)
    pi = policy_iteration(m, m.R, np.zeros(m.n_states, dtype=int))
    np.testing.assert_allclose(m.values(pi, m.R), value_iteration(m, m.R), atol=1e-8)


@pytest.mark.parametrize("lam", [0.0, -0.2, -1.0])
def test_policy_iteration_matches_value_iteration_on_the_grid(lam):
    m = GridEnv(slip=0.1).model
    reward = m.R + lam * m.cost
    pi = policy_iteration(m, reward, np.zeros(m.n_states, dtype=int))
    np.testing.assert_allclose(m.values(pi, reward), value_iteration(m, reward), atol=1e-8)


def test_ties_break_deterministically_whatever_the_start():
    m = GridEnv().model
    starts = [np.random.default_rng(s).integers(5, size=30) for s in range(4)]
    values = [m.discounted(policy_iteration(m, m.R, pi0), m.R) for pi0 in starts]
    assert np.ptp(values) < 1e-12
    a = policy_iteration(m, m.R, starts[0])
    assert np.array_equal(a, policy_iteration(m, m.R, starts[0]))


def test_shield_never_enters_an_unsafe_cell_and_keeps_safe_actions():
    g = GridEnv()
    table = g.shield_table()
    for s in range(30):
        for a in range(5):
            assert g.successor(s, table[s, a]) not in g.unsafe
            if g.successor(s, a) not in g.unsafe:
                assert table[s, a] == a
    assert table[g.start, 4] == 0  # right from the start -> stay (successor nearest to (2, 1))
    sm = shielded(g.model, table)
    pi = policy_iteration(sm, sm.R, np.zeros(30, dtype=int))
    assert sm.discounted(pi, sm.cost) == 0.0
    assert sm.discounted(pi, sm.R) == pytest.approx(g.optimum.value)
