"""The multiplier rules of Algorithm 1: the surrogate reward, the interface every rule meets (and the optional one for
updates inside the inner learner), and the dual / penalty rule of AL-RL and its special cases."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, replace
from typing import Any, Protocol

import numpy as np

from icrl_bench.baselines.solver import Evaluation
from icrl_bench.suite.errors import check_range


def surrogate(reward: np.ndarray | float, cost: np.ndarray | float, lam: float, rho: float) -> np.ndarray | float:
    """Eq. 8: r + lam * Relu(g) - (rho / 2) * Relu(g)^2, with `cost` = Relu(g); floats or broadcasting arrays."""
    return reward + lam * cost - 0.5 * rho * cost * cost


class MultiplierRule(Protocol):
    """How a multiplier method weighs the violation, in the spirit of SB3's callbacks: the surrogate's weights for the
    next policy, a new rule from the full evaluation of the last one, and whatever it keeps between iterations as
    plain JSON data, so that a resumed run continues exactly (any rule, with any state of its own)."""

    @property
    def lam(self) -> float:
        """The multiplier (<= 0) of Relu(g) in the surrogate r + lam*Relu(g) - rho/2*Relu(g)^2."""
        ...

    @property
    def rho(self) -> float:
        """The quadratic penalty (>= 0)."""
        ...

    def updated(self, evaluation: Evaluation) -> MultiplierRule:
        """The rule for the next outer iteration, given pi_k's return, violation and discounted violation."""
        ...

    def state(self) -> dict[str, Any]:
        """What a checkpoint keeps (plain JSON data)."""
        ...

    def with_state(self, state: Mapping[str, Any]) -> MultiplierRule:
        """This rule at a checkpoint's `state` (the inverse of `state`)."""
        ...


@dataclass(frozen=True)
class TrainingCosts:
    """The inner learner's training episodes that ended since the rule's last in-learner update: their mean
    sum_t gamma^t Relu(g), mean sum_t Relu(g), and how many there were (at least one)."""

    discounted_violation: float
    violation: float
    episodes: int


class InLearnerRule(MultiplierRule, Protocol):
    """A rule that also moves inside the inner learner (PPO-Lagrangian's per-rollout dual step): every `update_every`
    training steps of an outer iteration (0: never), from the training episodes that ended in that window. The new
    weights shape the training steps after the update; a window in which no episode ended leaves the rule as it is
    (its episodes count in the next window of the same iteration). A rule without these members moves only between
    outer iterations, through `updated`."""

    @property
    def update_every(self) -> int:
        """Training steps between in-learner updates; it divides the iteration's steps, so none spans two."""
        ...

    def updated_in_learner(self, costs: TrainingCosts) -> MultiplierRule:
        """The rule after an in-learner update from the window's training episodes."""
        ...


def update_every(rule: MultiplierRule) -> int:
    """The rule's in-learner update period in training steps (0 for a rule that moves only between iterations)."""
    return int(getattr(rule, "update_every", 0) or 0)


@dataclass(frozen=True)
class Multipliers:
    r"""lam <= 0 (the Lagrange multiplier), rho >= 0 (the quadratic penalty) and how they move.

    Surrogate (eq. 8): r~ = r + lam * Relu(g) - (rho / 2) * Relu(g)^2.
    Update after each outer iteration: lam <- min(0, lam - lr * E[sum_t gamma^t Relu(g)]), rho <- c_rho * rho.
    With `dual_every` > 0 the lam step is taken inside the learner instead, every `dual_every` training steps, from
    the training episodes' mean sum_t gamma^t Relu(g) (PPO-Lagrangian's per-rollout update); rho still moves per
    outer iteration.
    """

    lam: float = 0.0
    rho: float = 0.0
    c_rho: float = 1.0
    lr: float = 0.01
    dual_update: bool = True
    dual_every: int = 0

    def __post_init__(self) -> None:
        check_range("lam", self.lam, self.lam <= 0, "<= 0 (the multiplier of a <= 0 constraint)")
        check_range("rho", self.rho, self.rho >= 0, ">= 0 (the quadratic penalty)")
        check_range("c_rho", self.c_rho, self.c_rho >= 1, ">= 1 (the penalty grows as rho <- c_rho * rho)")
        check_range("lr", self.lr, self.lr > 0, "> 0 (the dual ascent step)")
        check_range("dual_every", self.dual_every, self.dual_every >= 0,
                    ">= 0 (training steps between in-learner dual updates; 0: once per outer iteration)")

    @property
    def update_every(self) -> int:
        return self.dual_every if self.dual_update else 0

    def surrogate(self, reward: np.ndarray | float, cost: np.ndarray | float) -> np.ndarray | float:
        """The surrogate reward for task reward `reward` and violation `cost` = Relu(g) (arrays broadcast)."""
        return surrogate(reward, cost, self.lam, self.rho)

    def updated(self, evaluation: Evaluation) -> Multipliers:
        """The multipliers for the next outer iteration, from E[sum_t gamma^t Relu(g)] of the new policy."""
        outer = self.dual_update and not self.dual_every
        lam = min(0.0, self.lam - self.lr * evaluation.discounted_violation) if outer else self.lam
        return replace(self, lam=lam, rho=self.c_rho * self.rho)

    def updated_in_learner(self, costs: TrainingCosts) -> Multipliers:
        """One dual step inside the learner, from the training episodes' mean discounted violation."""
        return replace(self, lam=min(0.0, self.lam - self.lr * costs.discounted_violation))

    def state(self) -> dict[str, Any]:
        return asdict(self)

    def with_state(self, state: Mapping[str, Any]) -> Multipliers:
        return replace(self, **state)
