"""The suite's evaluation (baselines/evaluation.py) as one jitted rollout of a JAX port: the deterministic policy from
fixed starts, each episode to its end (terminated or truncated), the mean return, sum_t Relu(g) and
sum_t gamma^t Relu(g) (each constraint's, with m > 1)."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp

from icrl_bench.envs.jax.base import ConstrainedEnvironment
from icrl_bench.envs.targets import eval_seed


class JaxEvaluation(NamedTuple):
    """Means over the episodes: the undiscounted return, sum_t Relu(g) and sum_t gamma^t Relu(g) (arrays of m)."""

    ret: jax.Array
    violation: jax.Array
    discounted_violation: jax.Array


def evaluate(env: ConstrainedEnvironment, params: Any, policy_fn: Callable[[jax.Array], jax.Array], starts: Any,
             gamma: float, key: jax.Array | None = None) -> JaxEvaluation:
    """`policy_fn(obs) -> action` (deterministic, jax-traceable) from each of `starts` (a batch of states, leading axis
    the episode), `params.max_steps_in_episode` steps at most; `key` drives a stochastic env (the grid's slip)."""
    steps = int(params.max_steps_in_episode)
    n = jax.tree.leaves(starts)[0].shape[0]
    keys = jax.random.split(jax.random.PRNGKey(0) if key is None else key, n)
    return _evaluate(env, policy_fn, steps, params, starts, jnp.asarray(gamma), keys)


@partial(jax.jit, static_argnames=("env", "policy_fn", "steps"))
def _evaluate(env: ConstrainedEnvironment, policy_fn: Callable[[jax.Array], jax.Array], steps: int, params: Any,
              starts: Any, gamma: jax.Array, keys: jax.Array) -> JaxEvaluation:
    def episode(start: Any, key: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        def step(carry: tuple, key: jax.Array) -> tuple[tuple, None]:
            state, obs, running, disc, ret, viol, dviol = carry
            obs, state, reward, done, info = env.step_env(key, state, policy_fn(obs), params)
            cost = jnp.where(running, info["cost"], 0.0)
            carry = (state, obs, running & ~done, disc * gamma, ret + jnp.where(running, reward, 0.0), viol + cost,
                     dviol + disc * cost)
            return carry, None

        zero = jnp.zeros(env.n_constraints) if env.n_constraints > 1 else jnp.zeros(())
        carry = (start, env.get_obs(start, params), jnp.asarray(True), jnp.ones(()), jnp.zeros(()), zero, zero)
        (_, _, _, _, ret, viol, dviol), _ = jax.lax.scan(step, carry, jax.random.split(key, steps))
        return ret, viol, dviol

    ret, viol, dviol = jax.vmap(episode)(starts, keys)
    return JaxEvaluation(ret.mean(), viol.mean(axis=0), dviol.mean(axis=0))


def evaluation_starts(env: ConstrainedEnvironment, gym_env: gym.Env, episodes: int) -> Any:
    """The suite's fixed evaluation starts as a batch of the port's states: Gymnasium's `reset(seed=eval_seed(i))`
    of `gym_env` (the same env id and kwargs), read into the port's state, so both paths start from the same states."""
    states = []
    for i in range(episodes):
        gym_env.reset(seed=eval_seed(i))
        states.append(env.state_from_gymnasium(gym_env.unwrapped))
    return jax.tree.map(lambda *xs: jnp.stack(xs), *states)
