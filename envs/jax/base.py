"""What every JAX port shares: gymnax's `Environment` with the suite's constraint signal and a separate time limit.

`step_env` of a port returns, as gymnax's do, (obs, state, reward, done, info), with done = terminated or truncated
(so gymnax's auto-reset starts a new episode at the time limit too). Its info holds what gymnax's `done` conflates:
- "constraint": h of the step (<= 0 safe), "cost": Relu(h); arrays of m entries for an env with m constraints;
- "terminated": the task ended (the grid's goal); no bootstrap from the next state;
- "truncated": the time limit was reached (Gymnasium's TimeLimit: elapsed >= max_steps_in_episode, also when
  terminated on the same step); a learner must bootstrap there, unlike rejax, which treats every `done` as terminal;
- "discount": 1 - terminated, gymnax's convention.
`step` adds "next_obs", the observation the step produced before any auto-reset, which is what a learner bootstraps
from at a truncation (the returned obs is then already the next episode's first).
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
from gymnax.environments import environment


class ConstrainedEnvironment(environment.Environment):
    """A gymnax environment whose info carries the constraint signal and the terminated/truncated split."""

    n_constraints: int = 1
    safety_filters: tuple[str, ...] = ()
    """The safety layer's filters (`SafetySettings.filter`) this port runs with its exact model (envs/jax/safety.py)."""

    @partial(jax.jit, static_argnames=("self",))
    def step(self, key: jax.Array, state: Any, action: Any, params: Any = None
             ) -> tuple[jax.Array, Any, jax.Array, jax.Array, dict[str, jax.Array]]:
        """gymnax's step with auto-reset; info also holds "next_obs" (the step's own observation, before the reset)."""
        if params is None:
            params = self.default_params
        key_step, key_reset = jax.random.split(key)
        obs_st, state_st, reward, done, info = self.step_env(key_step, state, action, params)
        # a cond, not gymnax's select of both: unbatched, the start is drawn only at an episode's end (under vmap it
        # becomes the select again, and `reset_where` keeps a costly start's loop to the episodes that need one)
        obs, state = jax.lax.cond(done, lambda: self.reset_where(key_reset, params, done), lambda: (obs_st, state_st))
        return obs, state, reward, done, {**info, "next_obs": obs_st}

    def batch_step(self, keys: jax.Array, state: Any, action: Any, params: Any
                   ) -> tuple[jax.Array, Any, jax.Array, jax.Array, dict[str, jax.Array]]:
        """`step` of a batch of envs (one key, state and action per lane): vmapped `step`. A port whose start is a
        costly rejection loop overrides it to draw the batch's new starts from one pool (envs/jax/pendulum.py)."""
        return jax.vmap(self.step, in_axes=(0, 0, 0, None))(keys, state, action, params)

    def reset_where(self, key: jax.Array, params: Any, needed: jax.Array) -> tuple[jax.Array, Any]:
        """A start for the auto-reset, used only where `needed`. Draws it always (cheap starts); a port whose start is
        a costly rejection loop overrides this so that the loop runs only while some episode needs a start."""
        del needed
        return self.reset_env(key, params)

    def constraint(self, state: Any, params: Any) -> jax.Array:
        """h of `state` (what Gymnasium's reset reports for a start, where the env defines it)."""
        raise NotImplementedError

    def signal(self, state: Any, params: Any, terminated: jax.Array, h: jax.Array
               ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """done and the info of a step that produced `state`, with constraint h."""
        truncated = jnp.asarray(state.time >= params.max_steps_in_episode)
        terminated = jnp.asarray(terminated)
        info = {"constraint": h, "cost": jnp.maximum(h, 0.0), "terminated": terminated, "truncated": truncated,
                "discount": 1.0 - terminated.astype(jnp.result_type(float))}
        return terminated | truncated, info

    def is_terminal(self, state: Any, params: Any) -> jax.Array:
        """gymnax's terminal test: the time limit (the grid adds its goal)."""
        return jnp.asarray(state.time >= params.max_steps_in_episode)


def scalar_action(action: jax.Array, bound: jax.Array | float) -> jax.Array:
    """A one-entry Box action as a scalar in the state's float type, clipped to [-bound, bound] (the reference clips
    `float(action[0])`, a float64: a float32 action times a float param would otherwise stay float32 under x64)."""
    return jnp.clip(jnp.reshape(jnp.asarray(action, jnp.result_type(float)), (-1,))[0], -bound, bound)
