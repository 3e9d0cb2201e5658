"""A replay buffer that keeps r and Relu(g) apart and forms the surrogate reward when a batch is sampled."""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from icrl_bench.baselines.accounting import Shaping
from icrl_bench.baselines.multipliers import Lam, surrogate
from icrl_bench.envs.costs import costs_of


class SurrogateReplayBuffer(ReplayBuffer):
    """ReplayBuffer whose sampled reward is r + lam*Relu(g) - rho/2*Relu(g)^2 with the *current* lam and rho.

    `rewards` holds the task reward r, `costs` holds Relu(g) (read from `info["cost"]` at `add`; one per constraint, on a
    last axis, where there are several). `actions` holds the
    action the env executed: where a safety layer replaced the learner's proposal, `info["executed_action"]` (put there
    by `ProjectionWrapper`, in the env's action space) is stored, scaled to the learner's [-1, 1] box for a Box space,
    so the critic learns the value of what was done (Dalal et al. 2018 store the projected action the same way).
    """

    costs: np.ndarray
    shaping: Shaping | None = None
    """A rule's own surrogate (`ShapingRule.shaping`) in place of eq. 8 with lam and rho; not pickled (the solver sets
    it before every iteration)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.costs = np.zeros((self.buffer_size, self.n_envs), dtype=np.float32)  # (..., m) for m > 1 constraints
        self.lam: Lam = 0.0
        self.rho = 0.0

    _ARRAYS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts", "costs")

    def __getstate__(self) -> dict[str, Any]:
        """Pickle only the filled part of the arrays (a checkpoint of a 1e6 buffer after 1e4 steps stays small)."""
        state = self.__dict__.copy()
        state.pop("shaping", None)
        if not self.full:
            for name in self._ARRAYS:
                if name in state:
                    state[name] = state[name][: self.pos].copy()
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Re-pad the arrays that `__getstate__` cut to the buffer's full size."""
        for name in self._ARRAYS:
            array = state.get(name)
            if array is not None and len(array) < state["buffer_size"]:
                full = np.zeros((state["buffer_size"], *array.shape[1:]), dtype=array.dtype)
                full[: len(array)] = array
                state[name] = full
        self.__dict__.update(state)

    def set_multipliers(self, lam: Lam, rho: float, shaping: Shaping | None = None) -> None:
        """Use these lam (one per constraint where there are several) and rho, or the rule's own `shaping` where it
        has one, for every batch sampled from now on; the first vector lam makes the buffer keep one cost per
        constraint."""
        self.lam, self.rho = (lam if isinstance(lam, tuple) else float(lam)), float(rho)
        self.shaping = shaping
        if isinstance(lam, tuple) and self.costs.ndim == 2:
            self.costs = np.zeros((*self.costs.shape, len(lam)), dtype=np.float32)

    def add(self, obs: np.ndarray, next_obs: np.ndarray, action: np.ndarray, reward: np.ndarray,
            done: np.ndarray, infos: list[dict[str, Any]]) -> None:
        self.costs[self.pos] = np.array([costs_of(info) for info in infos], dtype=np.float32)
        if "executed_action" in infos[0]:
            action = np.array([self._learner_action(info["executed_action"]) for info in infos])
        super().add(obs, next_obs, action, reward, done, infos)

    def _learner_action(self, executed: Any) -> np.ndarray:
        """An executed env action as the learner stores it: scaled from the Box's bounds to [-1, 1], else as it is."""
        a = np.asarray(executed)
        if isinstance(self.action_space, spaces.Box):
            low, high = self.action_space.low, self.action_space.high
            return np.clip(2.0 * (a.reshape(low.shape) - low) / (high - low) - 1.0, -1.0, 1.0)
        return a

    def surrogate(self, batch_inds: np.ndarray, env_indices: np.ndarray) -> np.ndarray:
        """The surrogate reward of the stored transitions at (batch_inds, env_indices), shape (n, 1)."""
        r = self.rewards[batch_inds, env_indices]
        c = self.costs[batch_inds, env_indices]
        if self.shaping is None:
            return surrogate(r, c, self.lam, self.rho).astype(np.float32).reshape(-1, 1)
        obs = self.observations[batch_inds, env_indices].reshape(len(batch_inds), -1)
        return np.asarray(self.shaping(r, c, obs), dtype=np.float32).reshape(-1, 1)

    def _get_samples(self, batch_inds: np.ndarray, env: VecNormalize | None = None) -> ReplayBufferSamples:
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))
        if self.optimize_memory_usage:
            next_obs = self.observations[(batch_inds + 1) % self.buffer_size, env_indices, :]
        else:
            next_obs = self.next_observations[batch_inds, env_indices, :]
        data = (
            self._normalize_obs(self.observations[batch_inds, env_indices, :], env),
            self.actions[batch_inds, env_indices, :],
            self._normalize_obs(next_obs, env),
            (self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])).reshape(-1, 1),
            self._normalize_reward(self.surrogate(batch_inds, env_indices), env),
        )
        return ReplayBufferSamples(*tuple(map(self.to_torch, data)))
