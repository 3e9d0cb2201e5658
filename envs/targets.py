"""The solved target of an env: what the convergence metric compares each evaluated policy against."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

EVAL_SEED = 10_000_019
"""Evaluation episode i starts from `reset(seed=EVAL_SEED + i)` in every run, algorithm and reference controller: one
fixed test set of start states, so eval numbers (and a measured target) compare like with like across seeds."""


def eval_seed(i: int) -> int:
    """The reset seed of evaluation episode i."""
    return EVAL_SEED + i


@dataclass(frozen=True)
class Target:
    """A policy is solved when its eval return >= `return_threshold` and its eval violation <= `violation_tolerance`
    (the violation of every constraint, where there are several)."""

    return_threshold: float
    violation_tolerance: float
    source: str

    def solved(self, eval_return: float, eval_violation: float, each: tuple[float, ...] = ()) -> bool:
        within = all(v <= self.violation_tolerance for v in each) if each else eval_violation <= self.violation_tolerance
        return eval_return >= self.return_threshold and within


def target_of(env: gym.Env) -> Target | None:
    """The env's declared target (its `target` attribute), or None when it has none."""
    return getattr(env.unwrapped, "target", None)


def score_policy(env: gym.Env, policy: Callable[[Any], Any], episodes: int, max_steps: int) -> tuple[float, float]:
    """Mean undiscounted return and mean episode violation (sum of info["cost"]) of `policy(obs)` over the first
    `episodes` evaluation starts: how the measured targets are derived from a reference controller (pendulum, highway).
    """
    returns, violations = [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=eval_seed(i))
        ret = violation = 0.0
        for _ in range(max_steps):
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            ret += float(reward)
            violation += info["cost"]
            if terminated or truncated:
                break
        returns.append(ret)
        violations.append(violation)
    return float(np.mean(returns)), float(np.mean(violations))
