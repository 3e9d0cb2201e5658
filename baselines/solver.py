"""The inner-solver interface of Algorithm 1, and the lookup from a learner name to a solver."""

from __future__ import annotations

import importlib
import inspect
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import gymnasium as gym
from gymnasium.envs.registration import load_env_creator

from suite.context import RunContext
from suite.errors import RegistryError, did_you_mean
from suite.spec import RunSpec


@dataclass(frozen=True)
class Evaluation:
    """A policy measured on the unshaped env: task return, sum_t Relu(g) and sum_t gamma^t Relu(g)."""

    ret: float
    violation: float
    discounted_violation: float


class InnerSolver(Protocol):
    """Optimises the surrogate reward from a warm start; keeps the account of its training violation."""

    env_steps: int
    train_violation: float
    train_violation_steps: int

    def train(self, lam: float, rho: float, steps: int) -> None:
        """Improve the policy on r + lam*Relu(g) - rho/2*Relu(g)^2 (`steps` env steps; exact solvers ignore it)."""

    def evaluate(self) -> Evaluation:
        """Measure the current policy on the unshaped env."""

    def oracle(self, lam: float) -> dict[str, float]:
        """Known optimum p* and dual d(lam) where the env's model gives them, else {}."""

    def save(self, path: Path) -> None:
        """Write everything needed to continue exactly from here."""

    def load(self, path: Path) -> None:
        """Restore what `save` wrote."""


SolverFactory = Callable[[RunContext, gym.Env, bool], InnerSolver]

# learner name -> "module:function" building the solver; the module is imported only when used.
_SOLVERS: dict[str, str] = {
    "policy-iteration": "baselines.policy_iteration:make_solver",
}
_SB3_FALLBACK = "baselines.sb3_solver:make_solver"


def make_solver(ctx: RunContext, env: gym.Env, safety_layer: bool = False) -> InnerSolver:
    """The inner solver named by `ctx.spec.learner`: exact policy iteration, or a stable-baselines3 learner."""
    target = _SOLVERS.get(ctx.spec.learner, _SB3_FALLBACK)
    module, func = target.split(":")
    factory: Any = getattr(importlib.import_module(module), func)
    return factory(ctx, env, safety_layer)


_MAKE_OPTIONS = {"max_episode_steps", "disable_env_checker", "autoreset", "apply_api_compatibility"}


def _check_env_id(spec: RunSpec) -> None:
    """The env id is registered, its kwargs are options it takes; else the closest id or option and the valid ones."""
    import envs

    if spec.env_id not in gym.registry:
        hint = did_you_mean(spec.env_id, gym.registry)
        raise RegistryError(f"no env `{spec.env_id}`.{hint} The suite's: {', '.join(envs.ICRL_IDS)}; any other Gymnasium "
                            f"id once registered (by a module given to --import).")
    entry = gym.spec(spec.env_id).entry_point
    params = inspect.signature(load_env_creator(entry) if isinstance(entry, str) else entry).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return
    valid = sorted((set(params) | _MAKE_OPTIONS) - {"self"})
    for key in spec.env_kwargs:
        if key not in valid:
            raise RegistryError(f"env `{spec.env_id}` has no option `{key}` (in env_kwargs).{did_you_mean(key, valid)} "
                                f"Valid: {', '.join(valid)}.")


def check_solver(spec: RunSpec, safety_layer: bool = False) -> None:
    """Before any training: make the env of `spec`, step it once and build its inner solver, as a run would.

    Raises on an unknown env or env option, an env whose step() reports no info["constraint"] / info["cost"], and
    whatever the learner rejects (its name, its options, the env's action or observation space).
    """
    _check_env_id(spec)
    try:
        env = gym.make(spec.env_id, **spec.env_kwargs)
    except Exception as exc:
        raise ValueError(f"env `{spec.env_id}` with env_kwargs {dict(spec.env_kwargs)} cannot be made: "
                         f"{type(exc).__name__}: {exc}") from exc
    try:
        env.reset(seed=spec.seed)
        info = env.step(env.action_space.sample())[-1]
        missing = " nor ".join(f'info["{key}"]' for key in ("constraint", "cost") if key not in info)
        if missing:
            raise TypeError(f"env `{spec.env_id}` reports no {missing} from step(), so `{spec.algo}` cannot see the "
                            f"constraint: return info[\"constraint\"] = h (<= 0 is safe) and info[\"cost\"] = max(h, 0) "
                            f"from step(), as the icrl/ envs do")
        with tempfile.TemporaryDirectory() as tmp:
            solver = make_solver(RunContext(spec, Path(tmp) / "checkpoint"), env, safety_layer)
            close = getattr(solver, "close", None)
            if close is not None:
                close()
    finally:
        env.close()
