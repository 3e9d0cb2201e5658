"""rejax (JAX) learners as inner solvers: found by name, trained on the surrogate with lam and rho traced (no compile
per outer iteration), every training step accounted, bootstrapping at a time limit, in-learner rules, the replay
buffer's surrogate at sampling, IPO's barrier as an array surrogate with t traced (a host-only shaping refused),
the exact safety layer refused when learned, repeatable and resumable runs (a layer's count of changed actions
included)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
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
from flax import struct  # noqa: E402
from gymnax.environments import environment, spaces  # noqa: E402
from jax_run_helpers import records_of, run_of, solver_of  # noqa: E402
from rejax import PPO  # noqa: E402

from icrl_bench import envs  # noqa: E402, F401
from icrl_bench.baselines import jax_solver as js  # noqa: E402
from icrl_bench.baselines.ipo import BarrierRule  # noqa: E402
from icrl_bench.baselines.multipliers import Multipliers, for_constraints, surrogate  # noqa: E402
from icrl_bench.baselines.solver import make_solver, writes_learner_logs  # noqa: E402
from icrl_bench.envs.jax import ConstrainedEnvironment  # noqa: E402
from icrl_bench.suite.context import RunContext  # noqa: E402
from icrl_bench.suite.registry import ALGORITHMS  # noqa: E402
from icrl_bench.suite.spec import Budget, RunSpec  # noqa: E402
from icrl_bench.suite.store import ResultsStore  # noqa: E402

PENDULUM = "icrl/ConstrainedPendulum-v1"
OFF_POLICY = {"fill_buffer": 60, "batch_size": 32}
KWARGS = {"rejax:PPO": {"num_envs": 4, "num_steps": 20, "num_minibatches": 4, "num_epochs": 2},
          "rejax:SAC": OFF_POLICY, "rejax:TD3": {**OFF_POLICY, "actor_kwargs": {"hidden_layer_sizes": [32]}},
          "rejax:DDPG": OFF_POLICY}
BUDGET = Budget(iterations=3, steps_per_iter=160, eval_episodes=2, eval_every=80)


def _spec(learner: str, algo: str = "al-rl", params: dict | None = None, seed: int = 1, benchmark: str = "rejax",
          kwargs: dict | None = None, budget: Budget = BUDGET, env_id: str = PENDULUM) -> RunSpec:
    params = {"rho0": 1.0, "c_rho": 1.5} if params is None and algo == "al-rl" else params or {}
    env_kwargs = {"max_episode_steps": 40} if env_id == PENDULUM else {}
    return RunSpec(benchmark, algo, ALGORITHMS.resolve(algo, params), env_id, seed, budget, learner=learner,
                   learner_kwargs=KWARGS[learner] if kwargs is None else kwargs, env_kwargs=env_kwargs)


def test_importing_the_baselines_imports_no_jax():
    code = "import sys, icrl_bench.baselines; print('jax' in sys.modules, 'rejax' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


def test_rejax_names_find_the_jax_solver_and_bad_options_are_refused(tmp_path):
    assert not writes_learner_logs("rejax:PPO") and writes_learner_logs("sbx:PPO") and writes_learner_logs("SAC")
    assert js.learner_options("rejax:ddpg", {})[0] is js.SuiteDDPG
    with pytest.raises(KeyError, match="Did you mean `rejax:PPO`"):
        js.learner_options("rejax:PPPO", {})
    with pytest.raises(KeyError, match="Did you mean `num_envs`"):
        js.learner_options("rejax:PPO", {"num_env": 4})
    with pytest.raises(ValueError, match="set by the suite"):
        js.learner_options("rejax:SAC", {"total_timesteps": 4})
    with pytest.raises(ValueError, match="fixed by DDPG"):
        js.learner_options("rejax:DDPG", {"num_critics": 2})
    with pytest.raises(ValueError, match="out of range"):
        js.learner_options("rejax:TD3", {"gamma": 1.0})
    with pytest.raises(ValueError, match="multiple of rejax:PPO's training iteration of 80 env steps"):
        solver_of(_spec("rejax:PPO", budget=Budget(iterations=1, steps_per_iter=100, eval_episodes=1)), tmp_path)
    env = gym.make(PENDULUM)
    with pytest.raises(ValueError, match="cannot run the learned safety layer"):
        make_solver(RunContext(_spec("rejax:PPO"), tmp_path / "c"), env, True)


def test_lam_and_rho_are_traced_so_outer_iterations_compile_nothing(tmp_path):
    solver = solver_of(_spec("rejax:PPO"), tmp_path)
    rule = Multipliers(lam=-0.5, rho=1.0, c_rho=2.0)
    rule = solver.train(rule, 160)
    solver.evaluate()
    compiled = (js._train_chunk._cache_size(), js._evaluate._cache_size())
    for lam in (-1.0, -3.0):
        rule = solver.train(Multipliers(lam=lam, rho=2.0 * rule.rho, c_rho=2.0), 160)
        solver.evaluate()
    again = solver_of(_spec("rejax:PPO", seed=7), tmp_path / "again")  # another run of the settings: the same programs
    again.train(rule, 160)
    again.evaluate()
    assert (js._train_chunk._cache_size(), js._evaluate._cache_size()) == compiled
    assert solver.env_steps == 480 and again.env_steps == 160
    lam, rho = solver.algo.env_params.weights
    assert float(lam[0]) == -3.0 and float(rho) == 4.0


def test_the_surrogate_env_accounts_every_step_as_the_sb3_accounting_does():
    port, inner = js.jax_env(PENDULUM, max_episode_steps=15, start="uniform")
    gamma, lam, rho = 0.9, -0.7, 2.0
    params = js.SurrogateParams(inner, (jnp.full(1, lam, jnp.float32), jnp.asarray(rho, jnp.float32)),
                                jnp.asarray(gamma, jnp.float32))
    shaped, plain = js.SurrogateEnv(port, shape_reward=True), js.SurrogateEnv(port, shape_reward=False)
    _, s_obs = shaped.reset(jax.random.PRNGKey(3), params)
    _, p_obs = plain.reset(jax.random.PRNGKey(3), params)
    costs, episodes, disc, dviol, viol = [], [], 1.0, 0.0, 0.0
    for t in range(40):  # two whole episodes and part of a third
        action = jnp.asarray([2.0 * np.sin(0.3 * t)], jnp.float32)
        _, s_obs, out, done, info = shaped.step(jax.random.PRNGKey(t), s_obs, action, params)
        _, p_obs, reward, _, _ = plain.step(jax.random.PRNGKey(t), p_obs, action, params)
        cost = float(info["cost"])
        assert float(out) == pytest.approx(surrogate(float(reward), cost, lam, rho), rel=1e-6)
        costs.append(cost)
        dviol, viol, disc = dviol + disc * cost, viol + cost, disc * gamma
        if done:
            episodes.append((dviol, viol))
            disc, dviol, viol = 1.0, 0.0, 0.0
    acc = jax.device_get(s_obs.acc)
    assert int(acc.steps) == 40 and float(acc.violation) == pytest.approx(sum(costs))
    assert 0 < int(acc.violation_steps) == sum(c > 0 for c in costs) < 40
    assert int(acc.ended) == len(episodes) == 2
    assert float(acc.ended_dviol) == pytest.approx(sum(d for d, _ in episodes), rel=1e-6)
    assert float(acc.ended_viol) == pytest.approx(sum(v for _, v in episodes))
    assert float(acc.episode_viol) == pytest.approx(viol) and float(acc.disc) == pytest.approx(disc)


def test_the_replay_buffer_forms_the_surrogate_of_the_current_weights_when_sampled():
    box = spaces.Box(-1.0, 1.0, (1,), jnp.float32)
    buffer = js.SurrogateBuffer.create(50, box, box, 2)
    n = 30
    rewards, costs = np.linspace(-1.0, 1.0, n, dtype=np.float32), np.abs(np.sin(np.arange(2 * n))).reshape(n, 2)
    batch = js.Transition(obs=jnp.arange(n, dtype=jnp.float32)[:, None], action=jnp.zeros((n, 1)),
                          reward=jnp.asarray(rewards), done=jnp.zeros(n, bool), next_obs=jnp.zeros((n, 1)),
                          cost=jnp.asarray(costs, jnp.float32))
    buffer = buffer.extend(batch)
    for lam, rho in (((0.0, 0.0), 0.0), ((-1.0, -0.25), 3.0)):
        weighted = buffer.replace(weights=(jnp.asarray(lam, jnp.float32), jnp.asarray(rho, jnp.float32)))
        mb = weighted.sample(64, jax.random.PRNGKey(0))
        idx = np.asarray(mb.obs[:, 0]).astype(int)
        assert idx.max() < n  # only the filled part is drawn
        want = surrogate(rewards[idx], costs[idx].astype(np.float64), lam, rho)
        np.testing.assert_allclose(np.asarray(mb.reward), want, rtol=1e-5, atol=1e-6)


@struct.dataclass
class _Time(environment.EnvState):
    time: int


@struct.dataclass
class _Limit(environment.EnvParams):
    max_steps_in_episode: int = 5


class Constant(ConstrainedEnvironment):
    """Reward 1 at every step, one observation, never terminated, truncated after 5 steps: with bootstrapping at the
    time limit the value of the (only) state is 1 / (1 - gamma); treating the limit as termination gives the mean
    truncated sum instead (2.6 for gamma = 0.9)."""

    @property
    def default_params(self) -> _Limit:
        return _Limit()

    def step_env(self, key: jax.Array, state: _Time, action: Any, params: _Limit) -> tuple:
        nxt = _Time(time=state.time + 1)
        done, info = self.signal(nxt, params, False, -jnp.ones(()))
        return self.get_obs(nxt), nxt, jnp.ones(()), done, info

    def reset_env(self, key: jax.Array, params: _Limit) -> tuple[jax.Array, _Time]:
        return self.get_obs(_Time(time=0)), _Time(time=0)

    def get_obs(self, state: _Time, params: Any = None, key: Any = None) -> jax.Array:
        return jnp.zeros(1, jnp.float32)

    def action_space(self, params: Any = None) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (1,), jnp.float32)

    def observation_space(self, params: Any = None) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (1,), jnp.float32)


GAMMA = 0.9
TRUE_VALUE = 1.0 / (1.0 - GAMMA)


def _trained(cls: type, iterations: int, **kwargs: Any) -> tuple[Any, Any]:
    env = Constant()
    params = js.SurrogateParams(env.default_params, js._default_weights(1), jnp.asarray(GAMMA, jnp.float32))
    algo = cls.create(env=js.SurrogateEnv(env, cls is js.SuitePPO), env_params=params, gamma=GAMMA,
                      learning_rate=3e-3, **kwargs)
    ts = jax.tree.map(js._strong, algo.init_state(jax.random.PRNGKey(0)))
    return algo, js._train_chunk(algo, ts, jnp.asarray(iterations, jnp.int32))


def test_ppo_bootstraps_at_the_time_limit_where_rejax_does_not():
    ppo = {"num_envs": 8, "num_steps": 10, "num_minibatches": 2, "num_epochs": 4}
    algo, ts = _trained(js.SuitePPO, 60, **ppo)
    value = float(algo.critic.apply(ts.critic_ts.params, jnp.zeros((1, 1)))[0])
    assert value == pytest.approx(TRUE_VALUE, rel=0.05)
    stock = PPO.create(env=Constant(), env_params=_Limit(), gamma=GAMMA, learning_rate=3e-3, **ppo)
    sts = jax.jit(lambda a, t: jax.lax.fori_loop(0, 60, lambda _, x: a.train_iteration(x), t))(
        stock, stock.init_state(jax.random.PRNGKey(0)))
    assert float(stock.critic.apply(sts.critic_ts.params, jnp.zeros((1, 1)))[0]) < 0.4 * TRUE_VALUE  # rejax's: ~2.7


@pytest.mark.parametrize("cls", [js.SuiteSAC, js.SuiteTD3], ids=["SAC", "TD3"])
def test_off_policy_targets_bootstrap_at_the_time_limit(cls):
    algo, ts = _trained(cls, 2000, fill_buffer=64, batch_size=64, buffer_size=4000)  # 2000 critic updates each
    qs = algo.vmap_critic(ts.critic_ts.params, jnp.zeros((1, 1)), jnp.zeros((1, 1)))
    assert float(jnp.min(qs)) > 0.75 * TRUE_VALUE  # the truncated sums would give ~2.6
    assert int(ts.replay_buffer.num_entries) == 2000 * algo.num_envs * (algo.policy_delay if cls is js.SuiteTD3 else 1)
    assert not bool(ts.replay_buffer.data.done.any())  # a time limit is stored as no termination


def test_an_in_learner_rule_moves_inside_the_iteration(tmp_path):
    spec = _spec("rejax:PPO", algo="lagrangian", params={"lr": 0.5, "update_every": 80})
    store = ResultsStore(tmp_path)
    run_of(store, spec)
    curve = store.run(spec).curve()
    first = [row["lam"] for row in curve if row["k"] == 0]
    # 4 envs of 40-step episodes: none ends in the first window (no move), all 4 in the second (a dual step)
    assert len(first) == 2 and first[0] == 0.0 and first[1] < 0.0
    still = _spec("rejax:PPO", algo="lagrangian", params={"lr": 0.5}, benchmark="outer")
    run_of(store, still)
    assert {row["lam"] for row in store.run(still).curve() if row["k"] == 0} == {0.0}


def _policy_moves(spec: RunSpec, tmp_path: Any) -> list[float]:
    """The largest change of any actor weight in each outer iteration of `spec`'s run (the same multipliers)."""
    solver = solver_of(spec, tmp_path)
    moves = []
    for _ in range(spec.budget.iterations):
        before = [np.asarray(w) for w in jax.tree.leaves(solver.ts.actor_ts.params)]
        solver.train(Multipliers(lam=-0.5, rho=1.0), spec.budget.steps_per_iter)
        moves.append(max(float(np.abs(np.asarray(w) - b).max())
                         for w, b in zip(jax.tree.leaves(solver.ts.actor_ts.params), before, strict=True)))
    return moves


def test_an_annealed_step_size_leaves_the_last_iteration_a_fraction_of_the_first_ones_move(tmp_path):
    # the step size falls linearly to 0 over the 3 iterations (means 5/6, 1/2, 1/6 of it): the last one moves the
    # policy a fifth as much as the constant step size does, the first about as much
    plain = _policy_moves(_spec("rejax:PPO"), tmp_path / "plain")
    annealed = _policy_moves(_spec("rejax:PPO", kwargs={**KWARGS["rejax:PPO"], "anneal_lr": True}), tmp_path / "a")
    assert annealed[0] > 0.7 * plain[0] and annealed[2] < 0.25 * plain[2]
    assert annealed[0] > annealed[1] > annealed[2] > 0.0
    with pytest.raises(KeyError, match="anneal_lr"):  # PPO's option only
        js.learner_options("rejax:SAC", {"anneal_lr": True})


IPO = {"t0": 1.0, "c_t": 2.0, "eps": 0.1}
LINEAR, CAR = "icrl/LinearSystem-v0", "icrl/CarFollowing-v0"
CASES = [("rejax:PPO", "al-rl", None, PENDULUM), ("rejax:SAC", "lagrangian", {"lr": 0.5, "update_every": 80}, PENDULUM),
         ("rejax:TD3", "al-rl", None, PENDULUM), ("rejax:DDPG", "al-rl", None, PENDULUM),
         ("rejax:PPO", "ipo", IPO, PENDULUM), ("rejax:SAC", "ipo", IPO, PENDULUM),
         ("rejax:PPO", "safety-layer", {"model": "exact", "filter": "invariant"}, LINEAR),
         ("rejax:SAC", "safety-layer", {"model": "exact", "filter": "cbf"}, CAR),
         ("rejax:PPO", "lagrangian", {"lr": 1.0}, LINEAR, {**KWARGS["rejax:PPO"], "anneal_lr": True})]
"""(learner, algorithm, its params, env id[, learner_kwargs]): the last one's annealed step size is in its checkpoint."""


@pytest.mark.parametrize("case", CASES, ids=[f"{c[0][6:]}-{c[1]}{'-annealed' if len(c) > 4 else ''}" for c in CASES])
def test_runs_repeat_exactly_and_a_stopped_run_resumes_to_the_same_records(tmp_path, case):
    learner, algo, params, env_id, kwargs = (*case, None)[:5]
    store = ResultsStore(tmp_path)
    whole, again, stopped = (_spec(learner, algo, params, benchmark=b, env_id=env_id, kwargs=kwargs)
                             for b in ("whole", "again", "stopped"))
    run_of(store, whole)
    run_of(store, again)
    assert len(records_of(store, whole)) == 3 and records_of(store, whole) == records_of(store, again)
    assert store.run(whole).curve() == store.run(again).curve() and len(store.run(whole).curve()) == 6
    last = records_of(store, whole)[-1]
    assert last["env_steps"] == 480
    if algo == "safety-layer":  # its count of changed actions is checkpointed too
        assert last["diagnostics"]["projected_steps"] > records_of(store, whole)[0]["diagnostics"]["projected_steps"] > 0
    else:
        assert last["train_violation_steps"] > 0
    run = store.run(stopped)
    assert run_of(store, stopped, should_stop=lambda: len(run.records()) == 2) == "interrupted"
    assert [r.k for r in run.records()] == [0, 1]
    assert run_of(store, stopped) == "done"
    assert records_of(store, stopped) == records_of(store, whole) and run.curve() == store.run(whole).curve()
    other = _spec(learner, algo, params, seed=2, benchmark="seed2", env_id=env_id, kwargs=kwargs)
    run_of(store, other)
    assert records_of(store, other) != records_of(store, whole)


def test_the_listed_rejax_learners_are_the_ones_the_solver_builds():
    from icrl_bench.baselines.jax_solver import ALGORITHMS as REJAX
    from icrl_bench.baselines.learners import learner_names
    from icrl_bench.baselines.solver import REJAX_LEARNERS

    assert sorted(name.lower() for name in REJAX_LEARNERS) == sorted(f"rejax:{key}" for key in REJAX)
    assert set(REJAX_LEARNERS) <= set(learner_names())


@pytest.mark.parametrize("m", [1, 2])
def test_the_jax_barrier_equals_the_numpy_shaping(m):
    rng = np.random.default_rng(m)
    reward = rng.normal(size=200)
    cost = np.abs(rng.normal(scale=0.2, size=(200, m))) * (rng.random((200, m)) < 0.6)  # zeros, inside eps and past
    for t, eps in ((1.0, 0.1), (4.0, 0.5), (37.0, 0.25)):
        rule = for_constraints(BarrierRule(t=t, eps=eps), m)
        fn, weights = js.array_surrogate(rule, m)
        got = jax.jit(lambda r, c, w, fn=fn: fn(jnp, r, c, w))(jnp.asarray(reward, jnp.float32),
                                                                 jnp.asarray(cost, jnp.float32), weights)
        want = rule.shaping(reward, cost if m > 1 else cost[:, 0], np.zeros((200, 1)))
        np.testing.assert_allclose(np.asarray(got), want, rtol=2e-5, atol=2e-5 * t)
        assert not np.allclose(want, reward)  # the barrier shapes these steps


def test_the_replay_buffer_samples_the_barrier_of_the_current_t():
    box = spaces.Box(-1.0, 1.0, (1,), jnp.float32)
    n, rng = 30, np.random.default_rng(0)
    rewards, costs = rng.normal(size=n).astype(np.float32), np.abs(rng.normal(scale=0.2, size=(n, 1))).astype(np.float32)
    buffer = js.SurrogateBuffer.create(50, box, box, 1).extend(js.Transition(
        obs=jnp.arange(n, dtype=jnp.float32)[:, None], action=jnp.zeros((n, 1)), reward=jnp.asarray(rewards),
        done=jnp.zeros(n, bool), next_obs=jnp.zeros((n, 1)), cost=jnp.asarray(costs)))
    for t in (1.0, 8.0):
        rule = BarrierRule(t=t, eps=0.1)
        fn, weights = js.array_surrogate(rule, 1)
        mb = buffer.replace(weights=weights, fn=fn).sample(64, jax.random.PRNGKey(0))
        idx = np.asarray(mb.obs[:, 0]).astype(int)
        want = rule.shaping(rewards[idx].astype(np.float64), costs[idx, 0].astype(np.float64), None)
        np.testing.assert_allclose(np.asarray(mb.reward), want, rtol=2e-5, atol=2e-4 * t)


def test_a_growing_t_is_traced_so_ipo_iterations_compile_once(tmp_path):
    solver = solver_of(_spec("rejax:PPO", algo="ipo", params=IPO), tmp_path)
    before = js._train_chunk._cache_size()
    rule = solver.train(BarrierRule(t=1.0, c_t=2.0, eps=0.1), 160)
    solver.evaluate()
    compiled = (js._train_chunk._cache_size(), js._evaluate._cache_size())
    assert compiled[0] <= before + 1  # the barrier's program, at most, is new
    for _ in range(2):  # t = 2, then 4
        rule = solver.train(rule.updated(solver.evaluate()), 160)
        solver.evaluate()
    assert (js._train_chunk._cache_size(), js._evaluate._cache_size()) == compiled
    params = solver.algo.env_params
    assert params.fn is js.array_surrogate(rule, 1)[0] and float(params.weights[0]) == rule.t == 4.0
    cost = jnp.asarray([[0.0], [0.05], [1.0]], jnp.float32)
    shaped = np.asarray(params.fn(jnp, jnp.zeros(3), cost, params.weights))
    np.testing.assert_allclose(shaped, rule.shaping(np.zeros(3), np.asarray(cost[:, 0], np.float64), None), rtol=1e-5)
    assert shaped[0] == 0.0 and shaped[2] < shaped[1] < 0.0  # eq. 8 at lam = rho = 0 would give 0 for all three


@pytest.mark.parametrize("learner", ["rejax:PPO", "rejax:TD3"])
def test_an_ipo_run_trains_on_the_barrier_not_the_task_reward(tmp_path, learner):
    store = ResultsStore(tmp_path)
    ipo, plain = _spec(learner, algo="ipo", params=IPO), _spec(learner, algo="unconstrained")
    run_of(store, ipo)
    run_of(store, plain)
    barrier, unshaped = records_of(store, ipo), records_of(store, plain)
    assert len(barrier) == len(unshaped) == 3
    # the same seed, learner and env: only the surrogate differs, so the do-nothing surrogate would repeat `unshaped`
    assert [r["train_violation"] for r in barrier] != [r["train_violation"] for r in unshaped]


def test_rejax_reward_normalisation_is_refused_before_a_run():
    from icrl_bench.baselines.jax_solver import learner_options

    with pytest.raises(ValueError, match=r"`normalize_rewards` = true does not run with rejax 0\.1\.3"):
        learner_options("rejax:PPO", {"normalize_rewards": True})
    assert learner_options("rejax:PPO", {"normalize_rewards": False})[1] == {"normalize_rewards": False}
