"""The continuous safety layer of Dalal et al. (2018): a next-step constraint model linear in the action, and its projection.

Model: h(s') ~ c(s) + W(s) a (m constraints, W of shape (m, dim a)); h <= 0 is safe.
Discrete actions are one-hot, and the layer becomes a shield (the predicted-safest action replaces an unsafe one).
Projection onto {a : c + W a <= -margin}, clipped to the action box, in one of two ways:
- "closed-form" (Dalal et al.'s): a* = a - sum_i mu_i w_i(s), mu_i = max(0, (w_i^T a + c_i + margin) / (w_i^T w_i)).
  It is the exact projection when at most one constraint is violated (or the violated ones have orthogonal w_i), as
  Dalal et al. assume; with several violated, non-orthogonal constraints it moves too far.
- "exact": the Euclidean projection itself, the small QP min ||a* - a||^2 s.t. c + W a* <= -margin, solved exactly by
  enumerating the active sets (m is a handful of constraints).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

ModelFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def project(action: np.ndarray, c: np.ndarray, w: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Dalal's closed-form projection of `action` onto {a : c + W a <= -margin}; c (m,), w (m, dim a)."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    norms = np.einsum("ij,ij->i", w, w)
    active = norms > 1e-12
    mu = np.zeros_like(norms)
    mu[active] = np.maximum(0.0, (w[active] @ a + c[active] + margin) / norms[active])
    return a - mu @ w


def project_exact(action: np.ndarray, c: np.ndarray, w: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """The Euclidean projection of `action` onto {a : c + W a <= -margin}: among the active sets S whose equality
    projection a - W_S^T mu_S is feasible with mu_S >= 0 (the KKT conditions), the nearest point. Where the set is
    empty (the constraints contradict each other) it falls back to the closed form (`project`)."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    rhs = -(np.asarray(c, dtype=np.float64) + margin)
    if np.all(w @ a <= rhs + 1e-12):
        return a
    m, best, best_distance = len(rhs), None, np.inf
    for mask in range(1, 2**m):
        active = [i for i in range(m) if mask >> i & 1]
        ws = w[active]
        gram = ws @ ws.T
        if np.linalg.matrix_rank(gram) < len(active):
            continue
        mu = np.linalg.solve(gram, ws @ a - rhs[active])
        candidate = a - mu @ ws
        if np.all(mu >= -1e-12) and np.all(w @ candidate <= rhs + 1e-9):
            distance = float(np.sum((candidate - a) ** 2))
            if distance < best_distance:
                best, best_distance = candidate, distance
    return best if best is not None else project(a, c, w, margin)


PROJECTIONS = {"closed-form": project, "exact": project_exact}
"""`learner_kwargs.safety_projection` -> the projection the continuous safety layer uses (default closed-form)."""


class LinearConstraintModel(nn.Module):
    """c(s) and W(s) from one small MLP, fitted by least squares on (s, a, h(s')) from random actions."""

    def __init__(self, obs_dim: int, act_dim: int, n_constraints: int, hidden: int = 64) -> None:
        super().__init__()
        self.act_dim, self.m = act_dim, n_constraints
        self.net = nn.Sequential(nn.Linear(obs_dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, n_constraints * (1 + act_dim)))

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(obs).reshape(-1, self.m, 1 + self.act_dim)
        return out[..., 0], out[..., 1:]

    def predict(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        c, w = self(obs)
        return c + torch.einsum("nmk,nk->nm", w, act)

    def fit(self, obs: np.ndarray, act: np.ndarray, h: np.ndarray, epochs: int = 50, batch: int = 256,
            lr: float = 1e-3, seed: int = 0) -> float:
        """Minimise the squared error of the predicted next-step constraint; returns the final mean error."""
        gen = torch.Generator().manual_seed(seed)
        x, a, y = (torch.as_tensor(v, dtype=torch.float32) for v in (obs, act, h))
        opt = torch.optim.Adam(self.parameters(), lr=lr)
        loss = torch.zeros(())
        for _ in range(epochs):
            for idx in torch.randperm(len(x), generator=gen).split(batch):
                loss = torch.mean((self.predict(x[idx], a[idx]) - y[idx]) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
        with torch.no_grad():
            return float(torch.mean((self.predict(x, a) - y) ** 2))

    def as_fn(self) -> ModelFn:
        """The fitted model as a numpy function obs -> (c (m,), W (m, dim a)), its weights copied out of torch (float32).

        Plain numpy: the layer runs once per step of every training and evaluation episode, where a torch call per
        single observation cost about 0.2 ms and numpy's three small products cost a few microseconds."""
        (w1, b1), (w2, b2), (w3, b3) = ((layer.weight.detach().numpy().copy(), layer.bias.detach().numpy().copy())
                                        for layer in self.net if isinstance(layer, nn.Linear))
        shape = (self.m, 1 + self.act_dim)

        def fn(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            x = np.asarray(obs, dtype=np.float32).reshape(-1)
            h = np.maximum(w1 @ x + b1, 0.0)
            out = (w3 @ np.maximum(w2 @ h + b2, 0.0) + b3).reshape(shape).astype(np.float64)
            return out[:, 0], out[:, 1:]

        return fn


class ProjectionWrapper(gym.ActionWrapper):
    """Projects every proposed action with `model(obs)` before the env sees it (the learner is unchanged).

    Each step's info carries the action the env executed as `info["executed_action"]` (in the env's action space),
    so that a replay buffer can store it instead of the proposal (`SurrogateReplayBuffer.add`, as Dalal et al. do);
    `projected_steps` counts the steps whose action the layer changed.
    """

    def __init__(self, env: gym.Env, margin: float = 0.0, projection: str = "closed-form") -> None:
        super().__init__(env)
        self.model: ModelFn | None = None
        self.margin, self.project = margin, PROJECTIONS[projection]
        self._obs: np.ndarray | None = None
        self.projected_steps = 0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        executed = self.action(action)
        obs, reward, terminated, truncated, info = self.env.step(executed)
        self._obs = obs
        info["executed_action"] = executed
        return obs, reward, terminated, truncated, info

    def action(self, action: Any) -> Any:
        if self.model is None or self._obs is None:
            return action
        c, w = self.model(self._obs)
        if isinstance(self.action_space, gym.spaces.Discrete):
            return self._shield(int(action), c, w)
        safe = self.project(action, c, w, self.margin)
        if np.abs(safe - np.asarray(action, dtype=np.float64).reshape(-1)).max() > 1e-8:
            self.projected_steps += 1
        space = self.action_space
        return np.clip(safe, space.low, space.high).astype(space.dtype).reshape(space.shape)

    def _shield(self, action: int, c: np.ndarray, w: np.ndarray) -> int:
        """Discrete actions (one-hot a, so W's columns are per-action predictions): keep a predicted-safe action, else
        take the action with the smallest predicted worst constraint."""
        worst = (c[:, None] + w).max(axis=0)
        if worst[action] <= -self.margin:
            return action
        self.projected_steps += 1
        return int(np.argmin(worst))


def _flat_action(space: gym.Space, a: Any) -> np.ndarray:
    """The action as the model's input vector: one-hot for Discrete, flattened for Box."""
    if isinstance(space, gym.spaces.Discrete):
        return np.eye(space.n, dtype=np.float32)[int(a)]
    return np.asarray(a, dtype=np.float32).reshape(-1)


def collect_random(env: gym.Env, steps: int, signal: str, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`steps` uniformly random actions in `env` (episodes reset as they end): arrays of s, a and h(s').

    h is `info[signal]`, or minus `info[name]` for `signal = "-name"` (e.g. a margin that is > 0 when safe).
    """
    sign, key = (-1.0, signal[1:]) if signal.startswith("-") else (1.0, signal)
    rng = np.random.default_rng(seed)
    space = env.action_space
    obs, _ = env.reset(seed=seed)
    xs, acts, hs = [], [], []
    for _ in range(steps):
        if isinstance(space, gym.spaces.Discrete):
            a: Any = int(rng.integers(space.n))
        else:
            a = rng.uniform(space.low, space.high).astype(space.dtype)
        nxt, _, terminated, truncated, info = env.step(a)
        xs.append(np.asarray(obs, dtype=np.float32).reshape(-1))
        acts.append(_flat_action(space, a))
        hs.append(sign * np.atleast_1d(np.asarray(info[key], dtype=np.float32)))
        obs = env.reset()[0] if terminated or truncated else nxt
    return np.stack(xs), np.stack(acts), np.stack(hs)


def save_model(model: LinearConstraintModel | None, path: Path) -> None:
    """Write the fitted model's weights (nothing when there is none)."""
    if model is not None:
        torch.save(model.state_dict(), path)
