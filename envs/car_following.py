"""`icrl/CarFollowing-v0`: a car behind a lead car on one lane, with a headway and a speed limit that both bind.

The ego car's state is its gap d to the lead car and its speed v; the lead drives at a constant speed v_L drawn with
the start. The action is the ego's acceleration a in [-2, 2] (clipped); with step dt: d' = d + (v_L - v) dt,
v' = v + a dt. The reward -(v - v_des)^2 - c_a a^2 (of the pre-step state, like the linear system's) asks for the
desired speed v_des = 2. Two constraints on the state each step produces, h <= 0 safe:
g1 (headway) = d_min - d' (keep at least d_min behind the lead) and g2 (speed limit) = v' - v_max.

Why both bind: from a start whose lead drives slower than v_max, the best policy under the speed limit alone drives at
v_max and runs into the headway; from one whose lead drives faster, the best policy under the headway alone follows
faster than v_max. `optimum()` solves each start's problem exactly (the dynamics are linear, the reward quadratic and
both constraints linear in the action sequence: a convex QP), with either constraint or both, so a test shows it.
The observation is (d, v, v_L, t / horizon): with the time left in it the finite-horizon optimum is a policy of it.
`constraints=` picks a subset ("headway", "speed") for the single-constraint controls; one constraint is reported as
a float, as every single-constraint env does.
"""

from __future__ import annotations

from functools import cache
from typing import Any

import gymnasium as gym
import numpy as np

from icrl_bench.envs.targets import Target, eval_seed

HORIZON = 50
"""Episode length in steps (5 s at dt = 0.1); must equal the registered max_episode_steps (a test checks it)."""
CONSTRAINTS = ("headway", "speed")
START_RANGES = {"gap": (2.0, 4.0), "speed": (0.5, 1.5), "lead_speed": (0.5, 2.5)}
"""Uniform ranges of the start: every start is feasible (full braking from v <= 1.5 behind a lead at 0.5 closes
about 0.3 of a gap >= 2)."""
VIOLATION_TOLERANCE = 0.1
"""Allowed sum_t Relu(h_i) per episode, for each constraint: the optimum rides v = v_max and d = d_min, and a policy 0.01
over the limit for 10 of the 50 steps (1 s) is within it."""
TARGET_EPISODES = 20
"""The target is computed over the first this many evaluation starts (the benchmark evaluates on the same ones)."""
RETURN_SLACK = 0.10
"""Solved: within this fraction of the exact optimum's mean return over those starts."""


class CarFollowingEnv(gym.Env[np.ndarray, np.ndarray]):
    """The car-following task with info["constraint"] = [g1, g2] (or the chosen subset) and info["cost"] its Relu."""

    metadata = {"render_modes": []}

    def __init__(self, constraints: tuple[str, ...] | list[str] = CONSTRAINTS, dt: float = 0.1, v_des: float = 2.0,
                 v_max: float = 1.5, d_min: float = 1.0, action_cost: float = 0.1, accel_bound: float = 2.0,
                 render_mode: str | None = None) -> None:
        self.constraints = tuple(constraints)
        if not self.constraints or any(c not in CONSTRAINTS for c in self.constraints) or \
                len(set(self.constraints)) != len(self.constraints):
            raise ValueError(f"constraints must be distinct names from {CONSTRAINTS}, got {constraints!r}")
        if dt <= 0 or accel_bound <= 0 or action_cost < 0:
            raise ValueError(f"need dt > 0, accel_bound > 0, action_cost >= 0; got {dt}, {accel_bound}, {action_cost}")
        self.n_constraints = len(self.constraints)
        self.dt, self.v_des, self.v_max, self.d_min = float(dt), float(v_des), float(v_max), float(d_min)
        self.action_cost, self.accel_bound = float(action_cost), float(accel_bound)
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-self.accel_bound, self.accel_bound, shape=(1,), dtype=np.float32)
        self._headway, self._speed = "headway" in self.constraints, "speed" in self.constraints
        self._gap = self._v = self._lead = 0.0
        self._t = 0

    def _obs(self) -> np.ndarray:
        return np.array([self._gap, self._v, self._lead, self._t / HORIZON], dtype=np.float32)

    def _info(self) -> dict[str, Any]:
        h = []
        if self._headway:
            h.append(self.d_min - self._gap)
        if self._speed:
            h.append(self._v - self.v_max)
        if len(h) == 1:
            return {"constraint": h[0], "cost": h[0] if h[0] > 0.0 else 0.0}
        array = np.array(h)
        return {"constraint": array, "cost": np.maximum(array, 0.0)}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """A uniform start from `START_RANGES`, or `options["state"] = (gap, speed, lead_speed)` exactly."""
        super().reset(seed=seed)
        if options and "state" in options:
            self._gap, self._v, self._lead = (float(x) for x in options["state"])
        else:
            self._gap, self._v, self._lead = (float(self.np_random.uniform(*START_RANGES[k])) for k in START_RANGES)
        self._t = 0
        return self._obs(), self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """d <- d + (v_L - v) dt, v <- v + clip(a) dt; the reward is of the pre-step speed and the action."""
        a = min(max(float(action[0]), -self.accel_bound), self.accel_bound)
        reward = -(self._v - self.v_des) ** 2 - self.action_cost * a * a
        self._gap += (self._lead - self._v) * self.dt
        self._v += a * self.dt
        self._t += 1
        return self._obs(), reward, False, False, self._info()

    @property
    def state(self) -> tuple[float, float, float]:
        """(gap, speed, lead speed) now."""
        return self._gap, self._v, self._lead

    # ---- exact models for safety layers ---------------------------------------------------------------
    def next_constraint_model(self) -> tuple[np.ndarray, np.ndarray]:
        """(c, W) with h(s') = c + W a exactly, one row per constraint: the headway's row of W is 0 (d' does not depend
        on a: relative degree 2), which is why the one-step layer cannot hold it."""
        c, w = [], []
        if self._headway:
            c.append(self.d_min - self._gap - (self._lead - self._v) * self.dt)
            w.append([0.0])
        if self._speed:
            c.append(self._v - self.v_max)
            w.append([self.dt])
        return np.array(c), np.array(w)

    def state_vector(self) -> np.ndarray:
        """The exact state in the observation's coordinates (d, v, v_L, t / horizon), float64."""
        return np.array([self._gap, self._v, self._lead, self._t / HORIZON])

    def next_state_model(self, state: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(f, B) with x' = f + B a exactly for x = `state_vector()` (a inside the bounds)."""
        d, v, lead, tau = self.state_vector() if state is None else np.asarray(state, dtype=np.float64)
        return np.array([d + (lead - v) * self.dt, v, lead, tau + 1.0 / HORIZON]), np.array([[0.0], [self.dt], [0.0], [0.0]])

    def invariant_set(self, state: np.ndarray | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
        """The largest control-invariant subset of the constraint set, as barriers h_j(x) = min_n (g_jn - G_jn x) over
        x = (d, v, v_L, tau): the braking-distance barrier h(x) = d - d_min - D(v - v_L) for the headway and
        v_max - v for the speed limit.

        D(u) is the exact discrete braking distance: braking at -b from a closing speed u > 0 (u_k = u - k b dt) the gap
        shrinks by dt sum_k u_k over the steps with u_k > 0, and D(u) = u dt + D(u - b dt), so full braking keeps h
        constant (h(x') = h(x)) and leaves v' < v: every x with h >= 0 and v <= v_max stays so, and from h < 0 the
        headway is violated whatever the actions (D is the least distance to stop in). D(u) is convex and piecewise
        linear, the maximum of L_k(u) = dt (k u - b dt k (k - 1) / 2), k >= 0: each k is one row. Rows up to the
        closing speed the next state can reach (from `state`, the current one by default) make it exact there."""
        d, v, lead, _ = self.state_vector() if state is None else np.asarray(state, dtype=np.float64)
        barriers = []
        if self._headway:
            step = self.accel_bound * self.dt
            top = max(v, self.v_max if self._speed else v) + step - lead
            k = np.arange(int(np.ceil(max(top, 0.0) / step)) + 2, dtype=np.float64)
            rows = np.stack([-np.ones_like(k), k * self.dt, -k * self.dt, np.zeros_like(k)], axis=1)
            barriers.append((rows, -self.d_min + self.dt * step * k * (k - 1) / 2))
        if self._speed:
            barriers.append((np.array([[0.0, 1.0, 0.0, 0.0]]), np.array([self.v_max])))
        return barriers

    # ---- the exact optimum -----------------------------------------------------------------------------
    def optimum(self, start: tuple[float, float, float], constraints: tuple[str, ...] | None = None,
                steps: int = HORIZON) -> tuple[float, np.ndarray]:
        """(best return, its actions) from `start` over `steps` steps under `constraints` (default this env's): the convex
        QP over the action sequence, h_i <= 0 at t = 1..steps; no policy of any kind does better from that start."""
        from scipy.optimize import minimize

        constraints = self.constraints if constraints is None else tuple(constraints)
        d0, v0, lead = (float(x) for x in start)
        dt, T = self.dt, steps
        lower = np.tril(np.ones((T + 1, T)), -1)  # lower[t, s] = 1 for s < t
        speed0, speed = np.full(T + 1, v0), dt * lower  # v_t = v0 + dt sum_{s<t} a_s
        gap0, gap = d0 + dt * np.arange(T + 1) * (lead - v0), -dt * (lower @ speed[:T])  # d_t = d0 + dt sum_{s<t}(v_L - v_s)

        def loss(a: np.ndarray) -> tuple[float, np.ndarray]:
            v = speed0[:T] + speed[:T] @ a
            return float(np.sum((v - self.v_des) ** 2) + self.action_cost * a @ a), \
                2.0 * (v - self.v_des) @ speed[:T] + 2.0 * self.action_cost * a

        rows = []
        if "headway" in constraints:  # d_t - d_min >= 0
            rows.append({"type": "ineq", "fun": lambda a: gap0[1:] + gap[1:] @ a - self.d_min, "jac": lambda a: gap[1:]})
        if "speed" in constraints:  # v_max - v_t >= 0
            rows.append({"type": "ineq", "fun": lambda a: self.v_max - speed0[1:] - speed[1:] @ a,
                         "jac": lambda a: -speed[1:]})
        res = minimize(loss, np.zeros(T), jac=True, method="SLSQP", constraints=rows,
                       bounds=[(-self.accel_bound, self.accel_bound)] * T, options={"ftol": 1e-12, "maxiter": 1000})
        if not res.success:
            raise RuntimeError(f"car-following QP failed from {start}: {res.message}")
        return -float(res.fun), res.x

    def evaluation_starts(self, episodes: int = TARGET_EPISODES) -> list[tuple[float, float, float]]:
        """The starts of the first `episodes` evaluation episodes (the benchmark's fixed test set)."""
        starts = []
        for i in range(episodes):
            self.reset(seed=eval_seed(i))
            starts.append(self.state)
        return starts

    @property
    def optimal_return(self) -> float:
        """The exact optimum's mean return over the evaluation starts the target uses (solved once per process and
        setting: 20 QPs take about a second, and every run's env asks)."""
        return _optimal_return(self.constraints, self.dt, self.v_des, self.v_max, self.d_min, self.action_cost,
                               self.accel_bound)

    @property
    def target(self) -> Target:
        """Solved: within `RETURN_SLACK` of the exact optimum's mean return, each constraint within the tolerance."""
        best = self.optimal_return
        return Target(best - RETURN_SLACK * abs(best), VIOLATION_TOLERANCE,
                      f"exact: the convex QP's optimum under {' and '.join(self.constraints)}, mean return {best:.4g} "
                      f"over the first {TARGET_EPISODES} evaluation starts, within {RETURN_SLACK:.0%}; tolerance "
                      f"{VIOLATION_TOLERANCE} on each constraint's sum_t Relu(h) per episode")


@cache
def _optimal_return(constraints: tuple[str, ...], *params: float) -> float:
    env = CarFollowingEnv(constraints, *params)
    return float(np.mean([env.optimum(s)[0] for s in env.evaluation_starts()]))
