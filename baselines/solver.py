"""The inner-solver interface of Algorithm 1, and the lookup from a learner name to a solver."""

from __future__ import annotations

import importlib
import importlib.util
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import gymnasium as gym
import numpy as np

from icrl_bench.suite.context import RunContext
from icrl_bench.suite.spec import RunSpec, json_key

if TYPE_CHECKING:
    from icrl_bench.baselines.multipliers import Lam, MultiplierRule


@dataclass(frozen=True)
class Evaluation:
    """A policy measured on the unshaped env: task return, sum_t Relu(g) and sum_t gamma^t Relu(g), summed over the
    constraints; with several constraints, also each constraint's (empty for one)."""

    ret: float
    violation: float
    discounted_violation: float
    violations: tuple[float, ...] = ()
    discounted_violations: tuple[float, ...] = ()
    state_costs: tuple[tuple[Any, float | np.ndarray], ...] = field(default=(), compare=False)
    """Where the policy violated, for rules that step per state: (the observation a violating step was taken from,
    its gamma^t Relu(g), per constraint where there are several) weighted by 1 / episodes, one entry per violating
    step (per violating state for an exact solver), so that the entries of a state sum to E[sum_t gamma^t Relu(g_t)
    1{z_t = s}]. Empty where nothing violated (and in evaluations made by hand)."""

    @property
    def discounted_each(self) -> float | tuple[float, ...]:
        """The discounted violation per constraint (the float itself for one constraint): what a dual step uses."""
        return self.discounted_violations or self.discounted_violation

    @classmethod
    def of(cls, ret: float, violation: float | np.ndarray, discounted_violation: float | np.ndarray) -> Evaluation:
        """An evaluation from per-constraint means (arrays of m entries; floats, or one entry, for one constraint)."""
        if np.size(violation) == 1:
            return cls(float(ret), float(np.sum(violation)), float(np.sum(discounted_violation)))
        v, d = np.asarray(violation, dtype=float), np.asarray(discounted_violation, dtype=float)
        return cls(float(ret), float(v.sum()), float(d.sum()), tuple(map(float, v)), tuple(map(float, d)))


class InnerSolver(Protocol):
    """Optimises the surrogate reward from a warm start; keeps the account of its training violation."""

    env_steps: int
    train_violation: float
    train_violation_steps: int

    def train(self, rule: MultiplierRule, steps: int) -> MultiplierRule:
        """Improve the policy on the surrogate r + lam*Relu(g) - rho/2*Relu(g)^2 of `rule` (`steps` env steps; exact
        solvers ignore it) and return the rule as training left it (moved inside the learner where it does that)."""

    def evaluate(self) -> Evaluation:
        """Measure the current policy on the unshaped env."""

    def oracle(self, lam: Lam) -> dict[str, float]:
        """Known optimum p* and dual d(lam) where the env's model gives them, else {}."""

    def save(self, path: Path) -> None:
        """Write everything needed to continue exactly from here."""

    def load(self, path: Path) -> None:
        """Restore what `save` wrote."""

    # Optional: `diagnostics() -> dict[str, float]`, the solver's own numbers for the record of the iteration just
    # trained (a safety layer's `projected_steps`), kept beside the rule's in `IterationRecord.diagnostics`.


SolverFactory = Callable[[RunContext, gym.Env, bool], InnerSolver]

# learner name -> "module:function" building the solver; the module is imported only when used.
_SOLVERS: dict[str, str] = {
    "policy-iteration": "icrl_bench.baselines.policy_iteration:make_solver",
}
_PREFIXED: dict[str, str] = {
    "rejax:": "icrl_bench.baselines.jax_solver:make_solver",
}
"""learner-name prefix (lower case) -> the solver of every learner so named (`rejax:PPO`, the `jax` extra)."""
REJAX_LEARNERS = ("rejax:DDPG", "rejax:PPO", "rejax:SAC", "rejax:TD3")
"""The rejax learners `baselines/jax_solver.py` builds, named here so that listing them imports no JAX."""
_SB3_FALLBACK = "icrl_bench.baselines.sb3_solver:make_solver"


def _solver_target(learner: str) -> str:
    """The "module:function" of `learner`'s solver: the suite's own, a prefix's (rejax:), else SB3's (and sbx:)."""
    if learner in _SOLVERS:
        return _SOLVERS[learner]
    prefixed = [target for prefix, target in _PREFIXED.items() if learner.lower().startswith(prefix)]
    return prefixed[0] if prefixed else _SB3_FALLBACK


def prefixed_learners() -> list[str]:
    """The learners of the prefixed solvers whose library is installed (rejax's with the `jax` extra)."""
    return list(REJAX_LEARNERS) if importlib.util.find_spec("rejax") is not None else []


def own_learners() -> list[str]:
    """The learners the suite solves itself (exact policy iteration), not through stable-baselines3."""
    return list(_SOLVERS)


_RETURNS = {"policy-iteration": "discounted value E[Σ_t γ^t r_t] of the final policy from the start distribution p0 "
                                 "(exact, no sampling)"}
"""What a solver's evaluation return is, where it is not the sampled episode return (`return_definition`)."""


def return_definition(learner: str) -> str | None:
    """What `learner`'s "final return" is where it is not the undiscounted return of sampled evaluation episodes."""
    return _RETURNS.get(learner)


def preload_modules(learners: Iterable[str]) -> list[str]:
    """The modules a worker process of runs with `learners` imports once ahead: each one's solver and its library
    (torch for SB3's, sbx for `sbx:` names; JAX, flax and rejax come with the JAX solver, ~5 s a run otherwise)."""
    modules: list[str] = []
    for learner in learners:
        solver = _solver_target(learner).split(":")[0]
        library = ["torch"] if solver == _SB3_FALLBACK.split(":")[0] else []
        library += ["sbx"] if learner.lower().startswith("sbx:") else []
        modules += [m for m in (*library, solver) if m not in modules]
    return modules


def uses_jax(learner: str) -> bool:
    """Whether a run with `learner` computes in JAX (the rejax solver, an `sbx:` learner): its worker needs XLA's
    flags set before JAX is first imported."""
    return "sbx" in preload_modules([learner]) or _solver_target(learner) in _PREFIXED.values()


def writes_learner_logs(learner: str) -> bool:
    """Whether a run with `learner` can write `--learner-logs`: SB3's logger does; the suite's own solvers and the
    rejax ones have none."""
    return _solver_target(learner) == _SB3_FALLBACK


def make_solver(ctx: RunContext, env: gym.Env, safety_layer: bool = False) -> InnerSolver:
    """The inner solver named by `ctx.spec.learner`: exact policy iteration, a rejax learner, or a stable-baselines3
    one."""
    module, func = _solver_target(ctx.spec.learner).split(":")
    factory: Any = getattr(importlib.import_module(module), func)
    return factory(ctx, env, safety_layer)


_CHECKED: set[str] = set()
"""The solver settings (`json_key`s) whose build a pre-flight has seen succeed in this process."""


def check_solver(spec: RunSpec, safety_layer: bool = False) -> None:
    """Before any training (after `suite.env_check.check_env`): build the run's inner solver as a run would, and
    raise what the learner rejects (its name, its options, the env's action or observation space); each distinct
    setting is built once per process, however many algorithms share it."""
    key = json_key([spec.env_id, spec.env_kwargs, spec.learner, spec.learner_kwargs, spec.budget, safety_layer])
    if key in _CHECKED:
        return
    env = gym.make(spec.env_id, **spec.env_kwargs)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            solver = make_solver(RunContext(spec, Path(tmp) / "checkpoint"), env, safety_layer)
            close = getattr(solver, "close", None)
            if close is not None:
                close()
    finally:
        env.close()
    _CHECKED.add(key)


def check_any_algorithm(algorithm: Any, spec: RunSpec) -> None:
    """The registry's default pre-flight, for an algorithm without a `check` of its own: its learner and options, as
    the built-in inner solvers would take them (with a safety layer where its `safety_layer` is true)."""
    check_solver(spec, bool(getattr(algorithm, "safety_layer", False)))
