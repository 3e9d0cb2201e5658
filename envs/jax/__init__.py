"""JAX ports of the small icrl/ envs, as gymnax environments (pure `step_env`/`reset_env` functions of a state and
params), for learners that run whole rollouts under `jax.jit`. Importing this package imports jax; `icrl_bench.envs`
never imports it.

`jax_env(env_id, **env_kwargs)` gives (env, params) for a registered Gymnasium id and its constructor kwargs (the
registered kwargs and time limit come from Gymnasium's registry, as `gym.make` applies them). The Gymnasium env is
the reference: tests/test_jax_envs.py steps both side by side. Each step's info holds "constraint" (h), "cost"
(Relu(h)), "terminated", "truncated" (the time limit), "discount" and, from `step`, "next_obs" (see envs/jax/base.py:
a learner must bootstrap at a truncation, from "next_obs"). `evaluate` is the suite's evaluation as one jitted
rollout, `evaluation_starts` the suite's fixed evaluation starts as the port's states.
"""

from __future__ import annotations

import importlib
from typing import Any

import gymnasium as gym

import icrl_bench.envs  # noqa: F401  (registers the icrl/ ids whose specs give the kwargs and time limits)
from icrl_bench.envs.jax.base import ConstrainedEnvironment
from icrl_bench.envs.jax.evaluation import JaxEvaluation, evaluate, evaluation_starts

__all__ = ["JAX_IDS", "ConstrainedEnvironment", "JaxEvaluation", "evaluate", "evaluation_starts", "jax_env"]

_PORTS = {
    "icrl/Grid-v0": ("icrl_bench.envs.jax.grid", "make"),
    "icrl/GridTwoConstraints-v0": ("icrl_bench.envs.jax.grid", "make_two_constraints"),
    "icrl/LinearSystem-v0": ("icrl_bench.envs.jax.linear_system", "make_one"),
    "icrl/LinearSystemTwoConstraints-v0": ("icrl_bench.envs.jax.linear_system", "make_two"),
    "icrl/CarFollowing-v0": ("icrl_bench.envs.jax.car_following", "make"),
    "icrl/ConstrainedPendulum-v1": ("icrl_bench.envs.jax.pendulum", "make"),
    "icrl/ConstrainedPendulum-v0": ("icrl_bench.envs.jax.pendulum", "make"),
}
"""Registered id -> (module, factory(max_episode_steps, **kwargs)) of its port."""
JAX_IDS = tuple(_PORTS)


def jax_env(env_id: str, max_episode_steps: int | None = None, **env_kwargs: Any) -> tuple[ConstrainedEnvironment, Any]:
    """(env, params) of the JAX port of `env_id` with the Gymnasium constructor's `env_kwargs` (over the registered
    ones) and the registered time limit (or `max_episode_steps`); a ValueError names the ids that have a port."""
    if env_id not in _PORTS:
        raise ValueError(f"no JAX port of {env_id!r}; the ids with one: {', '.join(JAX_IDS)}")
    spec = gym.spec(env_id)
    module, factory = _PORTS[env_id]
    steps = spec.max_episode_steps if max_episode_steps is None else max_episode_steps
    return getattr(importlib.import_module(module), factory)(steps, **{**spec.kwargs, **env_kwargs})
