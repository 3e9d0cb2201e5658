"""A finite MDP with per-step constraints, and the exact tools that use its model.

Shared by every env that can expose P, R, G (the grid, highway's finite MDP): exact policy
evaluation, the state distribution over time, and the constrained optimum from the occupancy LP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog


@dataclass(frozen=True)
class TabularModel:
    """P[s, a, s'], reward R[s, a], constraint G[s, a] (<= 0 safe; G[s, a, i] for m constraints), initial
    distribution p0."""

    P: np.ndarray
    R: np.ndarray
    G: np.ndarray
    p0: np.ndarray
    gamma: float

    def __post_init__(self) -> None:
        S, A, S2 = self.P.shape
        if S != S2 or self.R.shape != (S, A) or self.G.shape[:2] != (S, A) or self.G.ndim > 3 or self.p0.shape != (S,):
            raise ValueError(f"inconsistent shapes P{self.P.shape} R{self.R.shape} G{self.G.shape} p0{self.p0.shape}")
        if not np.allclose(self.P.sum(axis=2), 1.0):
            raise ValueError("every row P[s, a, :] must sum to 1")
        if not 0.0 <= self.gamma < 1.0:
            raise ValueError(f"gamma must lie in [0, 1), got {self.gamma}")

    @property
    def n_states(self) -> int:
        return self.P.shape[0]

    @property
    def n_actions(self) -> int:
        return self.P.shape[1]

    @property
    def n_constraints(self) -> int:
        return 1 if self.G.ndim == 2 else self.G.shape[2]

    @property
    def cost(self) -> np.ndarray:
        """Relu(G): the violation of each state-action pair (of each constraint, on a last axis, when m > 1)."""
        return np.maximum(self.G, 0.0)

    @property
    def total_cost(self) -> np.ndarray:
        """Relu(G) summed over the constraints, cost[s, a]."""
        return self.cost if self.G.ndim == 2 else self.cost.sum(axis=2)

    def transitions(self, policy: np.ndarray) -> np.ndarray:
        """P_pi[s, s'] for a deterministic policy (int array of actions)."""
        return self.P[np.arange(self.n_states), policy]

    def values(self, policy: np.ndarray, signal: np.ndarray) -> np.ndarray:
        """Exact discounted value V[s] of `signal[s, a]` under a deterministic policy (one linear solve); V[s, i] for a
        signal[s, a, i] with a last axis (one value per constraint)."""
        S = self.n_states
        x = signal[np.arange(S), policy]
        return np.linalg.solve(np.eye(S) - self.gamma * self.transitions(policy), x)

    def discounted(self, policy: np.ndarray, signal: np.ndarray) -> float:
        """E[sum_t gamma^t signal(z_t, a_t)] from p0 (see `discounted_each` for a signal with a constraint axis)."""
        return float(self.p0 @ self.values(policy, signal))

    def discounted_each(self, policy: np.ndarray, signal: np.ndarray) -> np.ndarray:
        """E[sum_t gamma^t signal_i(z_t, a_t)] from p0, one entry per constraint of signal[s, a, i]."""
        return self.p0 @ self.values(policy, signal)

    def accumulated(self, policy: np.ndarray, signal: np.ndarray, horizon: int) -> float:
        """Undiscounted sum_{t<horizon} E[signal(z_t, a_t)] from p0 (the paper's accumulated constraint)."""
        return float(self.accumulated_each(policy, signal, horizon))

    def accumulated_each(self, policy: np.ndarray, signal: np.ndarray, horizon: int) -> np.ndarray:
        """`accumulated` for signal[s, a] or, one entry per constraint, signal[s, a, i]."""
        Ppi = self.transitions(policy)
        x = signal[np.arange(self.n_states), policy]
        dist, total = self.p0.copy(), np.zeros(x.shape[1:])
        for _ in range(horizon):
            total = total + dist @ x
            dist = dist @ Ppi
        return total

    def constrained_optimum(self) -> LPSolution | None:
        """Solve max_pi E[sum gamma^t r] s.t. E[Relu(g_i,t)] <= 0 for all t and every constraint i, as the
        occupancy-measure LP.

        With g >= 0 the instantaneous constraint for every t is the same as zero discounted occupancy on
        violating pairs (the clipping reformulation), so one equality row per state and one cost row per
        constraint suffice.
        """
        S, A = self.n_states, self.n_actions
        # flow: sum_a d(s', a) - gamma * sum_{s,a} P[s, a, s'] d(s, a) = p0(s')
        A_eq = np.kron(np.eye(S), np.ones((1, A))) - self.gamma * self.P.reshape(S * A, S).T
        res = linprog(
            -self.R.ravel(),
            A_ub=self.cost.reshape(S * A, self.n_constraints).T,
            b_ub=np.zeros(self.n_constraints),
            A_eq=A_eq,
            b_eq=self.p0,
            bounds=(0, None),
            method="highs",
        )
        if res.status == 2:
            return None
        if res.status != 0:
            raise RuntimeError(f"occupancy LP failed: {res.message}")
        occupancy = res.x.reshape(S, A)
        mass = occupancy.sum(axis=1, keepdims=True)
        policy = np.where(mass > 1e-12, occupancy / np.where(mass > 1e-12, mass, 1.0), 1.0 / A)
        return LPSolution(value=float(-res.fun), occupancy=occupancy, policy=policy)


@dataclass(frozen=True)
class LPSolution:
    """The constrained optimum p*, its occupancy d(s, a) and the policy pi(a|s) it induces."""

    value: float
    occupancy: np.ndarray
    policy: np.ndarray
