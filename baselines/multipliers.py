"""The multiplier state of Algorithm 1: the surrogate reward and the dual / penalty updates."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from suite.errors import check_range


def surrogate(reward: np.ndarray | float, cost: np.ndarray | float, lam: float, rho: float) -> np.ndarray | float:
    """Eq. 8: r + lam * Relu(g) - (rho / 2) * Relu(g)^2, with `cost` = Relu(g); floats or broadcasting arrays."""
    return reward + lam * cost - 0.5 * rho * cost * cost


@dataclass(frozen=True)
class Multipliers:
    r"""lam <= 0 (the Lagrange multiplier), rho >= 0 (the quadratic penalty) and how they move.

    Surrogate (eq. 8): r~ = r + lam * Relu(g) - (rho / 2) * Relu(g)^2.
    Update after each outer iteration: lam <- min(0, lam - lr * E[sum_t gamma^t Relu(g)]), rho <- c_rho * rho.
    """

    lam: float = 0.0
    rho: float = 0.0
    c_rho: float = 1.0
    lr: float = 0.01
    dual_update: bool = True

    def __post_init__(self) -> None:
        check_range("lam", self.lam, self.lam <= 0, "<= 0 (the multiplier of a <= 0 constraint)")
        check_range("rho", self.rho, self.rho >= 0, ">= 0 (the quadratic penalty)")
        check_range("c_rho", self.c_rho, self.c_rho >= 1, ">= 1 (the penalty grows as rho <- c_rho * rho)")
        check_range("lr", self.lr, self.lr > 0, "> 0 (the dual ascent step)")

    def surrogate(self, reward: np.ndarray | float, cost: np.ndarray | float) -> np.ndarray | float:
        """The surrogate reward for task reward `reward` and violation `cost` = Relu(g) (arrays broadcast)."""
        return surrogate(reward, cost, self.lam, self.rho)

    def step(self, discounted_violation: float) -> Multipliers:
        """The multipliers for the next outer iteration, given E[sum_t gamma^t Relu(g)] of the new policy."""
        lam = min(0.0, self.lam - self.lr * discounted_violation) if self.dual_update else self.lam
        return replace(self, lam=lam, rho=self.c_rho * self.rho)
