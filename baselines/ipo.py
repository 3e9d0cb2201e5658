"""IPO (Liu, Ding and Liu 2020, "IPO: Interior-point Policy Optimization under Constraints", AAAI): a log-barrier
surrogate, here on each step's violation instead of the episode's cost, with the barrier weight 1/t shrinking over
outer iterations as AL-RL's rho grows."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from icrl_bench.baselines.multipliers import Lam
from icrl_bench.baselines.outer_loop import MultiplierMethod
from icrl_bench.baselines.solver import Evaluation
from icrl_bench.suite.errors import check_range
from icrl_bench.suite.registry import register


def extended_log_barrier(z: np.ndarray | float, t: float, xp: Any = np) -> np.ndarray:
    """Kervadec et al.'s extended log-barrier of z <= 0 (Kervadec, Dolz, Yuan, Desrosiers, Granger and Ben Ayed,
    "Constrained deep networks: Lagrangian optimization via log-barrier extensions", EUSIPCO 2022, eq. 7):
    -(1/t) log(-z) for z <= -1/t^2, else its tangent there, t z - (1/t) log(1/t^2) + 1/t. Convex, increasing and C^1,
    finite everywhere, and the standard log-barrier as t -> infinity. `xp` is the array namespace (numpy, or
    jax.numpy with a traced t, for the JAX learners)."""
    z = xp.asarray(z, dtype=float) if xp is np else xp.asarray(z)
    inside = z <= -1.0 / t**2
    log_part = -xp.log(-xp.where(inside, z, -1.0)) / t
    return xp.where(inside, log_part, t * z + (2.0 * xp.log(t) + 1.0) / t)


def barrier_surrogate(xp: Any, reward: Any, cost: Any, weights: tuple[Any, ...], obs: Any = None) -> Any:
    """The barrier surrogate of `BarrierRule` as a pure function of the array namespace `xp` and its weights
    (t, eps): r - sum_i [psi_t(Relu(g_i)/eps - 1) - psi_t(-1)], `cost` of shape B or B + (m,) (summed over m), the
    observations `obs` unread (the barrier is the same in every state). The numpy `shaping` and the JAX learners
    (traced t and eps, so a growing t compiles nothing) both compute it (`SurrogateFn` in baselines/jax_solver.py)."""
    t, eps = weights
    penalty = extended_log_barrier(xp.asarray(cost) / eps - 1.0, t, xp) - extended_log_barrier(-1.0, t, xp)
    extra = xp.ndim(cost) - xp.ndim(reward)  # 1 where cost has a constraint axis
    return reward - (xp.sum(penalty, axis=-1) if extra else penalty)


@dataclass(frozen=True)
class BarrierRule:
    r"""The per-step interior-point surrogate: r~ = r + (1/t) log(1 - Relu(g)/eps) for Relu(g) < eps (each constraint's
    term summed), i.e. Liu et al.'s (1/t) log(eps - Relu(g)) less its constant (1/t) log(eps), so that a safe step is
    unshaped as in eq. 8 (a constant per-step term would change when an episode is worth ending). Relu(g) <= 0 has
    no interior, so the slack eps gives the barrier one: the barrier's optimum approaches that of Relu(g) <= eps from
    inside, by about 1/t. Where the barrier is infinite (Relu(g) >= eps) it is extended as Kervadec et al. extend it
    (`extended_log_barrier`): r~ = r - [psi_t(Relu(g)/eps - 1) - psi_t(-1)], linear with slope t/eps past
    Relu(g) = eps(1 - 1/t^2), so a violating step costs a finite penalty that grows with t. Update after each outer
    iteration: t <- c_t * t. No multiplier: lam = 0 and rho = 0 in the surrogate, and the records keep t instead.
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
        return barrier_surrogate(np, reward, cost, self.surrogate_weights, obs)

    @property
    def surrogate_fn(self) -> Callable[..., Any]:
        """The surrogate as a pure array function (`barrier_surrogate`), for learners that trace its weights."""
        return barrier_surrogate

    @property
    def surrogate_weights(self) -> tuple[float, float]:
        """The weights `surrogate_fn` takes: (t, eps)."""
        return (self.t, self.eps)

    def updated(self, evaluation: Evaluation) -> BarrierRule:
        return replace(self, t=self.c_t * self.t)

    def state(self) -> dict[str, Any]:
        return {"t": self.t}

    def diagnostics(self) -> dict[str, float]:
        """What the records keep: the barrier's t that pi_k trains with (there is no multiplier)."""
        return {"t": self.t}

    def with_state(self, state: Mapping[str, Any]) -> BarrierRule:
        return replace(self, **state)


@register("ipo")
def ipo(t0: float = 1.0, c_t: float = 1.0, eps: float = 0.1) -> MultiplierMethod:
    """IPO (Liu et al. 2020) per step: r + (1/t) log(1 - Relu(g)/eps), Kervadec's linear extension past eps, t <- c_t*t."""
    return MultiplierMethod(BarrierRule(t=t0, c_t=c_t, eps=eps))
