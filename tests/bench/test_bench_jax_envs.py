"""Throughput of the JAX ports (envs/jax/) against their Gymnasium envs' Python stepping (run with --benchmark-enable
-s; set XLA_FLAGS=--xla_force_host_platform_device_count=1 to keep jax on one device).

Each round takes the same pre-drawn random actions on both sides, with resets (Gymnasium: `reset(seed=...)` when an
episode ends; the port: gymnax's auto-reset inside `step`). The port runs as one jitted `lax.scan`, a single env and a
vmapped batch of `BATCH`; compile time is excluded (a warm-up call), and every rate is CPU time of this process
(time.process_time, all its threads), median of `ROUNDS` alternating rounds, printed as a ratio to Gymnasium's.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable, Iterator
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("gymnax", reason="the JAX ports need the `jax` extra")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from icrl_bench.envs.jax import jax_env  # noqa: E402

ROUNDS = 5
BATCH = 256
CASES = {  # (env id, kwargs) -> steps per round (the batch takes BATCH x steps / 10 env steps)
    ("icrl/Grid-v0", ()): 20_000,
    ("icrl/LinearSystem-v0", ()): 20_000,
    ("icrl/CarFollowing-v0", ()): 20_000,
    ("icrl/ConstrainedPendulum-v1", (("start", "uniform"),)): 10_000,
    ("icrl/ConstrainedPendulum-v1", ()): 2_000,
}
RESET_BOUND = {("icrl/ConstrainedPendulum-v1", ())}
"""Feasible starts: each start's certificate (about 5 candidates of 200 controller steps with 140-step look-aheads)
dominates both sides, and a vmapped batch redraws until its unluckiest episode has one: no speed-up asserted."""


def _gym_round(env: gym.Env, actions: list) -> float:
    seed = 0
    start = time.process_time()
    env.reset(seed=seed)
    for action in actions:
        _, _, terminated, truncated, _ = env.step(action)
        if terminated or truncated:
            seed += 1
            env.reset(seed=seed)
    return time.process_time() - start


def _scan(env: Any) -> Callable[[jax.Array, jax.Array, Any], jax.Array]:
    """A jitted rollout of `actions` (leading axis time) with auto-reset; returns the summed cost (so nothing is
    optimised away). The params are an argument, traced as a learner passes them (closed over, XLA would fold them:
    the grid's slip = 0 would drop its random draws)."""
    def rollout(key: jax.Array, actions: jax.Array, params: Any) -> jax.Array:
        key, key_reset = jax.random.split(key)
        _, state = env.reset(key_reset, params)

        def step(carry: tuple, action: jax.Array) -> tuple[tuple, None]:
            state, key, total = carry
            key, key_step = jax.random.split(key)
            _, state, _, _, info = env.step(key_step, state, action, params)
            return (state, key, total + jnp.sum(info["cost"])), None

        (_, _, total), _ = jax.lax.scan(step, (state, key, jnp.zeros(())), actions)
        return total

    return jax.jit(rollout)


def _jax_round(fn: Callable, key: jax.Array, actions: jax.Array, params: Any) -> float:
    start = time.process_time()
    jax.block_until_ready(fn(key, actions, params))
    return time.process_time() - start


@pytest.fixture(scope="module")
def table() -> Iterator[dict[str, tuple[float, float, float]]]:
    rows: dict[str, tuple[float, float, float]] = {}
    yield rows
    if rows:
        print(f"\nJAX ports against Gymnasium, CPU steps/s of one process (load average {os.getloadavg()[0]:.2f}, "
              f"{jax.device_count()} jax device(s), median of {ROUNDS} rounds, compile excluded)")
        print(f"| env | Gymnasium | JAX scan, 1 env | ratio | JAX scan, vmap {BATCH} | ratio |")
        print("|---|---:|---:|---:|---:|---:|")
        for name, (gym_rate, one, batch) in rows.items():
            print(f"| {name} | {gym_rate:,.0f} | {one:,.0f} | {one / gym_rate:.2f}x | {batch:,.0f} | "
                  f"{batch / gym_rate:.1f}x |")


@pytest.mark.parametrize(("env_id", "kwargs"), list(CASES), ids=[f"{i}{dict(k) or ''}" for i, k in CASES])
def test_jax_port_throughput(benchmark: Any, table: dict, env_id: str, kwargs: tuple) -> None:
    steps = CASES[(env_id, kwargs)]
    gym_env = gym.make(env_id, **dict(kwargs))
    env, params = jax_env(env_id, **dict(kwargs))
    gym_env.action_space.seed(0)
    actions = [gym_env.action_space.sample() for _ in range(steps)]
    one = jnp.asarray(np.stack(actions))
    batch_steps = steps // 10
    batch = one[np.random.default_rng(0).integers(steps, size=(batch_steps, BATCH))]  # the same actions, resampled
    rollout = _scan(env)
    batched = jax.jit(jax.vmap(rollout, in_axes=(0, 1, None)))
    keys = jax.random.split(jax.random.PRNGKey(0), BATCH)
    key = jax.random.PRNGKey(0)
    jax.block_until_ready((rollout(key, one, params), batched(keys, batch, params)))  # compile
    benchmark.pedantic(lambda: jax.block_until_ready(rollout(key, one, params)), rounds=ROUNDS, iterations=1)  # wall
    gym_cpu, one_cpu, batch_cpu = [], [], []
    for _ in range(ROUNDS):
        gym_cpu.append(_gym_round(gym_env, actions))
        one_cpu.append(_jax_round(rollout, key, one, params))
        batch_cpu.append(_jax_round(batched, keys, batch, params))
    gym_rate = steps / statistics.median(gym_cpu)
    one_rate = steps / statistics.median(one_cpu)
    batch_rate = batch_steps * BATCH / statistics.median(batch_cpu)
    table[f"{env_id}{dict(kwargs) or ''}"] = (gym_rate, one_rate, batch_rate)
    benchmark.extra_info.update(gym_steps_per_s=gym_rate, jax_steps_per_s=one_rate, jax_batch_steps_per_s=batch_rate)
    if (env_id, kwargs) not in RESET_BOUND:
        assert batch_rate > gym_rate, f"{env_id}: a vmapped batch of {BATCH} steps slower than Gymnasium's Python loop"
