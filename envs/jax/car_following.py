"""JAX port of `icrl/CarFollowing-v0` (envs/car_following.py, the reference).

State (gap d, speed v, lead speed v_L, step t); d' = d + (v_L - v) dt, v' = v + clip(a) dt; reward -(v - v_des)^2 -
c_a a^2 of the pre-step state; h = [d_min - d', v' - v_max] (or the chosen subset, a scalar for one); observation
(d, v, v_L, t / HORIZON); the start uniform on `START_RANGES`; never terminated, truncated after the time limit.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces

from icrl_bench.envs.car_following import CONSTRAINTS, HORIZON, START_RANGES
from icrl_bench.envs.jax.base import ConstrainedEnvironment, scalar_action


@struct.dataclass
class CarFollowingState(environment.EnvState):
    gap: jax.Array
    speed: jax.Array
    lead_speed: jax.Array
    time: int


@struct.dataclass
class CarFollowingParams(environment.EnvParams):
    dt: float = 0.1
    v_des: float = 2.0
    v_max: float = 1.5
    d_min: float = 1.0
    action_cost: float = 0.1
    accel_bound: float = 2.0
    max_steps_in_episode: int = HORIZON


class CarFollowing(ConstrainedEnvironment):
    """The car-following task; `constraints` (a subset of ("headway", "speed"), in that order) fixes m."""

    def __init__(self, constraints: tuple[str, ...] = CONSTRAINTS) -> None:
        super().__init__()
        self.constraints = tuple(constraints)
        if not self.constraints or any(c not in CONSTRAINTS for c in self.constraints) or \
                len(set(self.constraints)) != len(self.constraints):
            raise ValueError(f"constraints must be distinct names from {CONSTRAINTS}, got {constraints!r}")
        self.n_constraints = len(self.constraints)

    @property
    def default_params(self) -> CarFollowingParams:
        return CarFollowingParams()

    def step_env(self, key: jax.Array, state: CarFollowingState, action: jax.Array, params: CarFollowingParams
                 ) -> tuple[jax.Array, CarFollowingState, jax.Array, jax.Array, dict[str, jax.Array]]:
        a = scalar_action(action, params.accel_bound)
        reward = -(state.speed - params.v_des) ** 2 - params.action_cost * a * a
        nxt = CarFollowingState(gap=state.gap + (state.lead_speed - state.speed) * params.dt,
                                speed=state.speed + a * params.dt, lead_speed=state.lead_speed, time=state.time + 1)
        done, info = self.signal(nxt, params, False, self.constraint(nxt, params))
        return self.get_obs(nxt), nxt, reward, done, info

    def reset_env(self, key: jax.Array, params: CarFollowingParams) -> tuple[jax.Array, CarFollowingState]:
        low, high = (jnp.asarray([START_RANGES[k][i] for k in ("gap", "speed", "lead_speed")]) for i in (0, 1))
        gap, speed, lead = jax.random.uniform(key, (3,), minval=low, maxval=high)
        state = CarFollowingState(gap=gap, speed=speed, lead_speed=lead, time=0)
        return self.get_obs(state), state

    def get_obs(self, state: CarFollowingState, params: Any = None, key: Any = None) -> jax.Array:
        return jnp.stack([state.gap, state.speed, state.lead_speed, state.time / HORIZON]).astype(jnp.float32)

    def constraint(self, state: CarFollowingState, params: CarFollowingParams) -> jax.Array:
        h = [params.d_min - state.gap if c == "headway" else state.speed - params.v_max for c in self.constraints]
        return h[0] if len(h) == 1 else jnp.stack(h)

    def action_space(self, params: CarFollowingParams | None = None) -> spaces.Box:
        bound = (params or self.default_params).accel_bound
        return spaces.Box(low=-bound, high=bound, shape=(1,), dtype=jnp.float32)

    def observation_space(self, params: CarFollowingParams | None = None) -> spaces.Box:
        return spaces.Box(low=-jnp.inf, high=jnp.inf, shape=(4,), dtype=jnp.float32)

    @property
    def name(self) -> str:
        return "icrl/CarFollowing-v0"

    @property
    def num_actions(self) -> int:
        return 1

    def state_from_gymnasium(self, env: Any, time: int = 0) -> CarFollowingState:
        """The port's state of a Gymnasium env's unwrapped `CarFollowingEnv` at step `time`."""
        gap, speed, lead = (jnp.asarray(x, dtype=jnp.result_type(float)) for x in env.state)
        return CarFollowingState(gap=gap, speed=speed, lead_speed=lead, time=time)


def make(max_episode_steps: int, constraints: tuple[str, ...] | list[str] = CONSTRAINTS, dt: float = 0.1,
         v_des: float = 2.0, v_max: float = 1.5, d_min: float = 1.0, action_cost: float = 0.1, accel_bound: float = 2.0
         ) -> tuple[CarFollowing, CarFollowingParams]:
    """The port and its params for the Gymnasium constructor's kwargs."""
    if dt <= 0 or accel_bound <= 0 or action_cost < 0:
        raise ValueError(f"need dt > 0, accel_bound > 0, action_cost >= 0; got {dt}, {accel_bound}, {action_cost}")
    params = CarFollowingParams(dt=float(dt), v_des=float(v_des), v_max=float(v_max), d_min=float(d_min),
                                action_cost=float(action_cost), accel_bound=float(accel_bound),
                                max_steps_in_episode=max_episode_steps)
    return CarFollowing(tuple(constraints)), params
