"""The suite's evaluation (baselines/evaluation.py) as one jitted rollout of a JAX port: the deterministic policy from
fixed starts, each episode to its end (terminated or truncated), the mean return, sum_t Relu(g) and
sum_t gamma^t Relu(g) (each constraint's, with m > 1), and where it violated (`state_costs`: the rollout returns each
step's observation and cost in fixed shapes, the violating steps are picked out on the host)."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from icrl_bench.envs.jax.base import ConstrainedEnvironment
from icrl_bench.envs.targets import eval_seed


class JaxEvaluation(NamedTuple):
    """Means over the episodes: the undiscounted return, sum_t Relu(g) and sum_t gamma^t Relu(g) (arrays of m); and
    `state_costs`, one (observation the step was taken from, gamma^t Relu(g) / episodes) per violating step, as
    `Evaluation.state_costs` (see `state_costs`)."""

    ret: jax.Array
    violation: jax.Array
    discounted_violation: jax.Array
    state_costs: tuple[tuple[np.ndarray, float | np.ndarray], ...] = ()


def evaluate(env: ConstrainedEnvironment, params: Any, policy_fn: Callable[[jax.Array], jax.Array], starts: Any,
             gamma: float, key: jax.Array | None = None) -> JaxEvaluation:
    """`policy_fn(obs) -> action` (deterministic, jax-traceable) from each of `starts` (a batch of states, leading axis
    the episode), `params.max_steps_in_episode` steps at most; `key` drives a stochastic env (the grid's slip)."""
    steps = int(params.max_steps_in_episode)
    n = jax.tree.leaves(starts)[0].shape[0]
    keys = jax.random.split(jax.random.PRNGKey(0) if key is None else key, n)
    ret, viol, dviol, before, cost = _evaluate(env, policy_fn, steps, params, starts, jnp.asarray(gamma), keys)
    return JaxEvaluation(ret, viol, dviol, state_costs(*jax.device_get((before, cost)), float(gamma)))


@partial(jax.jit, static_argnames=("env", "policy_fn", "steps"))
def _evaluate(env: ConstrainedEnvironment, policy_fn: Callable[[jax.Array], jax.Array], steps: int, params: Any,
              starts: Any, gamma: jax.Array, keys: jax.Array) -> tuple[jax.Array, ...]:
    """The means of `JaxEvaluation` and, per episode and step, the observation the step was taken from (flattened)
    and its Relu(g) (0 once the episode ended)."""
    def episode(start: Any, key: jax.Array) -> tuple[jax.Array, ...]:
        def step(carry: tuple, key: jax.Array) -> tuple[tuple, tuple[jax.Array, jax.Array]]:
            state, obs, running, disc, ret, viol, dviol = carry
            before = jnp.ravel(obs)
            obs, state, reward, done, info = env.step_env(key, state, policy_fn(obs), params)
            cost = jnp.where(running, info["cost"], 0.0)
            carry = (state, obs, running & ~done, disc * gamma, ret + jnp.where(running, reward, 0.0), viol + cost,
                     dviol + disc * cost)
            return carry, (before, cost)

        zero = jnp.zeros(env.n_constraints) if env.n_constraints > 1 else jnp.zeros(())
        carry = (start, env.get_obs(start, params), jnp.asarray(True), jnp.ones(()), jnp.zeros(()), zero, zero)
        (_, _, _, _, ret, viol, dviol), (before, cost) = jax.lax.scan(step, carry, jax.random.split(key, steps))
        return ret, viol, dviol, before, cost

    ret, viol, dviol, before, cost = jax.vmap(episode)(starts, keys)
    return ret.mean(), viol.mean(axis=0), dviol.mean(axis=0), before, cost


def state_costs(before: np.ndarray, cost: np.ndarray, gamma: float) -> tuple[tuple[np.ndarray, float | np.ndarray], ...]:
    """`Evaluation.state_costs` from a jitted rollout's per-step arrays: `before` (episodes, steps, d), the observation
    each step was taken from, and `cost` (episodes, steps) or (episodes, steps, m), its Relu(g), 0 once the episode
    ended. One (observation, gamma^t Relu(g) / episodes) per step where some Relu(g) > 0, in the order the SB3
    evaluation (baselines/evaluation.py) appends them (step by step, episode by episode within a step), gamma^t and
    the product in float64 as there; the cost a float for one constraint, an array of m for several."""
    before, cost = np.asarray(before), np.asarray(cost, dtype=np.float64)
    n, steps = cost.shape[:2]
    cost = cost.reshape(n, steps, -1)
    disc = np.cumprod(np.concatenate([[1.0], np.full(max(steps - 1, 0), float(gamma))]))  # gamma^t, as disc *= gamma
    t_idx, i_idx = np.nonzero(np.any(cost > 0, axis=-1).T)  # step-major: t, then the episode
    one = cost.shape[-1] == 1
    return tuple((before[i, t].copy(), float(disc[t] * cost[i, t, 0] / n) if one else disc[t] * cost[i, t] / n)
                 for t, i in zip(t_idx.tolist(), i_idx.tolist(), strict=True))


def evaluation_starts(env: ConstrainedEnvironment, gym_env: gym.Env, episodes: int) -> Any:
    """The suite's fixed evaluation starts as a batch of the port's states: Gymnasium's `reset(seed=eval_seed(i))`
    of `gym_env` (the same env id and kwargs), read into the port's state, so both paths start from the same states."""
    states = []
    for i in range(episodes):
        gym_env.reset(seed=eval_seed(i))
        states.append(env.state_from_gymnasium(gym_env.unwrapped))
    return jax.tree.map(lambda *xs: jnp.stack(xs), *states)
