"""JAX port of `icrl/LinearSystem-v0` and `icrl/LinearSystemTwoConstraints-v0` (envs/linear_system.py, the reference).

z' = A z + B clip(a), reward -(z'Qz + a'Ra) of the pre-step state, h = max_i z'_i (or [z'_1, z'_2] with two
constraints), the fixed start `initial_state`, never terminated, truncated after `max_steps_in_episode` steps.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces

from icrl_bench.envs.jax.base import ConstrainedEnvironment, scalar_action
from icrl_bench.envs.linear_system import ACTION_BOUND, DEFAULT_INITIAL_STATE, HORIZON, LQREnv


@struct.dataclass
class LinearSystemState(environment.EnvState):
    z: jax.Array
    time: int


@struct.dataclass
class LinearSystemParams(environment.EnvParams):
    initial_state: tuple[float, float] = DEFAULT_INITIAL_STATE
    action_bound: float = ACTION_BOUND
    max_steps_in_episode: int = HORIZON


class LinearSystem(ConstrainedEnvironment):
    """Example 1; `n_constraints = 2` reports z'_1 and z'_2 apart instead of their maximum."""

    safety_filters = ("one-step", "invariant", "cbf")

    def __init__(self, n_constraints: int = 1) -> None:
        super().__init__()
        if n_constraints not in (1, 2):
            raise ValueError(f"the linear system has 1 (max_i z_i) or 2 (z_1, z_2) constraints, got {n_constraints}")
        self.n_constraints = n_constraints
        self._A, self._b, self._Q, self._r = LQREnv.A, LQREnv.B[:, 0], LQREnv.Q, float(LQREnv.R[0, 0])

    @property
    def default_params(self) -> LinearSystemParams:
        return LinearSystemParams()

    def step_env(self, key: jax.Array, state: LinearSystemState, action: jax.Array, params: LinearSystemParams
                 ) -> tuple[jax.Array, LinearSystemState, jax.Array, jax.Array, dict[str, jax.Array]]:
        a = scalar_action(action, params.action_bound)
        z = state.z
        reward = -(z @ jnp.asarray(self._Q, z.dtype) @ z + self._r * a * a)
        nxt = LinearSystemState(z=jnp.asarray(self._A, z.dtype) @ z + jnp.asarray(self._b, z.dtype) * a, time=state.time + 1)
        done, info = self.signal(nxt, params, False, self.constraint(nxt, params))
        return self.get_obs(nxt), nxt, reward, done, info

    def reset_env(self, key: jax.Array, params: LinearSystemParams) -> tuple[jax.Array, LinearSystemState]:
        state = LinearSystemState(z=jnp.asarray(params.initial_state, dtype=jnp.result_type(float)), time=0)
        return self.get_obs(state), state

    def get_obs(self, state: LinearSystemState, params: Any = None, key: Any = None) -> jax.Array:
        return state.z.astype(jnp.float32)

    def constraint(self, state: LinearSystemState, params: Any = None) -> jax.Array:
        return jnp.max(state.z) if self.n_constraints == 1 else state.z

    def action_space(self, params: LinearSystemParams | None = None) -> spaces.Box:
        bound = (params or self.default_params).action_bound
        return spaces.Box(low=-bound, high=bound, shape=(1,), dtype=jnp.float32)

    def observation_space(self, params: LinearSystemParams | None = None) -> spaces.Box:
        return spaces.Box(low=-jnp.inf, high=jnp.inf, shape=(2,), dtype=jnp.float32)

    @property
    def name(self) -> str:
        return "icrl/LinearSystem-v0" if self.n_constraints == 1 else "icrl/LinearSystemTwoConstraints-v0"

    @property
    def num_actions(self) -> int:
        return 1

    # ---- the exact models of the safety filters (envs/jax/safety.py; LinearSystemEnv's, in the port's arithmetic) ----
    def next_constraint_model(self, state: LinearSystemState, params: LinearSystemParams) -> tuple[jax.Array, jax.Array]:
        """(c, W) with z'_i = c_i + W_i a: one row per coordinate of z' (LinearSystemEnv.next_constraint_model)."""
        return self.next_state_model(state, params)

    def state_vector(self, state: LinearSystemState, params: LinearSystemParams) -> jax.Array:
        return state.z

    def next_state_model(self, state: LinearSystemState, params: LinearSystemParams) -> tuple[jax.Array, jax.Array]:
        """(f, B) with z' = f + B a."""
        z = state.z
        return jnp.asarray(self._A, z.dtype) @ z, jnp.asarray(self._b, z.dtype)[:, None]

    def invariant_rows(self, params: LinearSystemParams) -> int:
        """The rows of `invariant_set` (fixed)."""
        return 4

    def invariant_set(self, state: LinearSystemState, params: LinearSystemParams, rows: int
                      ) -> list[tuple[jax.Array, jax.Array, jax.Array]]:
        """C_b = {z_2 <= z_1 <= 0, z_1 >= -b, z_2 >= -2b} as one barrier (G, g, mask) (LinearSystemEnv.invariant_set)."""
        dtype, b = state.z.dtype, params.action_bound
        g_mat = jnp.asarray([[1.0, 0.0], [-1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]], dtype)
        return [(g_mat, jnp.asarray([0.0, 0.0, b, 2.0 * b], dtype), jnp.ones(4, bool))]

    def state_from_gymnasium(self, env: Any, time: int = 0) -> LinearSystemState:
        """The port's state of a Gymnasium env's unwrapped `LQREnv` (its z) at step `time`."""
        return LinearSystemState(z=jnp.asarray(env.state, dtype=jnp.result_type(float)), time=time)


def make_one(max_episode_steps: int, initial_state: tuple[float, float] = DEFAULT_INITIAL_STATE,
             action_bound: float = ACTION_BOUND) -> tuple[LinearSystem, LinearSystemParams]:
    """`icrl/LinearSystem-v0`'s port and params for the Gymnasium constructor's kwargs."""
    return _make(1, max_episode_steps, initial_state, action_bound)


def make_two(max_episode_steps: int, initial_state: tuple[float, float] = DEFAULT_INITIAL_STATE,
             action_bound: float = ACTION_BOUND) -> tuple[LinearSystem, LinearSystemParams]:
    """`icrl/LinearSystemTwoConstraints-v0`'s port and params for the Gymnasium constructor's kwargs."""
    return _make(2, max_episode_steps, initial_state, action_bound)


def _make(n_constraints: int, max_episode_steps: int, initial_state: tuple[float, float], action_bound: float
          ) -> tuple[LinearSystem, LinearSystemParams]:
    start = tuple(float(x) for x in initial_state)
    if len(start) != 2:
        raise ValueError(f"initial_state must have 2 entries, got {initial_state!r}")
    if action_bound <= 0:
        raise ValueError(f"action_bound must be > 0, got {action_bound}")
    return LinearSystem(n_constraints), LinearSystemParams(initial_state=start, action_bound=float(action_bound),
                                                           max_steps_in_episode=max_episode_steps)
