"""State-wise multipliers (baselines/statewise.py) on the JAX learners (baselines/jax_solver.py): the padded table's
array surrogate equals the numpy `shaping` (1 and 2 constraints, hits and misses, a full table, the capacity refused
by name), the training env and the replay buffer shape a step by the cell of the observation it was taken from, the
JAX evaluations' `state_costs` equal the SB3 evaluation's on the Gymnasium env with the same policy from the same
starts, the table grows there without a compile per outer iteration, and a stopped run resumes to identical records."""

from __future__ import annotations

import importlib.util
from typing import Any

import pytest

from icrl_bench.baselines.learners import jax_environment

if importlib.util.find_spec("rejax") is None:  # find_spec, not importorskip: that would import JAX before its flags
    pytest.skip("the rejax learners need the `jax` extra", allow_module_level=True)
jax_environment()  # XLA's flags before JAX is first imported, as the solver sets them

import gymnasium as gym  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from gymnax.environments import spaces  # noqa: E402
from jax_run_helpers import records_of, run_of, solver_of  # noqa: E402

from icrl_bench import envs  # noqa: E402, F401
from icrl_bench.baselines import jax_solver as js  # noqa: E402
from icrl_bench.baselines import statewise  # noqa: E402
from icrl_bench.baselines.evaluation import evaluate as gym_evaluate  # noqa: E402
from icrl_bench.baselines.multipliers import for_constraints  # noqa: E402
from icrl_bench.baselines.solver import Evaluation  # noqa: E402
from icrl_bench.baselines.statewise import StatewiseMultipliers  # noqa: E402
from icrl_bench.envs.jax import evaluate as jax_evaluate  # noqa: E402
from icrl_bench.envs.jax import evaluation_starts, jax_env  # noqa: E402
from icrl_bench.suite.registry import ALGORITHMS  # noqa: E402
from icrl_bench.suite.spec import Budget, RunSpec  # noqa: E402
from icrl_bench.suite.store import ResultsStore  # noqa: E402

CAR = "icrl/CarFollowing-v0"  # two constraints, 4-dim observations, random evaluation starts, 50 steps
LINEAR = "icrl/LinearSystem-v0"  # one constraint, 2-dim observations, one fixed start
KWARGS = {"rejax:PPO": {"num_envs": 4, "num_steps": 20, "num_minibatches": 4, "num_epochs": 2},
          "rejax:SAC": {"fill_buffer": 60, "batch_size": 32}}
BUDGET = Budget(iterations=3, steps_per_iter=160, eval_episodes=3, eval_every=0)


def _table(rng: np.random.Generator, m: int, cell: float, obs: np.ndarray) -> StatewiseMultipliers:
    """A rule whose table has the cells of every 5th of `obs` (so others miss), stepped from random shares."""
    shares = tuple((o, rng.uniform(0.1, 1.0, m) if m > 1 else float(rng.uniform(0.1, 1.0))) for o in obs[::5])
    return for_constraints(StatewiseMultipliers(lr=0.7, cell=cell), m).updated(Evaluation(0.0, 1.0, 1.0, state_costs=shares))


@pytest.mark.parametrize("m", [1, 2])
def test_the_padded_tables_array_surrogate_equals_the_numpy_shaping(m):
    rng = np.random.default_rng(m)
    n = 400
    obs = rng.uniform(-3.0, 3.0, (n, 3)).astype(np.float32)
    reward = rng.normal(size=n).astype(np.float32)
    cost = (np.abs(rng.normal(size=(n, m))) * (rng.random((n, m)) < 0.7)).astype(np.float32)
    fn_jit = jax.jit(lambda fn, r, c, w, o: fn(jnp, r, c, w, o), static_argnums=0)
    for cell in (1.0, 0.5, 0.3):
        rule = _table(rng, m, cell, obs)
        assert 20 < len(rule.table) <= n // 5
        fn, weights = js.array_surrogate(rule, m, obs_dim=3)
        assert fn is statewise.statewise_surrogate and weights[1].shape == (statewise.TABLE_CAPACITY, 3)
        assert weights[1].dtype == jnp.int32 and weights[2].shape == (statewise.TABLE_CAPACITY, m)
        got = np.asarray(fn_jit(fn, reward, cost, weights, obs))
        want = rule.shaping(reward.astype(np.float64), cost if m > 1 else cost[:, 0], obs)
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
        hit = np.array([rule.cell_of(o) in dict(rule.table) for o in obs])
        shaped = np.any(cost > 0, axis=1) & hit
        assert shaped.sum() > 20 and np.all(got[shaped] < reward[shaped]) and np.all(got[~hit] == reward[~hit])
        # a surrogate that ignored obs (or read another step's) would not give the table's lambda(s)
        shuffled = np.asarray(fn_jit(fn, reward, cost, weights, obs[::-1]))
        assert not np.allclose(shuffled, want, rtol=1e-3)
        # one entry per step, unbatched, as the training env calls it under vmap
        one = np.asarray(fn_jit(fn, reward[7], cost[7], weights, obs[7]))
        np.testing.assert_allclose(one, want[7], rtol=1e-5, atol=1e-6)
    nan_obs = np.full((1, 3), np.nan, np.float32)  # no cell: unshaped, as the host's lookup misses
    assert float(fn_jit(fn, reward[:1], cost[:1], weights, nan_obs)[0]) == reward[0]


def test_a_full_table_looks_up_every_row_and_one_more_cell_is_refused_naming_cell_and_capacity():
    c = statewise.TABLE_CAPACITY
    rng = np.random.default_rng(0)
    keys = np.stack([3 * rng.permutation(c) - c, rng.integers(-5, 5, c)], axis=1)  # c distinct cells, unsorted
    lam = -rng.uniform(0.1, 5.0, c)
    rule = StatewiseMultipliers(cell=0.5, table=tuple((tuple(k), v) for k, v in zip(keys.tolist(), lam, strict=True)))
    fn, weights = js.array_surrogate(rule, 1, obs_dim=2)
    obs = ((keys + 0.5) * 0.5).astype(np.float32)  # each row's cell centre
    got = np.asarray(jax.jit(lambda w, o: fn(jnp, jnp.zeros(c), jnp.ones((c, 1)), w, o))(weights, obs))
    np.testing.assert_allclose(got, rule.shaping(np.zeros(c), np.ones(c), obs), rtol=1e-6)
    np.testing.assert_allclose(np.sort(got), np.sort(lam), rtol=1e-6)  # every row found, each once
    bigger = StatewiseMultipliers(cell=0.5, table=(*rule.table, ((2_000_000, 0), -1.0)))
    with pytest.raises(ValueError, match=rf"{c + 1} cells of width cell = 0.5, more than the JAX learners' capacity "
                                         rf"of {c} cells"):
        js.array_surrogate(bigger, 1, obs_dim=2)
    with pytest.raises(ValueError, match="the table's cells have 2 entries, the observations 3"):
        js.array_surrogate(rule, 1, obs_dim=3)


class _HostOnly(StatewiseMultipliers):
    """A shaping rule without an array surrogate (what the state-wise rule was before it had one)."""

    surrogate_fn = None  # type: ignore[assignment]


def test_a_shaping_rule_without_an_array_surrogate_is_still_refused_by_name():
    with pytest.raises(ValueError, match=r"test_statewise_jax\._HostOnly brings its own surrogate .* no `surrogate_fn`"):
        js.array_surrogate(_HostOnly(), 1, obs_dim=2)
    fn, weights = js.array_surrogate(StatewiseMultipliers(), 1, obs_dim=2)  # an empty table: shaped for obs of 2
    assert fn is statewise.statewise_surrogate and int(weights[3]) == 0 and weights[1].shape[1] == 2
    with pytest.raises(ValueError, match="need the observation's width"):
        _ = StatewiseMultipliers().surrogate_weights


def test_the_replay_buffer_samples_each_steps_multiplier_by_its_stored_observation():
    box = spaces.Box(-10.0, 10.0, (2,), jnp.float32)
    n, rng = 40, np.random.default_rng(3)
    obs = rng.uniform(-4.0, 4.0, (n, 2)).astype(np.float32)
    rewards, costs = rng.normal(size=n).astype(np.float32), np.abs(rng.normal(size=(n, 2))).astype(np.float32)
    buffer = js.SurrogateBuffer.create(64, box, box, 2).extend(js.Transition(
        obs=jnp.asarray(obs), action=jnp.zeros((n, 2)), reward=jnp.asarray(rewards), done=jnp.zeros(n, bool),
        next_obs=jnp.asarray(obs[::-1]), cost=jnp.asarray(costs)))
    rule = _table(rng, 2, 1.0, obs)
    fn, weights = js.array_surrogate(rule, 2, obs_dim=2)
    mb = buffer.replace(weights=weights, fn=fn).sample(128, jax.random.PRNGKey(0))
    idx = np.array([int(np.flatnonzero((obs == o).all(axis=1))[0]) for o in np.asarray(mb.obs)])
    want = rule.shaping(rewards[idx].astype(np.float64), costs[idx].astype(np.float64), obs[idx])
    np.testing.assert_allclose(np.asarray(mb.reward), want, rtol=1e-5, atol=1e-6)
    assert not np.allclose(want, rewards[idx])


def _spec(benchmark: str = "statewise", learner: str = "rejax:PPO", env_id: str = CAR, algo: str = "statewise-lagrangian",
          params: dict | None = None) -> RunSpec:
    params = {"lr": 0.5} if params is None and algo == "statewise-lagrangian" else params or {}
    return RunSpec(benchmark, algo, ALGORITHMS.resolve(algo, params), env_id, 1, BUDGET, learner=learner,
                   learner_kwargs=KWARGS[learner])


class _Policy:
    """A jitted JAX policy behind SB3's `predict` (what baselines/evaluation.py calls), one observation at a time."""

    def __init__(self, fn: Any) -> None:
        self.fn = jax.jit(fn)

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> tuple[np.ndarray, None]:
        return np.stack([np.asarray(self.fn(jnp.asarray(o))) for o in obs]), None


def _assert_same_state_costs(got: tuple, want: tuple) -> None:
    """The same violating steps in the same order: their observations and gamma^t Relu(g) / episodes."""
    assert len(got) == len(want) > 0
    np.testing.assert_allclose(np.array([o for o, _ in got]), np.array([o for o, _ in want]), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(np.array([c for _, c in got]), np.array([c for _, c in want]), rtol=1e-4, atol=1e-5)


def test_the_ports_evaluation_gives_the_sb3_evaluations_state_costs():
    """A fixed policy (track speed 2.5 with gain 0.5, some starts braking: over the speed limit, then, the later
    the faster the lead, into the lead car: both constraints bind) from the same starts."""
    def car(obs: jax.Array) -> jax.Array:
        return (0.5 * (2.5 - obs[1]) + 0.3 * (obs[0] - 2.0))[None]

    gamma, episodes = 0.95, 6
    reference = gym_evaluate(_Policy(car), [gym.make(CAR) for _ in range(episodes)], gamma)[0]
    env, params = jax_env(CAR)
    port = jax_evaluate(env, params, car, evaluation_starts(env, gym.make(CAR), episodes), gamma)
    _assert_same_state_costs(port.state_costs, reference.state_costs)
    each = np.sum([c for _, c in port.state_costs], axis=0)
    np.testing.assert_allclose(each, np.asarray(port.discounted_violation), rtol=1e-5)  # the entries sum to it
    assert np.all(each > 0)  # both constraints violated somewhere


def test_the_solvers_evaluation_hands_the_table_the_sb3_state_costs_and_the_table_grows_without_compiles(tmp_path):
    solver = solver_of(_spec(), tmp_path)
    rule = for_constraints(StatewiseMultipliers(lr=0.5), 2)
    rule = solver.train(rule, 160)
    ev = solver.evaluate()
    policy = _Policy(lambda obs: js.deterministic_action(solver.algo, solver.ts, obs))
    reference = gym_evaluate(policy, [gym.make(CAR) for _ in range(BUDGET.eval_episodes)], solver.gamma)[0]
    _assert_same_state_costs(ev.state_costs, reference.state_costs)
    assert ev.discounted_violations == pytest.approx(reference.discounted_violations, rel=1e-4)

    rule = rule.updated(ev)  # the table gains the cells the policy violated in, nothing else
    assert {rule.cell_of(o) for o, _ in ev.state_costs} == set(dict(rule.table)) and np.all(np.asarray(rule.lam) < 0)
    compiled = (js._train_chunk._cache_size(), js._evaluate._cache_size())
    sizes = [len(rule.table)]
    for _ in range(2):
        rule = solver.train(rule, 160)
        rule = rule.updated(solver.evaluate())
        sizes.append(len(rule.table))
    assert sizes[-1] > sizes[0]  # the table grew, and its weights kept their shapes: nothing compiled anew
    assert (js._train_chunk._cache_size(), js._evaluate._cache_size()) == compiled


def test_the_training_env_shapes_each_step_by_the_cell_of_the_observation_it_was_taken_from():
    port, inner = jax_env(CAR)
    plain = js.SurrogateEnv(port, shape_reward=False)
    params = js.SurrogateParams(inner, js._default_weights(2), jnp.asarray(0.99, jnp.float32))
    action = jnp.asarray([2.0], jnp.float32)  # full throttle: over the speed limit, then into the lead car
    _, state = plain.reset(jax.random.PRNGKey(0), params)
    steps, s = [], state
    for t in range(50):
        before = np.asarray(port.get_obs(s.inner, inner))
        obs, s, reward, _, info = plain.step(jax.random.PRNGKey(t), s, action, params)
        steps.append((before, np.asarray(obs), float(reward), np.asarray(info["cost"], np.float64)))
    # a table with a different lambda(s) in every cell visited (cells of 1/8: the cell changes every few steps)
    cells = sorted({tuple(np.floor(b / 0.125).astype(int)) for b, _, _, _ in steps})
    table = tuple((c, (-1.0 - i, -0.5 - 2 * i)) for i, c in enumerate(cells))
    rule = StatewiseMultipliers(cell=0.125, table=table, constraints=2)
    fn, weights = js.array_surrogate(rule, 2, obs_dim=4)
    shaped = js.SurrogateEnv(port, shape_reward=True)
    step = jax.jit(shaped.step)
    params = params.replace(weights=weights, fn=fn)
    s, moved = state, 0
    for t, (before, after, reward, cost) in enumerate(steps):
        _, s, out, _, _ = step(jax.random.PRNGKey(t), s, action, params)
        want = rule.shaping(np.array([reward]), cost[None], before[None])[0]
        np.testing.assert_allclose(float(out), want, rtol=1e-5, atol=1e-5)
        if np.any(cost > 0) and rule.cell_of(after) != rule.cell_of(before):  # the next obs would give another lambda
            assert abs(rule.shaping(np.array([reward]), cost[None], after[None])[0] - want) > 1e-3
            moved += 1
    assert moved > 3 and sum(np.any(c > 0) for _, _, _, c in steps) > 10


@pytest.mark.parametrize(("learner", "env_id"), [("rejax:PPO", CAR), ("rejax:SAC", LINEAR)], ids=["PPO-car", "SAC-linear"])
def test_a_statewise_run_trains_on_its_table_and_a_stopped_run_resumes_to_the_same_records(tmp_path, learner, env_id):
    """On-policy (the training env's reward) and off-policy (the replay buffer's, its weights reset in checkpoints)."""
    store = ResultsStore(tmp_path)
    whole, stopped = _spec("whole", learner, env_id), _spec("stopped", learner, env_id)
    run_of(store, whole)
    records = records_of(store, whole)
    assert len(records) == 3 and records[0]["diagnostics"]["lam"] == 0.0
    assert records[-1]["diagnostics"]["lam"] < records[1]["diagnostics"]["lam"] < 0  # the table's most negative entry
    run = store.run(stopped)
    assert run_of(store, stopped, should_stop=lambda: len(run.records()) == 2) == "interrupted"
    assert [r.k for r in run.records()] == [0, 1]
    assert run_of(store, stopped) == "done"
    assert records_of(store, stopped) == records
    plain = _spec("plain", learner, env_id, algo="unconstrained")
    run_of(store, plain)  # the same seed, learner and env: from iteration 1 on only the table's surrogate differs
    unshaped = records_of(store, plain)
    assert records[0]["train_violation"] == unshaped[0]["train_violation"]
    assert [r["train_violation"] for r in records[1:]] != [r["train_violation"] for r in unshaped[1:]]
