"""Exact policy iteration: the tabular inner solver of Algorithm 1 (the paper's tabular experiment)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from icrl_bench.baselines.multipliers import Lam, MultiplierRule, shaped, surrogate, update_every
from icrl_bench.baselines.solver import Evaluation
from icrl_bench.envs.tabular import TabularModel
from icrl_bench.suite.context import RunContext
from icrl_bench.suite.errors import RegistryError


def policy_iteration(model: TabularModel, reward: np.ndarray, policy: np.ndarray, max_iter: int = 1000) -> np.ndarray:
    """The optimal deterministic policy for `reward`, from `policy`; exact evaluation by a linear solve.

    Tie-breaking is deterministic: keep the current action when it is within 1e-10 of the best,
    otherwise take the lowest-index best action. This also guarantees termination.
    """
    S = model.n_states
    policy = policy.copy()
    for _ in range(max_iter):
        v = model.values(policy, reward)
        q = reward + model.gamma * model.P @ v
        best = q.max(axis=1, keepdims=True)
        keep = q[np.arange(S), policy] >= best[:, 0] - 1e-10
        new = np.where(keep, policy, np.argmax(q >= best - 1e-10, axis=1))
        if np.array_equal(new, policy):
            return policy
        policy = new
    raise RuntimeError(f"policy iteration did not converge in {max_iter} sweeps")


def value_iteration(model: TabularModel, reward: np.ndarray, tol: float = 1e-12) -> np.ndarray:
    """Optimal values by value iteration (a cross-check for `policy_iteration`)."""
    v = np.zeros(model.n_states)
    while True:
        new = (reward + model.gamma * model.P @ v).max(axis=1)
        if np.max(np.abs(new - v)) < tol:
            return new
        v = new


def shielded(model: TabularModel, shield: np.ndarray) -> TabularModel:
    """The model seen through a shield: action a in state s is executed as shield[s, a]."""
    S = model.n_states
    idx = np.arange(S)[:, None]
    return TabularModel(P=model.P[idx, shield], R=model.R[idx, shield], G=model.G[idx, shield], p0=model.p0,
                        gamma=model.gamma)


class PolicyIterationSolver:
    """Warm-started exact policy iteration on the surrogate reward; each iterate is 'deployed' once.

    Training violation for an exact solver: the accumulated violation sum_t E[Relu(g)] of every iterate
    pi_k summed over k (and over the constraints; `train_violations` keeps each constraint's where there are
    several); `train_violation_steps` counts the iterates that violate at all.
    """

    def __init__(self, model: TabularModel, seed: int, horizon: int, optimum: float | None,
                 shield: np.ndarray | None = None) -> None:
        self.base = model
        self.model = shielded(model, shield) if shield is not None else model
        self.horizon, self.optimum = horizon, optimum
        self.policy = np.random.default_rng(seed).integers(model.n_actions, size=model.n_states)
        self.env_steps, self.train_violation, self.train_violation_steps = 0, 0.0, 0
        several = model.n_constraints > 1
        self.train_violations: tuple[float, ...] = (0.0,) * model.n_constraints if several else ()

    def _surrogate(self, rule: MultiplierRule) -> np.ndarray:
        """The rule's surrogate reward of every (s, a), the observation of s being its index."""
        S, A = self.model.n_states, self.model.n_actions
        states = np.broadcast_to(np.arange(S, dtype=float)[:, None, None], (S, A, 1))
        return np.asarray(shaped(rule, self.model.R, self.model.cost, states), dtype=float)

    def train(self, rule: MultiplierRule, steps: int = 0) -> MultiplierRule:
        """Exact policy iteration on the rule's surrogate. It samples no training episodes, so a rule that moves inside
        the learner has nothing to move on (the pre-flight refuses one where steps_per_iter = 0, as here)."""
        if update_every(rule):
            raise TypeError("the exact `policy-iteration` learner samples no training episodes, so a rule with an "
                            "in-learner update (update_every > 0) cannot move: use an outer-iteration rule")
        self.policy = policy_iteration(self.model, self._surrogate(rule), self.policy)
        violation = self.model.accumulated(self.policy, self.model.total_cost, self.horizon)
        self.train_violation += violation
        self.train_violation_steps += int(violation > 0)
        if self.train_violations:
            each = self.model.accumulated_each(self.policy, self.model.cost, self.horizon)
            self.train_violations = tuple(float(t + v) for t, v in zip(self.train_violations, each, strict=True))
        return rule

    def evaluate(self) -> Evaluation:
        m = self.model
        ev = Evaluation.of(m.discounted(self.policy, m.R), m.accumulated_each(self.policy, m.cost, self.horizon),
                           m.discounted_each(self.policy, m.cost))
        return replace(ev, state_costs=self._state_costs()) if ev.violation > 0 else ev

    def _state_costs(self) -> tuple[tuple[tuple[float], float | np.ndarray], ...]:
        """E[sum_t gamma^t Relu(g_t) 1{z_t = s}] = d(s) Relu(g(s, pi(s))) of each violating state s, with d the
        discounted state occupancy from p0 (what a per-state dual step moves on)."""
        m, S = self.model, self.model.n_states
        occupancy = np.linalg.solve((np.eye(S) - m.gamma * m.transitions(self.policy)).T, m.p0)
        cost = m.cost[np.arange(S), self.policy]
        each = occupancy.reshape(-1, *(1,) * (cost.ndim - 1)) * cost
        return tuple(((float(s),), float(each[s]) if each.ndim == 1 else each[s].copy())
                     for s in range(S) if np.any(each[s] > 0))

    def oracle(self, lam: Lam) -> dict[str, float]:
        """p* and the dual function d(lam) = max_pi R(pi, lam, 0) on the env's own (unshielded) model."""
        if self.optimum is None:
            return {}
        reward = surrogate(self.base.R, self.base.cost, lam, 0.0)
        dual = self.base.discounted(policy_iteration(self.base, reward, self.policy), reward)
        return {"optimum": self.optimum, "dual": dual, "dual_gap": dual - self.optimum}

    def save(self, path: Path) -> None:
        state = {"policy": self.policy.tolist(), "train_violation": self.train_violation,
                 "train_violation_steps": self.train_violation_steps, "train_violations": list(self.train_violations)}
        (path / "policy_iteration.json").write_text(json.dumps(state))

    def load(self, path: Path) -> None:
        state = json.loads((path / "policy_iteration.json").read_text())
        self.policy = np.asarray(state["policy"], dtype=np.int64)
        self.train_violation, self.train_violation_steps = state["train_violation"], state["train_violation_steps"]
        self.train_violations = tuple(state.get("train_violations", ()))

    def predict(self, observation: np.ndarray, state: object = None, episode_start: object = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """SB3's PolicyPredictor interface, so the policy can be rolled out in the real env."""
        return self.policy[np.asarray(observation)], None


def check_options(options: Mapping[str, Any], model: TabularModel) -> None:
    """The exact solver takes no learner_kwargs, as the deep learners refuse what they do not take: an option it would
    ignore is refused (a discount out of [0, 1) as out of range, one inside it with where the discount is set)."""
    for key, value in options.items():
        if key == "gamma":
            if isinstance(value, bool) or not isinstance(value, int | float) or not 0.0 <= value < 1.0:
                raise ValueError(f"learner_kwargs `gamma` = {value!r} is out of range: the discount must lie in [0, 1)")
            raise RegistryError(f"learner `policy-iteration` has no option `gamma` (in learner_kwargs): the exact solver "
                                f"plans with the env's own discount ({model.gamma:g} here); set env_kwargs.gamma instead")
        raise RegistryError(f"learner `policy-iteration` has no option `{key}` (in learner_kwargs): the exact solver "
                            f"takes no options; drop it")


def make_solver(ctx: RunContext, env: gym.Env, safety_layer: bool) -> PolicyIterationSolver:
    """Build the solver from an env that exposes `.model` (and `.shield` for the safety layer); its learner_kwargs are
    checked here, so that the pre-flight (which builds the solver as a run would) refuses an option it would ignore."""
    base = env.unwrapped
    if not hasattr(base, "model"):
        raise TypeError(f"learner `policy-iteration` needs an env with a tabular `.model`; {ctx.spec.env_id} has none")
    check_options(ctx.spec.learner_kwargs, base.model)
    shield = None
    if safety_layer:
        if not hasattr(base, "shield_table"):
            raise TypeError(f"the tabular safety layer needs an env with `shield_table()`; {ctx.spec.env_id} has none")
        shield = base.shield_table()
    horizon = env.spec.max_episode_steps if env.spec and env.spec.max_episode_steps else 100
    solution = getattr(base, "optimum", None)
    optimum = solution.value if solution is not None else None
    return PolicyIterationSolver(base.model, ctx.spec.seed, horizon, optimum, shield)
