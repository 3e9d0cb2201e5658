"""PID-Lagrangian (Stooke, Achiam and Abbeel 2020): the multiplier from a PID controller on the violation, whose
proportional and derivative terms damp the oscillation of plain dual ascent; once per outer iteration, or every
`update_every` training steps inside the learner, from the training episodes (Stooke et al.'s per-rollout setting)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from icrl_bench.baselines.multipliers import Lam, TrainingCosts, as_lam, broadcast_lam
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
    lambda alone. Stooke et al.'s EMA smoothing of the derivative is left out. With m constraints lam, the integral
    and the previous error are vectors, one controller per constraint with the same gains."""

    kp: float
    ki: float
    kd: float
    lam: Lam = 0.0
    integral: Lam = 0.0
    previous: Lam = 0.0
    rho: float = 0.0
    every: int = 0

    def __post_init__(self) -> None:
        for name in ("lam", "integral", "previous"):  # a checkpoint's JSON lists come back as tuples
            object.__setattr__(self, name, as_lam(getattr(self, name)))

    def for_constraints(self, m: int) -> PIDMultipliers:
        return replace(self, lam=broadcast_lam(self.lam, m), integral=broadcast_lam(self.integral, m, "integral"),
                       previous=broadcast_lam(self.previous, m, "previous"))

    @property
    def update_every(self) -> int:
        return self.every

    def updated(self, evaluation: Evaluation) -> PIDMultipliers:
        return self if self.every else self._step(evaluation.discounted_each)

    def updated_in_learner(self, costs: TrainingCosts) -> PIDMultipliers:
        return self._step(costs.discounted_each)

    def _step(self, error: Lam) -> PIDMultipliers:
        e = np.asarray(error, dtype=float)
        integral = np.maximum(0.0, np.asarray(self.integral) + e)
        pid = self.kp * e + self.ki * integral + self.kd * np.maximum(0.0, e - np.asarray(self.previous))
        return replace(self, lam=as_lam(-np.maximum(0.0, pid)), integral=as_lam(integral), previous=as_lam(e))

    def state(self) -> dict[str, Any]:
        return {name: list(v) if isinstance(v, tuple) else v
                for name, v in (("lam", self.lam), ("integral", self.integral), ("previous", self.previous))}

    def with_state(self, state: Mapping[str, Any]) -> PIDMultipliers:
        return replace(self, **state)


@register("pid-lagrangian", added=("update_every",), renamed={"every": "update_every"})
def pid_lagrangian(kp: float = 0.05, ki: float = 0.01, kd: float = 0.05, update_every: int = 0) -> MultiplierMethod:
    """PID-Lagrangian (Stooke et al. 2020): lam from a PID on the discounted violation, per iteration or every N steps."""
    for name, value in (("kp", kp), ("ki", ki), ("kd", kd)):
        check_range(name, value, value >= 0, ">= 0 (a gain of the PID controller on the violation)")
    check_range("ki", ki, kp + ki + kd > 0, "> 0 where kp and kd are 0 (some gain must move lam)")
    check_range("update_every", update_every, update_every >= 0,
                ">= 0 (training steps between updates; 0: once per outer iteration)")
    return MultiplierMethod(PIDMultipliers(kp=kp, ki=ki, kd=kd, every=update_every))
