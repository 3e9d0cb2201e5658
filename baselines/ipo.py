"""IPO (Liu, Ding and Liu 2020, "IPO: Interior-point Policy Optimization under Constraints", AAAI): a log-barrier
surrogate, here on each step's violation instead of the episode's cost, with the barrier weight 1/t shrinking over
outer iterations as AL-RL's rho grows."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from icrl_bench.baselines.multipliers import Lam
from icrl_bench.baselines.outer_loop import MultiplierMethod
from icrl_bench.baselines.solver import Evaluation
from icrl_bench.suite.errors import check_range
from icrl_bench.suite.registry import register


def extended_log_barrier(z: np.ndarray | float, t: float) -> np.ndarray:
    """Kervadec et al.'s extended log-barrier of z <= 0 (Kervadec, Dolz, Yuan, Desrosiers, Granger and Ben Ayed,
    "Constrained deep networks: Lagrangian optimization via log-barrier extensions", EUSIPCO 2022, eq. 7):
    -(1/t) log(-z) for z <= -1/t^2, else its tangent there, t z - (1/t) log(1/t^2) + 1/t. Convex, increasing and C^1,
    finite everywhere, and the standard log-barrier as t -> infinity."""
    z = np.asarray(z, dtype=float)
    inside = z <= -1.0 / t**2
    log_part = -np.log(-np.where(inside, z, -1.0)) / t
    return np.where(inside, log_part, t * z + (2.0 * np.log(t) + 1.0) / t)


@dataclass(frozen=True)
class BarrierRule:
    r"""The per-step interior-point surrogate: r~ = r + (1/t) log(1 - Relu(g)/eps) for Relu(g) < eps (each constraint's
    term summed), i.e. Liu et al.'s (1/t) log(eps - Relu(g)) less its constant (1/t) log(eps), so that a safe step is
    unshaped as in eq. 8 (a constant per-step term would change when an episode is worth ending). Relu(g) <= 0 has
    no interior, so the slack eps gives the barrier one: the barrier's optimum approaches that of Relu(g) <= eps from
    inside, by about 1/t. Where the barrier is infinite (Relu(g) >= eps) it is extended as Kervadec et al. extend it
    (`extended_log_barrier`): r~ = r - [psi_t(Relu(g)/eps - 1) - psi_t(-1)], linear with slope t/eps past
    Relu(g) = eps(1 - 1/t^2), so a violating step costs a finite penalty that grows with t. Update after each outer
    iteration: t <- c_t * t. No multiplier: lam = 0 and rho = 0 are what the records keep (t is the rule's state).
    On a 0/1 cost (the grid, the pendulum) eps must be below 1, or a violating step lies inside the barrier."""

    t: float = 1.0
    c_t: float = 1.0
    eps: float = 0.1
    constraints: int = 1

    def __post_init__(self) -> None:
        check_range("t", self.t, self.t > 0, "> 0 (the barrier's weight is 1/t)")
        check_range("c_t", self.c_t, self.c_t >= 1, ">= 1 (the barrier sharpens as t <- c_t * t)")
        check_range("eps", self.eps, self.eps > 0, "> 0 (the slack: the barrier's interior is Relu(g) < eps)")

    @property
    def lam(self) -> Lam:
        return (0.0,) * self.constraints if self.constraints > 1 else 0.0

    @property
    def rho(self) -> float:
        return 0.0

    def for_constraints(self, m: int) -> BarrierRule:
        """One barrier per constraint, with the same t and eps (`shaping` sums them over the cost's last axis)."""
        return replace(self, constraints=m)

    def shaping(self, reward: np.ndarray, cost: np.ndarray, obs: np.ndarray) -> np.ndarray:
        penalty = extended_log_barrier(np.asarray(cost) / self.eps - 1.0, self.t) - extended_log_barrier(-1.0, self.t)
        extra = np.ndim(cost) - np.ndim(reward)  # 1 where cost has a constraint axis
        return reward - (np.sum(penalty, axis=-1) if extra else penalty)

    def updated(self, evaluation: Evaluation) -> BarrierRule:
        return replace(self, t=self.c_t * self.t)

    def state(self) -> dict[str, Any]:
        return {"t": self.t}

    def with_state(self, state: Mapping[str, Any]) -> BarrierRule:
        return replace(self, **state)


@register("ipo")
def ipo(t0: float = 1.0, c_t: float = 1.0, eps: float = 0.1) -> MultiplierMethod:
    """IPO (Liu et al. 2020) per step: r + (1/t) log(1 - Relu(g)/eps), Kervadec's linear extension past eps, t <- c_t*t."""
    return MultiplierMethod(BarrierRule(t=t0, c_t=c_t, eps=eps))
