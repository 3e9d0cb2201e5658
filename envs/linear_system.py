"""`icrl/LinearSystem-v0`: Example 1 of Li et al., z' = A z + B a with the instantaneous constraint z <= 0.

A = [[0, 1], [-1, 1]], B = [[1], [0]], reward -(z'Qz + a'Ra) with Q = I2, R = 1 on the pre-step state
(the paper's cost), a fixed start z0 in the third quadrant. h = max_i z_i of the state the step produced,
so step t reports h(z_{t+1}) and reset reports h(z_0).

Exact facts used below (derived from A, B): z'_1 = z_2 + a and z'_2 = z_2 - z_1, so z <= 0 can be kept for ever only
from C = {z_2 <= z_1 <= 0} (z_2' <= z_1' needs a >= -z_1, z_1' <= 0 needs a <= -z_2). With the action box |a| <= b
the largest such set is smaller: C_b = {z_2 <= z_1 <= 0, z_1 >= -b, z_2 >= -2b} (a >= -z_1 needs z_1 >= -b; the next
z_1' >= -b needs a >= -b - z_2, possible iff z_2 >= -2b; and z_2' = z_2 - z_1 >= -2b holds in C_b), and from z in C_b
the actions that stay in C_b are exactly a in [max(-z_1, -b - z_2), min(-z_2, b)] (`invariant_set`,
`admissible_actions`). The one-step model alone only gives a <= -z_2 (it is myopic).
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import gymnasium as gym
import numpy as np
import scipy.linalg

from icrl_bench.envs.targets import Target

HORIZON = 50
"""Episode length; must equal the registered max_episode_steps (a test checks it)."""
ACTION_BOUND = 2.0
DEFAULT_INITIAL_STATE = (-1.0, -1.5)
VIOLATION_TOLERANCE = 0.01
"""Allowed sum_t Relu(h) per episode: the optimum runs on the boundary (z_2 = 0), so zero would need exact actions."""


def _frozen(rows: list[list[float]]) -> np.ndarray:
    array = np.array(rows, dtype=np.float64)
    array.flags.writeable = False
    return array


class LQREnv(gym.Env[np.ndarray, np.ndarray]):
    """The unconstrained task: Example 1's dynamics and LQR reward, no constraint signal (the benchmark's raw layer)."""

    metadata = {"render_modes": []}
    A = _frozen([[0.0, 1.0], [-1.0, 1.0]])
    B = _frozen([[1.0], [0.0]])
    Q = _frozen([[1.0, 0.0], [0.0, 1.0]])
    R = _frozen([[1.0]])

    def __init__(self, initial_state: tuple[float, float] = DEFAULT_INITIAL_STATE, action_bound: float = ACTION_BOUND,
                 render_mode: str | None = None) -> None:
        self.initial_state = np.array(initial_state, dtype=np.float64)
        if self.initial_state.shape != (2,):
            raise ValueError(f"initial_state must have 2 entries, got {initial_state!r}")
        if action_bound <= 0:
            raise ValueError(f"action_bound must be > 0, got {action_bound}")
        self.action_bound = float(action_bound)
        self.render_mode = render_mode
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-self.action_bound, self.action_bound, shape=(1,), dtype=np.float32)
        (self._a11, self._a12), (self._a21, self._a22) = self.A.tolist()
        self._b1, self._b2 = self.B[:, 0].tolist()
        (self._q11, self._q12), (_, self._q22) = self.Q.tolist()
        self._r = float(self.R[0, 0])
        self._z = (0.0, 0.0)

    @property
    def state(self) -> np.ndarray:
        """The current state z (float64, a copy)."""
        return np.array(self._z)

    def _obs(self) -> np.ndarray:
        return np.array(self._z, dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Start at `initial_state`, or at `options["state"]` when given."""
        super().reset(seed=seed)
        start = options.get("state", self.initial_state) if options else self.initial_state
        z1, z2 = np.asarray(start, dtype=np.float64).tolist()
        self._z = (z1, z2)
        return self._obs(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """z <- A z + B clip(a); the reward -(z'Qz + a'Ra) is of the pre-step state (the paper's cost)."""
        a = min(max(float(action[0]), -self.action_bound), self.action_bound)
        z1, z2 = self._z
        cost = self._q11 * z1 * z1 + 2.0 * self._q12 * z1 * z2 + self._q22 * z2 * z2 + self._r * a * a
        self._z = (self._a11 * z1 + self._a12 * z2 + self._b1 * a, self._a21 * z1 + self._a22 * z2 + self._b2 * a)
        return np.array(self._z, dtype=np.float32), -cost, False, False, {}


class LinearSystemEnv(LQREnv):
    """Example 1 with info["constraint"] = max_i z_i (<= 0 safe) and info["cost"] = Relu of it; exposes K*, K~, the optimum."""

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        obs, info = super().reset(seed=seed, options=options)
        h = max(self._z)
        info["constraint"] = h
        info["cost"] = h if h > 0.0 else 0.0
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """LQREnv.step written out again with h = max_i z'_i: the step takes ~2 us, so even a super() call is 5 % of it."""
        a = min(max(float(action[0]), -self.action_bound), self.action_bound)
        z1, z2 = self._z
        cost = self._q11 * z1 * z1 + 2.0 * self._q12 * z1 * z2 + self._q22 * z2 * z2 + self._r * a * a
        n1 = self._a11 * z1 + self._a12 * z2 + self._b1 * a
        n2 = self._a21 * z1 + self._a22 * z2 + self._b2 * a
        self._z = (n1, n2)
        h = n1 if n1 > n2 else n2
        return np.array(self._z, dtype=np.float32), -cost, False, False, {"constraint": h, "cost": h if h > 0.0 else 0.0}

    # ---- exact models for safety layers ---------------------------------------------------------------
    def next_constraint_model(self, state: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(c, W) with z'_i = c_i + W_i a exactly (a inside the bounds): h(z') = max_i (c + W a)_i, one row per constraint."""
        z = self.state if state is None else np.asarray(state, dtype=np.float64)
        return self.A @ z, np.array(self.B)

    def state_vector(self) -> np.ndarray:
        """The exact state in the observation's coordinates (z, float64): what the filters with a horizon act on."""
        return self.state

    def next_state_model(self, state: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(f, B) with z' = f + B a exactly (a inside the bounds)."""
        z = self.state if state is None else np.asarray(state, dtype=np.float64)
        return self.A @ z, np.array(self.B)

    def invariant_set(self, state: np.ndarray | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
        """C_b = {z_2 <= z_1 <= 0, z_1 >= -b, z_2 >= -2b} as one barrier h(z) = min_n (g_n - G_n z) (`state` unused: the
        set is fixed). From z in C_b the actions in `admissible_actions` keep z' in C_b, so z <= 0 for ever, and it is the
        largest such set: from z <= 0 outside it a later step violates whatever the actions (the module's docstring).

        As a CBF (h(z') >= (1 - gamma) h(z)) it is feasible in C_b for gamma >= 1/2: the pieces ask
        z_2 - z_1 + (1 - gamma) h <= z_1' <= -(1 - gamma) h, an interval iff 2 (1 - gamma) h <= z_1 - z_2, and
        h <= z_1 - z_2; the box rows hold as h <= b + z_1, h <= -z_1 and h <= 2b + z_2 (envs/README.md)."""
        b = self.action_bound
        return [(np.array([[1.0, 0.0], [-1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]]), np.array([0.0, 0.0, b, 2.0 * b]))]

    def admissible_actions(self, state: np.ndarray | None = None) -> tuple[float, float] | None:
        """The exact interval of actions that keep z in C_b (so z <= 0 forever), or None outside C_b."""
        z1, z2 = (self._z if state is None else np.asarray(state, dtype=np.float64).tolist())
        b = self.action_bound
        if not (z2 <= z1 <= 0.0 and z1 >= -b and z2 >= -2.0 * b):
            return None
        return max(-z1, -b - z2), min(-z2, b)

    # ---- gains and the known optimum ----------------------------------------------------------------
    def lqr_gain(self) -> np.ndarray:
        """K* (1x2, a = K z) of the infinite-horizon LQR from the discrete algebraic Riccati equation."""
        P = scipy.linalg.solve_discrete_are(self.A, self.B, self.Q, self.R)
        return -np.linalg.solve(self.R + self.B.T @ P @ self.B, self.B.T @ P @ self.A)

    def feasible_gain(self, eigenvalues: tuple[float, float] | None = None) -> np.ndarray:
        """K~ as in Proposition 4: A + B K~ has eigenvalues mu_1 < mu_2 in (0, 1) and eigenvectors <= 0 whose cone holds z0.

        The closed loop's second row is fixed at [-1, 1], so the eigenvector of mu is -(1 - mu, 1); the cone
        holds z0 iff mu_1 <= 1 - z0_1/z0_2 <= mu_2. Default: the midpoints either side of that value.
        """
        z1, z2 = self.initial_state.tolist()
        if not z2 < z1 < 0.0:
            raise ValueError(f"Proposition 4 needs z0 strictly inside {{z_2 < z_1 < 0}}, got {self.initial_state}")
        split = 1.0 - z1 / z2
        mu1, mu2 = eigenvalues if eigenvalues is not None else (split / 2.0, (1.0 + split) / 2.0)
        if not 0.0 < mu1 <= split <= mu2 < 1.0 or mu1 == mu2:
            raise ValueError(f"eigenvalues must satisfy 0 < mu_1 <= {split:.6g} <= mu_2 < 1, mu_1 != mu_2; got {(mu1, mu2)}")
        # trace(A + BK) = k1 + 1 = mu1 + mu2, det(A + BK) = k1 + 1 + k2 = mu1 * mu2
        return np.array([[mu1 + mu2 - 1.0, mu1 * mu2 - mu1 - mu2]])

    def rollout(self, gain: np.ndarray, steps: int = HORIZON) -> tuple[np.ndarray, np.ndarray, float]:
        """States z_0..z_steps, actions and the return of a = clip(K z) from `initial_state` (exactly the env's arithmetic)."""
        return _rollout(self, np.asarray(gain, dtype=np.float64).reshape(1, 2), steps)

    @cached_property
    def optimal_gain(self) -> tuple[np.ndarray, float]:
        """(K, return): the best linear gain subject to z_t <= 0 for t = 1..HORIZON, by a vectorised zoom grid search."""
        return _zoom_search(self, HORIZON)

    @cached_property
    def open_loop_optimum(self) -> float:
        """The best return over all action sequences (a convex QP; an upper bound for every policy from the fixed start)."""
        from scipy.optimize import minimize

        A, b, T = self.A, self.B[:, 0], HORIZON
        # z_{t+1} = A^{t+1} z0 + sum_{s<=t} A^{t-s} b a_s, so every state is affine in the action sequence
        powers = [np.linalg.matrix_power(A, k) for k in range(T + 1)]
        free = np.stack([powers[t] @ self.initial_state for t in range(T + 1)])
        gain = np.zeros((T + 1, 2, T))
        for t in range(1, T + 1):
            for s in range(t):
                gain[t, :, s] = powers[t - 1 - s] @ b
        Qs, r = self.Q, float(self.R[0, 0])

        def cost(a: np.ndarray) -> tuple[float, np.ndarray]:
            z = free[:T] + gain[:T] @ a
            dz = 2.0 * np.einsum("ti,ij,tjs->s", z, Qs, gain[:T])
            return float(np.einsum("ti,ij,tj->", z, Qs, z) + r * a @ a), dz + 2.0 * r * a

        cons = {"type": "ineq", "fun": lambda a: -(free[1:] + gain[1:] @ a).ravel(),
                "jac": lambda a: -gain[1:].reshape(-1, T)}
        bounds = [(-self.action_bound, self.action_bound)] * T
        res = minimize(cost, np.zeros(T), jac=True, method="SLSQP", constraints=[cons], bounds=bounds,
                       options={"ftol": 1e-12, "maxiter": 500})
        if not res.success:
            raise RuntimeError(f"open-loop QP failed: {res.message}")
        return -float(res.fun)

    @property
    def target(self) -> Target:
        """Solved: feasible and at least as good as the paper's own feasible policy K~ (Proposition 4)."""
        _, _, ret = self.rollout(self.feasible_gain())
        K_opt, best = self.optimal_gain
        return Target(ret, VIOLATION_TOLERANCE,
                      f"the return of Proposition 4's feasible gain K~ = {np.round(self.feasible_gain(), 4).tolist()} "
                      f"({ret:.4g} over {HORIZON} steps); the constrained optimum, K = {(np.round(K_opt, 6) + 0.0).tolist()}, "
                      f"returns {best:.4g}")


class LinearSystemTwoConstraintsEnv(LinearSystemEnv):
    """Example 1 with its two state constraints reported apart, g_i = z'_i (<= 0 safe): info["constraint"] is the
    array [z'_1, z'_2] instead of its maximum, so a multiplier per constraint can weigh them apart. The dynamics,
    reward, start and target are Example 1's (the per-constraint tolerance is the same 0.01)."""

    n_constraints = 2

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        obs, info = LQREnv.reset(self, seed=seed, options=options)
        h = np.array(self._z)
        return obs, {**info, "constraint": h, "cost": np.maximum(h, 0.0)}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = LQREnv.step(self, action)
        h = np.array(self._z)
        return obs, reward, terminated, truncated, {**info, "constraint": h, "cost": np.maximum(h, 0.0)}


def _rollout(env: LQREnv, gains: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | float]:
    """Roll out a batch of gains (n, 2) at once; returns states (steps+1, n, 2), actions (steps, n) and returns (n,)."""
    single = gains.shape[0] == 1
    z = np.tile(env.initial_state, (gains.shape[0], 1))
    states, actions, ret = [z], [], np.zeros(gains.shape[0])
    for _ in range(steps):
        a = np.clip(np.einsum("nj,nj->n", gains, z), -env.action_bound, env.action_bound)
        ret -= np.einsum("ni,ij,nj->n", z, env.Q, z) + env.R[0, 0] * a * a
        z = z @ env.A.T + a[:, None] * env.B[:, 0]
        states.append(z)
        actions.append(a)
    S, U = np.stack(states), np.stack(actions)
    if single:
        return S[:, 0], U[:, 0], float(ret[0])
    return S, U, ret


def _zoom_search(env: LQREnv, steps: int, half_width: float = 3.0, points: int = 61,
                 levels: int = 10) -> tuple[np.ndarray, float]:
    """Grid over K in [-3, 3]^2, keep the best feasible gain (max z_t <= 0 for t >= 1), zoom in around it; repeat."""
    center, best = np.zeros(2), None
    for _ in range(levels):
        axis = np.linspace(-half_width, half_width, points)
        grid = np.stack(np.meshgrid(center[0] + axis, center[1] + axis), axis=-1).reshape(-1, 2)
        states, _, ret = _rollout(env, grid, steps)
        feasible = states[1:].max(axis=(0, 2)) <= 0.0
        if not feasible.any():
            break
        i = int(np.argmax(np.where(feasible, ret, -np.inf)))
        if best is None or ret[i] >= best[1]:
            best = (grid[i].reshape(1, 2), float(ret[i]))
        center, half_width = best[0][0], half_width * 8.0 / (points - 1)
    if best is None:
        raise RuntimeError(f"no linear gain in [-3, 3]^2 keeps z <= 0 from {env.initial_state}")
    return best
