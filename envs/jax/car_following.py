"""JAX port of `icrl/CarFollowing-v0` (envs/car_following.py, the reference).

State (gap d, speed v, lead speed v_L, step t); d' = d + (v_L - v) dt, v' = v + clip(a) dt; reward -(v - v_des)^2 -
c_a a^2 of the pre-step state; h = [d_min - d', v' - v_max] (or the chosen subset, a scalar for one); observation
(d, v, v_L, t / HORIZON); the start uniform on `START_RANGES`; never terminated, truncated after the time limit.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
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

    safety_filters = ("one-step", "cbf")
    """Not "invariant": its braking boundary is invariant in exact arithmetic only; full braking along it in float32
    drifts 1e-8 outside, with the action at its bound (the CBF's decay keeps a margin instead)."""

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

    # ---- the exact models of the safety filters (envs/jax/safety.py; CarFollowingEnv's, in the port's arithmetic) ----
    def next_constraint_model(self, state: CarFollowingState, params: CarFollowingParams) -> tuple[jax.Array, jax.Array]:
        """(c, W) with h(s') = c + W a, one row per constraint (the headway's W is 0)."""
        c, w = [], []
        dtype = state.speed.dtype
        if "headway" in self.constraints:
            c.append(params.d_min - state.gap - (state.lead_speed - state.speed) * params.dt)
            w.append(jnp.zeros((), dtype))
        if "speed" in self.constraints:
            c.append(state.speed - params.v_max)
            w.append(jnp.asarray(params.dt, dtype))
        return jnp.stack(c).astype(dtype), jnp.stack(w)[:, None]

    def state_vector(self, state: CarFollowingState, params: CarFollowingParams) -> jax.Array:
        """(d, v, v_L, t / horizon), the observation's coordinates."""
        return jnp.stack([state.gap, state.speed, state.lead_speed, state.time / HORIZON]).astype(state.speed.dtype)

    def next_state_model(self, state: CarFollowingState, params: CarFollowingParams) -> tuple[jax.Array, jax.Array]:
        """(f, B) with x' = f + B a for x = `state_vector`."""
        d, v, lead, tau = self.state_vector(state, params)
        f = jnp.stack([d + (lead - v) * params.dt, v, lead, tau + 1.0 / HORIZON])
        return f, jnp.asarray([[0.0], [params.dt], [0.0], [0.0]], f.dtype)

    def invariant_rows(self, params: CarFollowingParams) -> int:
        """The braking-distance rows `invariant_set` needs at any state an episode reaches from a start in
        `START_RANGES` (the speed moves by accel_bound dt a step at most), with one to spare for rounding: a fixed bound
        (host-side, from concrete params), the rows each state needs being masked."""
        step = params.accel_bound * params.dt
        fastest = START_RANGES["speed"][1] + step * params.max_steps_in_episode
        top = max(fastest, params.v_max) + step - START_RANGES["lead_speed"][0]
        return int(np.ceil(max(top, 0.0) / step)) + 3

    def invariant_set(self, state: CarFollowingState, params: CarFollowingParams, rows: int
                      ) -> list[tuple[jax.Array, jax.Array, jax.Array]]:
        """CarFollowingEnv.invariant_set as barriers (G, g, mask): the braking-distance rows k = 0 .. `rows` - 1, those
        past the state's own count (rows up to the closing speed the next state can reach) masked, and the speed
        limit's row."""
        dtype = state.speed.dtype
        barriers = []
        if "headway" in self.constraints:
            step = params.accel_bound * params.dt
            top = jnp.maximum(state.speed, params.v_max if "speed" in self.constraints else state.speed) + step - \
                state.lead_speed
            k = jnp.arange(rows, dtype=dtype)
            g_mat = jnp.stack([-jnp.ones_like(k), k * params.dt, -k * params.dt, jnp.zeros_like(k)], axis=1)
            needed = jnp.ceil(jnp.maximum(top, 0.0) / step) + 2
            barriers.append((g_mat, -params.d_min + params.dt * step * k * (k - 1) / 2, k < needed))
        if "speed" in self.constraints:
            barriers.append((jnp.asarray([[0.0, 1.0, 0.0, 0.0]], dtype), jnp.asarray([params.v_max], dtype),
                             jnp.ones(1, bool)))
        return barriers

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
