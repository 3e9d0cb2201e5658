"""The training env's account: every step's Relu(g) (the training violation a benchmark reports), the surrogate
reward for learners that see it as their reward, and each episode's costs for rules that move inside the learner."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from icrl_bench.baselines.multipliers import Lam, TrainingCosts, surrogate
from icrl_bench.envs.costs import cost_of, costs_of

Shaping = Callable[[np.ndarray, np.ndarray, np.ndarray], Any]
"""A rule's `shaping(reward, cost, obs)` (see `ShapingRule`)."""


class AccountingWrapper(gym.Wrapper):
    """Counts every training step and its Relu(g); with `shape_reward`, the reward becomes the current surrogate.
    Each training episode's sum_t gamma^t Relu(g) and sum_t Relu(g) are kept when it ends, for in-learner rules.
    With `constraints` m > 1, also each constraint's: the training violation per constraint and, per episode, the
    discounted violation per constraint (what a vector rule steps on)."""

    def __init__(self, env: gym.Env, shape_reward: bool, constraints: int = 1) -> None:
        super().__init__(env)
        self.shape_reward, self.gamma = shape_reward, 0.99  # the solver sets its learner's gamma
        self.lam: Lam = 0.0
        self.rho = 0.0
        self.shaping: Shaping | None = None  # a rule's own surrogate (`ShapingRule`), in place of eq. 8 with lam, rho
        self.obs: Any = None  # the observation the next step is taken from (what a per-state shaping reads)
        self.steps, self.violation, self.violation_steps = 0, 0.0, 0
        self.violations = np.zeros(constraints) if constraints > 1 else None  # per constraint, where several
        self.window = [0, 0.0, 0.0]  # steps, sum of r, sum of the surrogate since the learner log last took them
        self.episode = [1.0, 0.0, 0.0]  # gamma^t, discounted and plain violation of the running episode
        self.episode_each = np.zeros(constraints)  # discounted violation of the running episode, per constraint
        self.ended: list[tuple[float, float, np.ndarray]] = []  # (discounted, plain, per constraint) of ended episodes

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self.episode = [1.0, 0.0, 0.0]
        self.episode_each = np.zeros_like(self.episode_each)
        self.obs, info = self.env.reset(**kwargs)
        return self.obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        cost = cost_of(info)
        self.steps += 1
        self.violation += cost
        self.violation_steps += cost > 0
        each = cost
        if self.violations is not None:
            each = costs_of(info)
            self.violations += each
            self.episode_each += self.episode[0] * np.asarray(each)
        if self.shaping is None:
            shaped = float(surrogate(float(reward), each, self.lam, self.rho))
        else:
            shaped = float(self.shaping(np.asarray(float(reward)), np.asarray(each), np.ravel(self.obs)))
        self.obs = obs
        self.window[0] += 1
        self.window[1] += float(reward)
        self.window[2] += shaped
        disc, dviol, viol = self.episode
        self.episode = [disc * self.gamma, dviol + disc * cost, viol + cost]
        if terminated or truncated:
            self.ended.append((self.episode[1], self.episode[2], self.episode_each))
        return obs, shaped if self.shape_reward else reward, terminated, truncated, info

    def take_ended(self) -> TrainingCosts | None:
        """The mean costs of the training episodes ended since the last call (None when none ended); clears them."""
        ended, self.ended = self.ended, []
        if not ended:
            return None
        each = tuple(map(float, np.mean([e for _, _, e in ended], axis=0))) if self.violations is not None else ()
        return TrainingCosts(discounted_violation=float(np.mean([d for d, _, _ in ended])),
                             violation=float(np.mean([v for _, v, _ in ended])), episodes=len(ended),
                             discounted_violations=each)

    def take_window(self) -> tuple[float, float]:
        """Mean task reward and mean surrogate of the training steps since the last call (NaN when there were none)."""
        n, r, s = self.window
        self.window = [0, 0.0, 0.0]
        return (r / n, s / n) if n else (float("nan"), float("nan"))

    def counters(self) -> dict[str, Any]:
        kept = {"steps": self.steps, "violation": self.violation, "violation_steps": self.violation_steps}
        return kept if self.violations is None else {**kept, "violations": self.violations.tolist()}

    def restore(self, counters: dict[str, Any]) -> None:
        """The inverse of `counters` (a checkpoint's)."""
        self.steps, self.violation = counters["steps"], counters["violation"]
        self.violation_steps = counters["violation_steps"]
        if self.violations is not None:
            self.violations = np.asarray(counters["violations"], dtype=float)
