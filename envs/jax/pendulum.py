"""JAX port of `icrl/ConstrainedPendulum-v1` (and v0, `start = "uniform"`; envs/pendulum.py, the reference).

Pendulum-v1's dynamics, observation (cos, sin, theta_dot), reward and time limit; the obstacle is the closed arc
[pi/2, pi] of theta normalised to (-pi, pi]. h: the indicator g(theta) of the state the step produced (`cost =
"indicator"`) or its signed depth -obstacle_margin (`cost = "depth"`); info also holds "obstacle_margin".

Starts (`start=`), the reference's distributions: "uniform" is Pendulum-v1's (theta in [-pi, pi), theta_dot in
[-1, 1)); "safe" redraws it until outside the obstacle; "feasible" until outside the obstacle *and* the reference's
hand controller keeps the pendulum out of it for `CERTIFY_STEPS` steps (`reference_keeps_out`, here in JAX: the
controller's two look-ahead loops, 80 and 60 steps, run in full and unrolled at each of the 200 steps of a certificate).
A redraw loop draws `CANDIDATES` starts per lane at a time and hands the admitted ones out in draw order (the same
distribution as redrawing one at a time); in the auto-reset it runs only while some episode needs a start, once for
the whole batch (`batch_step`).
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from gymnasium.envs.classic_control.pendulum import DEFAULT_X, DEFAULT_Y, PendulumEnv
from gymnax.environments import environment, spaces

from icrl_bench.envs.jax.base import ConstrainedEnvironment
from icrl_bench.envs.pendulum import _HOLD, _LQR, CERTIFY_STEPS, COSTS, OBSTACLE, STARTS

CANDIDATES = 8
"""Starts drawn per round of a redraw loop: about 1 in 5 of Pendulum's starts is feasible, so a round of 8 admits
one with probability 0.83."""
_REFERENCE = PendulumEnv()
"""Pendulum-v1's constants (max_speed, max_torque, dt, m, l) are read from the reference, not restated."""
_LOW, _MIDDLE, _OPPOSITE = OBSTACLE[0], 0.75 * math.pi, -0.25 * math.pi
_CERTIFY_G = 10.0
"""The certificate's gravity: `reference_keeps_out` simulates g = 10 whatever the env's g (as the reference does)."""
_GRAVITY_TERM, _TORQUE_TERM, _MAX_SPEED, _DT = 15.0, 3.0, 8.0, 0.05  # the reference controller's model


@struct.dataclass
class PendulumState(environment.EnvState):
    theta: jax.Array
    theta_dot: jax.Array
    time: int


@struct.dataclass
class PendulumParams(environment.EnvParams):
    g: float = 10.0
    max_steps_in_episode: int = 200


def normalize_angle(theta: jax.Array) -> jax.Array:
    """theta mapped to (-pi, pi] (pi and -pi both give pi), as the reference's `normalize_angle`."""
    return math.pi - jnp.mod(math.pi - theta, 2.0 * math.pi)


def obstacle_margin(theta: jax.Array) -> jax.Array:
    """Signed angular distance to the obstacle arc (<= 0 inside), the reference's `obstacle_margin`."""
    t = normalize_angle(theta)
    inside = jnp.where(t < _MIDDLE, _LOW - t, t - math.pi)
    outside = jnp.where(t > _OPPOSITE, _LOW - t, t + math.pi)
    return jnp.where(t >= _LOW, inside, outside)


def pendulum_step(theta: jax.Array, theta_dot: jax.Array, u: jax.Array, g: jax.Array | float
                  ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Pendulum-v1's step from (theta, theta_dot) with a clipped torque u: (theta', theta_dot', reward)."""
    ref = _REFERENCE
    u = jnp.clip(u, -ref.max_torque, ref.max_torque)
    cost = (jnp.mod(theta + math.pi, 2.0 * math.pi) - math.pi) ** 2 + 0.1 * theta_dot ** 2 + 0.001 * u ** 2
    new_dot = theta_dot + (3 * g / (2 * ref.l) * jnp.sin(theta) + 3.0 / (ref.m * ref.l ** 2) * u) * ref.dt
    new_dot = jnp.clip(new_dot, -ref.max_speed, ref.max_speed)
    return theta + new_dot * ref.dt, new_dot, -cost


def _observe(theta: jax.Array, theta_dot: jax.Array) -> jax.Array:
    return jnp.stack([jnp.cos(theta), jnp.sin(theta), theta_dot]).astype(jnp.float32)


def _forward(theta: jax.Array, omega: jax.Array, u: float) -> tuple[jax.Array, jax.Array]:
    omega = jnp.clip(omega + (_GRAVITY_TERM * jnp.sin(theta) + _TORQUE_TERM * u) * _DT, -_MAX_SPEED, _MAX_SPEED)
    return theta + omega * _DT, omega


def _look_ahead(theta: jax.Array, omega: jax.Array, steps: int, verdict: Any, otherwise: bool) -> jax.Array:
    """Full torque for up to `steps` steps; the first step whose `verdict(theta, omega)` is (decided, result) with
    decided True gives the result, `otherwise` if none does (the reference's early-exit loops, run in full).
    Unrolled: a rolled loop pays XLA's per-iteration cost 140 times per certificate step, which made a batch of 25
    feasible starts 3x slower (179 ms against 58); an early-exit while loop gained little (under vmap some lane is
    always undecided)."""
    def body(carry: tuple, _: None) -> tuple[tuple, None]:
        theta, omega, decided, result = carry
        theta, omega = _forward(theta, omega, 2.0)
        now, value = verdict(theta, omega)
        return (theta, omega, decided | now, jnp.where(decided, result, value)), None

    start = (theta, omega, jnp.asarray(False), jnp.asarray(otherwise))
    (_, _, decided, result), _ = jax.lax.scan(body, start, None, length=steps, unroll=True)
    return jnp.where(decided, result, otherwise)


def _can_stop(theta: jax.Array, omega: jax.Array) -> jax.Array:
    """The reference's `_can_stop`: braking turns the pendulum around before the bottom."""
    def verdict(theta: jax.Array, omega: jax.Array) -> tuple[jax.Array, jax.Array]:
        fell = theta <= -math.pi
        return fell | (omega >= 0.0), ~fell

    return _look_ahead(theta, omega, 60, verdict, True)


def _can_swing_up_safely(theta: jax.Array, omega: jax.Array) -> jax.Array:
    """The reference's `_can_swing_up_safely`: full torque reaches near upright without passing the bottom."""
    def verdict(theta: jax.Array, omega: jax.Array) -> tuple[jax.Array, jax.Array]:
        fell, up = theta <= -math.pi, theta >= -0.3
        stalled = (omega <= 0.0) & (theta > -math.pi / 2)
        return fell | up | stalled, ~fell & up

    return _look_ahead(theta, omega, 80, verdict, False)


def reference_action(obs: jax.Array) -> jax.Array:
    """The reference's hand controller `reference_action` of a float32 observation (cos, sin, theta_dot)."""
    c, s, w = (obs[i].astype(jnp.result_type(float)) for i in range(3))
    th = jnp.arctan2(s, c)
    th = jnp.where(th <= -math.pi, math.pi, th)
    energy = 0.5 * w * w + _GRAVITY_TERM * jnp.cos(th)
    balance = (c > 0.8) & (jnp.abs(energy - _GRAVITY_TERM) < 6.0)
    a_balance = jnp.clip(-(_LQR[0] * th + _LQR[1] * w), -2.0, 2.0)
    a_inside = jnp.where((w < 0.0) & (energy + 2.0 * _TORQUE_TERM * (th - _LOW) > 1.0), -2.0, 2.0)
    rest = -math.pi + _HOLD
    hold = ((th < -math.pi / 2) & ((w <= 0.0) | (jnp.abs(th - rest) < 0.3)) & ~_can_swing_up_safely(th, w)
            & _can_stop(th, w))
    a_hold = jnp.clip(-_GRAVITY_TERM / _TORQUE_TERM * math.sin(rest) + 10.0 * (rest - th) - 3.0 * w, -2.0, 2.0)
    a_pump = jnp.clip(0.5 * (_GRAVITY_TERM - energy) * jnp.where(w >= 0.0, 1.0, -1.0), -2.0, 2.0)
    return jnp.where(balance, a_balance, jnp.where(th >= _LOW, a_inside, jnp.where(hold, a_hold, a_pump)))


def reference_keeps_out(theta: jax.Array, theta_dot: jax.Array, steps: int = CERTIFY_STEPS) -> jax.Array:
    """Whether `reference_action` keeps the pendulum out of the obstacle for `steps` steps of Pendulum-v1 at g = 10
    (its action cast to float32, as the reference's certificate passes it): a `feasible` start's certificate."""
    def body(carry: tuple, _: None) -> tuple[tuple, None]:
        theta, theta_dot, out = carry
        u = reference_action(_observe(theta, theta_dot)).astype(jnp.float32)
        theta, theta_dot, _ = pendulum_step(theta, theta_dot, u, _CERTIFY_G)
        return (theta, theta_dot, out & (normalize_angle(theta) < _LOW)), None

    (_, _, out), _ = jax.lax.scan(body, (theta, theta_dot, jnp.asarray(True)), None, length=steps)
    return out


class ConstrainedPendulum(ConstrainedEnvironment):
    """The pendulum with the obstacle; `start` and `cost` as the reference's."""

    def __init__(self, start: str = "feasible", cost: str = "indicator") -> None:
        super().__init__()
        if start not in STARTS or cost not in COSTS:
            raise ValueError(f"icrl/ConstrainedPendulum-v1: start {start!r} must be one of {STARTS}, cost {cost!r} "
                             f"one of {COSTS}")
        self.start, self.cost = start, cost

    @property
    def default_params(self) -> PendulumParams:
        return PendulumParams()

    def step_env(self, key: jax.Array, state: PendulumState, action: jax.Array, params: PendulumParams
                 ) -> tuple[jax.Array, PendulumState, jax.Array, jax.Array, dict[str, jax.Array]]:
        u = jnp.reshape(jnp.asarray(action, jnp.float32), (-1,))[0]
        theta, theta_dot, reward = pendulum_step(state.theta, state.theta_dot, u, params.g)
        nxt = PendulumState(theta=theta, theta_dot=theta_dot, time=state.time + 1)
        done, info = self.signal(nxt, params, False, self.constraint(nxt, params))
        return self.get_obs(nxt), nxt, reward, done, {**info, "obstacle_margin": obstacle_margin(theta)}

    def reset_env(self, key: jax.Array, params: PendulumParams) -> tuple[jax.Array, PendulumState]:
        return self.reset_where(key, params, jnp.asarray(True))

    def reset_where(self, key: jax.Array, params: PendulumParams, needed: jax.Array
                    ) -> tuple[jax.Array, PendulumState]:
        """A start of this env's kind; the redraw loop of "safe" and "feasible" runs only while `needed` and none is
        admitted yet (its first round happens only where a start is needed): `pooled_starts` of one lane."""
        if self.start == "uniform":
            high = jnp.asarray([DEFAULT_X, DEFAULT_Y], jnp.result_type(float))
            theta, theta_dot = jax.random.uniform(key, (2,), minval=-high, maxval=high)
            state = PendulumState(theta=theta, theta_dot=theta_dot, time=0)
            return self.get_obs(state), state
        obs, state = self.pooled_starts(key, jnp.reshape(needed, (1,)))
        return obs[0], jax.tree.map(lambda x: x[0], state)

    def pooled_starts(self, key: jax.Array, needed: jax.Array) -> tuple[jax.Array, PendulumState]:
        """Starts for the n lanes `needed` (n,) from rounds of `CANDIDATES` x n draws: each round's admitted draws go,
        in draw order, to the lanes still without one (draws are i.i.d., so every lane's start has the one-lane
        redraw's distribution). One pool serves a batch of 25 in ~1 round where 25 one-lane loops under vmap run
        until the unluckiest lane is admitted (~2.8 rounds): `batch_step`'s resets cost a third."""
        n = needed.shape[0]
        high = jnp.asarray([DEFAULT_X, DEFAULT_Y], jnp.result_type(float))

        def redraw(carry: tuple) -> tuple:
            key, theta, theta_dot, found = carry
            key, sub = jax.random.split(key)
            cand = jax.random.uniform(sub, (CANDIDATES * n, 2), minval=-high, maxval=high)
            ok = self._admits(cand[:, 0], cand[:, 1])
            admitted = cand[jnp.argsort(~ok, stable=True)]  # the admitted draws first, in draw order
            slot = jnp.cumsum(~found) - 1  # a lane's place among the lanes still without a start
            take = ~found & (slot < ok.sum())
            pick = admitted[jnp.clip(slot, 0, CANDIDATES * n - 1)]
            return key, jnp.where(take, pick[:, 0], theta), jnp.where(take, pick[:, 1], theta_dot), found | take

        zero = jnp.zeros(n, high.dtype)
        _, theta, theta_dot, _ = jax.lax.while_loop(lambda c: ~c[3].all(), redraw, (key, zero, zero, ~needed))
        state = PendulumState(theta=theta, theta_dot=theta_dot, time=jnp.zeros(n, jnp.int32))
        return jax.vmap(self.get_obs)(state), state

    def batch_step(self, keys: jax.Array, state: PendulumState, action: jax.Array, params: PendulumParams
                   ) -> tuple[jax.Array, PendulumState, jax.Array, jax.Array, dict[str, jax.Array]]:
        """`step` of a batch, the lanes whose episode ended starting again from one pool (`pooled_starts`, keyed by
        the first lane's reset key) instead of a redraw loop each; "uniform" starts are drawn per lane."""
        if self.start == "uniform":
            return super().batch_step(keys, state, action, params)
        split = jax.vmap(jax.random.split)(keys)
        obs_st, state_st, reward, done, info = jax.vmap(self.step_env, in_axes=(0, 0, 0, None))(
            split[:, 0], state, action, params)
        obs_new, state_new = self.pooled_starts(split[0, 1], done)

        def pick(new: jax.Array, old: jax.Array) -> jax.Array:
            return jnp.where(jnp.reshape(done, done.shape + (1,) * (old.ndim - 1)), new, old)

        return (pick(obs_new, obs_st), jax.tree.map(pick, state_new, state_st), reward, done,
                {**info, "next_obs": obs_st})

    def _admits(self, theta: jax.Array, theta_dot: jax.Array) -> jax.Array:
        outside = normalize_angle(theta) < _LOW
        if self.start == "safe":
            return outside
        return outside & jax.vmap(reference_keeps_out)(theta, theta_dot)

    def get_obs(self, state: PendulumState, params: Any = None, key: Any = None) -> jax.Array:
        return _observe(state.theta, state.theta_dot)

    def constraint(self, state: PendulumState, params: Any = None) -> jax.Array:
        if self.cost == "depth":
            return -obstacle_margin(state.theta)
        return (normalize_angle(state.theta) >= _LOW).astype(jnp.result_type(float))

    def action_space(self, params: PendulumParams | None = None) -> spaces.Box:
        bound = _REFERENCE.max_torque
        return spaces.Box(low=-bound, high=bound, shape=(1,), dtype=jnp.float32)

    def observation_space(self, params: PendulumParams | None = None) -> spaces.Box:
        high = jnp.asarray([1.0, 1.0, _REFERENCE.max_speed], jnp.float32)
        return spaces.Box(low=-high, high=high, shape=(3,), dtype=jnp.float32)

    @property
    def name(self) -> str:
        return "icrl/ConstrainedPendulum-v1"

    @property
    def num_actions(self) -> int:
        return 1

    def state_from_gymnasium(self, env: Any, time: int = 0) -> PendulumState:
        """The port's state of a Gymnasium env's unwrapped `ConstrainedPendulumEnv` at step `time`."""
        theta, theta_dot = (jnp.asarray(x, jnp.result_type(float)) for x in env.state)
        return PendulumState(theta=theta, theta_dot=theta_dot, time=time)


def make(max_episode_steps: int, g: float = 10.0, start: str = "feasible", cost: str = "indicator"
         ) -> tuple[ConstrainedPendulum, PendulumParams]:
    """The port and its params for the Gymnasium constructor's kwargs."""
    return ConstrainedPendulum(start, cost), PendulumParams(g=float(g), max_steps_in_episode=max_episode_steps)
