"""PID-Lagrangian (Stooke, Achiam and Abbeel 2020): the multiplier from a PID controller on the violation, whose
proportional and derivative terms damp the oscillation of plain dual ascent; once per outer iteration, or every
`every` training steps inside the learner, from the training episodes (Stooke et al.'s per-rollout setting)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from icrl_bench.baselines.multipliers import TrainingCosts
from icrl_bench.baselines.outer_loop import MultiplierMethod
from icrl_bench.baselines.solver import Evaluation
from icrl_bench.suite.errors import check_range
from icrl_bench.suite.registry import register


@dataclass(frozen=True)
class PIDMultipliers:
    """lambda = max(0, Kp*e + Ki*I + Kd*max(0, e - e_prev)) with e = E[sum_t gamma^t Relu(g)] (the cost limit of a
    per-step constraint is 0), I <- max(0, I + e); the suite's lam is -lambda. The integral and the previous error are
    the rule's own state. With Kp = Kd = 0 it is dual ascent with step Ki (the `lagrangian`). With `every` > 0, e is
    the mean of the training episodes that ended in the last `every` steps instead, and the outer iteration leaves
    lambda alone. Stooke et al.'s EMA smoothing of the derivative is left out."""

    kp: float
    ki: float
    kd: float
    lam: float = 0.0
    integral: float = 0.0
    previous: float = 0.0
    rho: float = 0.0
    every: int = 0

    @property
    def update_every(self) -> int:
        return self.every

    def updated(self, evaluation: Evaluation) -> PIDMultipliers:
        return self if self.every else self._step(evaluation.discounted_violation)

    def updated_in_learner(self, costs: TrainingCosts) -> PIDMultipliers:
        return self._step(costs.discounted_violation)

    def _step(self, error: float) -> PIDMultipliers:
        integral = max(0.0, self.integral + error)
        pid = self.kp * error + self.ki * integral + self.kd * max(0.0, error - self.previous)
        return replace(self, lam=-max(0.0, pid), integral=integral, previous=error)

    def state(self) -> dict[str, Any]:
        return {"lam": self.lam, "integral": self.integral, "previous": self.previous}

    def with_state(self, state: Mapping[str, Any]) -> PIDMultipliers:
        return replace(self, **state)


@register("pid-lagrangian")
def pid_lagrangian(kp: float = 0.05, ki: float = 0.01, kd: float = 0.05, every: int = 0) -> MultiplierMethod:
    """PID-Lagrangian (Stooke et al. 2020): lam from a PID on the discounted violation, per iteration or every N steps."""
    for name, value in (("kp", kp), ("ki", ki), ("kd", kd)):
        check_range(name, value, value >= 0, ">= 0 (a gain of the PID controller on the violation)")
    check_range("ki", ki, kp + ki + kd > 0, "> 0 where kp and kd are 0 (some gain must move lam)")
    check_range("every", every, every >= 0, ">= 0 (training steps between updates; 0: once per outer iteration)")
    return MultiplierMethod(PIDMultipliers(kp=kp, ki=ki, kd=kd, every=every))
