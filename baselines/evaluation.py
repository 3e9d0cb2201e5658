"""The batched evaluation of an SB3 policy: its episodes from the fixed evaluation starts, run in lockstep so that
each step is one forward pass for every episode still running."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.base_class import BaseAlgorithm

from icrl_bench.baselines.solver import Evaluation
from icrl_bench.envs.costs import cost_of, costs_of, declared_constraints
from icrl_bench.envs.targets import eval_seed


def evaluate(model: BaseAlgorithm, envs: list[gym.Env], gamma: float,
             keep_rollout: bool = False) -> tuple[Evaluation, list[dict[str, float]]]:
    """The deterministic policy on `envs` (episode i from evaluation start i): the mean return, sum_t Relu(g) and
    sum_t gamma^t Relu(g) (each constraint's, with m > 1), where it violated (`Evaluation.state_costs`) and, with
    `keep_rollout`, the first episode's steps (see `rollout_row`)."""
    n, m = len(envs), declared_constraints(envs[0])
    obs = [env.reset(seed=eval_seed(i))[0] for i, env in enumerate(envs)]
    ret = np.zeros(n)
    viol, dviol = (np.zeros(n), np.zeros(n)) if m == 1 else (np.zeros((n, m)), np.zeros((n, m)))
    cost_fn = cost_of if m == 1 else costs_of
    active, disc, t, rollout, state_costs = list(range(n)), 1.0, 0, [], []
    while active:
        actions, _ = model.predict(stack_observations([obs[i] for i in active]), deterministic=True)
        running = []
        for i, action in zip(active, actions, strict=True):
            before = obs[i]
            obs[i], reward, terminated, truncated, info = envs[i].step(action)
            cost = cost_fn(info)
            if np.any(cost > 0):  # where it violated, for rules that step per state (Evaluation.state_costs)
                state_costs.append((np.ravel(before).copy(), disc * cost / n))
            ret[i], viol[i], dviol[i] = ret[i] + float(reward), viol[i] + cost, dviol[i] + disc * cost
            if keep_rollout and i == 0:
                rollout.append(rollout_row(t, info))
            if not (terminated or truncated):
                running.append(i)
        active, disc, t = running, disc * gamma, t + 1
    ev = Evaluation.of(ret.mean(), viol.mean(axis=0), dviol.mean(axis=0))
    return replace(ev, state_costs=tuple(state_costs)), rollout


def stack_observations(observations: list[Any]) -> Any:
    """One batch for `predict` from single observations: an array, or a dict of arrays for Dict spaces."""
    if isinstance(observations[0], dict):
        return {key: np.stack([o[key] for o in observations]) for key in observations[0]}
    return np.stack(observations)


def rollout_row(t: int, info: dict[str, Any]) -> dict[str, float]:
    """One step of the final policy's first evaluation episode, for the report's state-trajectory figures."""
    row = {"t": t, "constraint": float(np.max(info.get("constraint", 0.0))), "cost": cost_of(info)}
    if "x_velocity" in info:
        row["x_velocity"] = float(info["x_velocity"])
    return row
