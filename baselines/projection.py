"""The continuous safety layer of Dalal et al. (2018): a next-step constraint model linear in the action, and its projection.

Model: h(s') ~ c(s) + W(s) a (m constraints, W of shape (m, dim a)); h <= 0 is safe.
Discrete actions are one-hot, and the layer becomes a shield (the predicted-safest action replaces an unsafe one).
Projection onto {a : c + W a <= -margin}, clipped to the action box, in one of two ways:
- "closed-form" (Dalal et al.'s): a* = a - sum_i mu_i w_i(s), mu_i = max(0, (w_i^T a + c_i + margin) / (w_i^T w_i)).
  It is the exact projection when at most one constraint is violated (or the violated ones have orthogonal w_i), as
  Dalal et al. assume; with several violated, non-orthogonal constraints it moves too far.
- "exact": the Euclidean projection itself, the small QP min ||a* - a||^2 s.t. c + W a* <= -margin, solved exactly by
  enumerating the active sets (m is a handful of constraints), or as a clip to an interval for a one-dimensional action.

The filters with a horizon (`barrier_rows`) give the same kind of rows, for the next state instead of h: with a linear
next-state model x' = f + B a and barriers h_j(x) = min_n (g_jn - G_jn x) whose superlevel set {h_j >= 0 for all j} is
control invariant, the condition h_j(x') >= (1 - gamma) h_j(x) is linear in a, one row per piece n.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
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
    empty (the constraints contradict each other) it falls back to the closed form (`project`); for one action
    dimension it is a clip (`_clip_to_rows`, with its own answer where the set is empty)."""
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    rhs = -(np.asarray(c, dtype=np.float64) + margin)
    if np.all(w @ a <= rhs + 1e-12):
        return a
    if a.size == 1:  # the feasible set is an interval: the projection is a clip (2^m active sets for the same answer)
        return _clip_to_rows(a, w, rhs)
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


def _clip_to_rows(a: np.ndarray, w: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """`project_exact` for one action dimension: a clipped to the interval {a : w_i a <= rhs_i} of the rows the action
    moves (a row with w_i = 0 is the same whatever the action). Where the interval is empty (an inexact model, or a
    state outside the set) the action of least worst excess, argmin_a max_i (w_i a - rhs_i): the maximum of lines is
    convex, with its minimum where a rising row crosses a falling one."""
    col = w[:, 0]
    up, down = col > 1e-12, col < -1e-12
    hi = float(np.min(rhs[up] / col[up])) if up.any() else np.inf
    lo = float(np.max(rhs[down] / col[down])) if down.any() else -np.inf
    if lo <= hi:
        return np.clip(a, lo, hi)
    crossings = ((rhs[up][:, None] - rhs[down][None, :]) / (col[up][:, None] - col[down][None, :])).ravel()
    worst = np.max(np.outer(crossings, col) - rhs, axis=1)
    return crossings[np.argmin(worst)].reshape(1)


PROJECTIONS = {"closed-form": project, "exact": project_exact}
"""The `safety-layer` parameter `projection` -> the projection the continuous layer uses (`auto` is resolved by its filter:
`SafetySettings.projection_name`; the names are `safety_layer.PROJECTIONS`, a test checks they agree)."""

Barrier = tuple[np.ndarray, np.ndarray]
"""(G, g) of one barrier h(x) = min_n (g_n - G_n x) over the filter's state x (>= 0 inside the set)."""


def barrier_level(x: np.ndarray, barrier: Barrier) -> float:
    """h(x) of one barrier."""
    g_mat, g = barrier
    return float(np.min(g - g_mat @ x))


def barrier_rows(x: np.ndarray, f: np.ndarray, b: np.ndarray, barriers: list[Barrier], decay: float,
                 space: gym.spaces.Box) -> tuple[np.ndarray, np.ndarray]:
    """(c, W) of the actions a (in the box `space`) with h_j(f + B a) >= (1 - decay) h_j(x) for every barrier j.

    decay = 1 asks x' to lie in the set itself (the invariant filter); decay < 1 is the discrete-time CBF condition, which
    also lets a state outside the set (h_j < 0) come back at that rate. The box rows keep the projection inside the
    actions the env executes, so that what the filter admits is what the env does."""
    cs, ws = [], []
    for g_mat, g in barriers:
        cs.append(g_mat @ f - g + (1.0 - decay) * barrier_level(x, (g_mat, g)))
        ws.append(g_mat @ b)
    eye = np.eye(b.shape[1])
    cs += [-np.asarray(space.high, dtype=np.float64).reshape(-1), np.asarray(space.low, dtype=np.float64).reshape(-1)]
    ws += [eye, -eye]
    return np.concatenate(cs), np.vstack(ws)


def round_inside(a: np.ndarray, c: np.ndarray, w: np.ndarray, margin: float, space: gym.spaces.Box) -> np.ndarray:
    """`a` in the action space's dtype, moved by ulps towards the rows c + W a <= -margin where rounding it (a float32
    action space) put it outside: a projection onto the boundary, rounded to the nearest float32, lands up to half an ulp
    beyond it, and the env (in float64) would report a violation of 1e-8."""
    out = np.clip(a, space.low, space.high).astype(space.dtype)
    for _ in range(8):
        excess = c + w @ out.astype(np.float64) + margin
        if np.all(excess <= 0.0):
            break
        direction = -w[excess > 0.0].sum(axis=0)
        toward = (out + np.sign(direction)).astype(out.dtype)  # nextafter in the space's dtype: one of its ulps
        out = np.clip(np.where(direction != 0, np.nextafter(out, toward), out), space.low, space.high).astype(space.dtype)
    return out


class LinearDynamics:
    """x' ~ f(x) + B a with f = F x + e, fitted by least squares on random-action transitions: the learned model of the
    filters with a horizon (exact for the linear system and car-following, whose dynamics are linear)."""

    def __init__(self, theta: np.ndarray, obs_dim: int) -> None:
        self.theta, self.obs_dim = np.asarray(theta, dtype=np.float64), obs_dim

    @classmethod
    def fit(cls, obs: np.ndarray, act: np.ndarray, nxt: np.ndarray) -> tuple[LinearDynamics, float]:
        """The least-squares model of `nxt` on [obs, act, 1], and its R^2 on that data (over all coordinates)."""
        x = np.hstack([obs, act, np.ones((len(obs), 1))]).astype(np.float64)
        y = nxt.astype(np.float64)
        theta = np.linalg.lstsq(x, y, rcond=None)[0]
        residual = float(np.sum((x @ theta - y) ** 2))
        total = float(np.sum((y - y.mean(axis=0)) ** 2))
        return cls(theta, obs.shape[1]), 1.0 - residual / total if total > 0 else float("nan")

    def __call__(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f, B) at state x: x' = f + B a."""
        k = self.obs_dim
        return self.theta[:k].T @ x + self.theta[-1], self.theta[k:-1].T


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

    def __init__(self, env: gym.Env, margin: float = 0.0, projection: str = "closed-form", inside: bool = False) -> None:
        super().__init__(env)
        self.model: ModelFn | None = None
        self.margin, self.project = margin, PROJECTIONS[projection]
        self.inside = inside
        """Round a changed action towards the rows (`round_inside`): the filters with a horizon promise no violation."""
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
        changed = np.abs(safe - np.asarray(action, dtype=np.float64).reshape(-1)).max() > 1e-8
        self.projected_steps += int(changed)
        space = self.action_space
        if changed and self.inside:
            return round_inside(safe, c, w, self.margin, space).reshape(space.shape)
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


def random_steps(env: gym.Env, steps: int, seed: int) -> Iterator[tuple[Any, Any, Any, dict[str, Any]]]:
    """`steps` uniformly random actions in `env` (episodes reset as they end): (s, a, s', info) of each step."""
    rng = np.random.default_rng(seed)
    space = env.action_space
    obs, _ = env.reset(seed=seed)
    for _ in range(steps):
        if isinstance(space, gym.spaces.Discrete):
            a: Any = int(rng.integers(space.n))
        else:
            a = rng.uniform(space.low, space.high).astype(space.dtype)
        nxt, _, terminated, truncated, info = env.step(a)
        yield obs, a, nxt, info
        obs = env.reset()[0] if terminated or truncated else nxt


def collect_random(env: gym.Env, steps: int, signal: str, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`random_steps` as arrays of s, a and h(s').

    h is `info[signal]`, or minus `info[name]` for `signal = "-name"` (e.g. a margin that is > 0 when safe).
    """
    sign, key = (-1.0, signal[1:]) if signal.startswith("-") else (1.0, signal)
    space = env.action_space
    xs, acts, hs = [], [], []
    for obs, a, _, info in random_steps(env, steps, seed):
        xs.append(np.asarray(obs, dtype=np.float32).reshape(-1))
        acts.append(_flat_action(space, a))
        hs.append(sign * np.atleast_1d(np.asarray(info[key], dtype=np.float32)))
    return np.stack(xs), np.stack(acts), np.stack(hs)


def collect_transitions(env: gym.Env, steps: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """`random_steps` as arrays of s, a and s' (float64), for a learned next-state model."""
    rows = [(np.asarray(o, dtype=np.float64).reshape(-1), np.asarray(a, dtype=np.float64).reshape(-1),
             np.asarray(n, dtype=np.float64).reshape(-1)) for o, a, n, _ in random_steps(env, steps, seed)]
    obs, act, nxt = zip(*rows, strict=True)
    return np.stack(obs), np.stack(act), np.stack(nxt)


def save_model(model: LinearConstraintModel | None, path: Path) -> None:
    """Write the fitted model's weights (nothing when there is none)."""
    if model is not None:
        torch.save(model.state_dict(), path)
