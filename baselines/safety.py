"""The safety layer as one object (Dalal et al. 2018): a next-step constraint model, the projection wrappers it
drives, its fit on random-action data and its checkpoint. The projection's maths is `baselines/projection.py`."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from icrl_bench.baselines.learners import SuiteOptions
from icrl_bench.baselines.projection import LinearConstraintModel, ModelFn, ProjectionWrapper, collect_random, save_model
from icrl_bench.suite.env_check import first_step_info
from icrl_bench.suite.errors import did_you_mean
from icrl_bench.suite.spec import RunSpec

WEIGHTS = "constraint_model.pt"


class SafetyLayer:
    """Projects every action of the envs it is attached to with one constraint model: the env's own exact model
    (`safety_model = "exact"`, each attached env its own) or one fitted on random-action data (`"learned"`).

    Until `fit` (or `load`) the attached envs pass actions through unchanged."""

    def __init__(self, opts: SuiteOptions, env_id: str) -> None:
        self.opts, self.env_id = opts, env_id
        self.wrappers: list[ProjectionWrapper] = []
        self.model: LinearConstraintModel | None = None
        self.fitted = False
        self._fn: ModelFn | None = None
        self.diagnostics: dict[str, float] = {}
        """How the learned model fits its own data (empty for the exact model): R^2 of h(s'), the share of steps that
        violate, and the share of those it predicts unsafe for the action taken."""

    def attach(self, env: gym.Env) -> ProjectionWrapper:
        """`env` behind a projection this layer drives (armed at once when the layer is already fitted)."""
        wrapper = ProjectionWrapper(env, self.opts.safety_margin, self.opts.safety_projection)
        self.wrappers.append(wrapper)
        if self.fitted:
            self._arm(wrapper)
        return wrapper

    def fit(self, env: gym.Env, seed: int) -> None:
        """Take the exact model from the env, or fit one on `safety_pretrain_steps` random actions in `env` (pass the
        training env: those steps are training steps, and are counted as such by its accounting)."""
        if self.opts.safety_model == "learned":  # learner_setup admits "exact" and "learned" only
            obs, act, h = collect_random(env, self.opts.safety_pretrain_steps, self.opts.safety_signal,
                                         seed=seed * 100_003 + 99_991)
            self.model = LinearConstraintModel(obs.shape[1], act.shape[1], h.shape[1])
            torch.manual_seed(seed)
            mse = self.model.fit(obs, act, h, epochs=self.opts.safety_epochs, seed=seed)
            self.diagnostics = _fit_diagnostics(self.model, obs, act, h, mse)
        self._fitted()

    def save(self, path: Path) -> None:
        """Write the fitted model's weights into the checkpoint folder `path` (nothing for the exact model)."""
        save_model(self.model, path / WEIGHTS)

    def load(self, path: Path, env: gym.Env) -> None:
        """Restore what `save` wrote (`env`: any env of the run, for the model's input sizes)."""
        if self.opts.safety_model == "learned":
            obs_dim = int(np.prod(env.observation_space.shape))
            space = env.action_space
            act_dim = int(space.n) if isinstance(space, gym.spaces.Discrete) else int(np.prod(space.shape))
            state = torch.load(path / WEIGHTS)
            self.model = LinearConstraintModel(obs_dim, act_dim, state["net.4.weight"].shape[0] // (1 + act_dim))
            self.model.load_state_dict(state)
        self._fitted()

    def _fitted(self) -> None:
        self.fitted = True
        self._fn = self.model.as_fn() if self.model is not None else None
        for wrapper in self.wrappers:
            self._arm(wrapper)

    def _arm(self, wrapper: ProjectionWrapper) -> None:
        wrapper.model = exact_model(wrapper.unwrapped, self.env_id) if self.opts.safety_model == "exact" else self._fn

    @staticmethod
    def check(opts: SuiteOptions, spec: RunSpec, env: gym.Env) -> None:
        """Before training: the exact model exists on the env, the learned model's `safety_signal` is in its info."""
        if opts.safety_model == "exact":
            exact_model(env.unwrapped, spec.env_id)
            return
        info = first_step_info(spec)
        key = opts.safety_signal.removeprefix("-")
        if key not in info:
            numeric = sorted(k for k, v in info.items() if np.asarray(v).dtype.kind in "fiub")
            raise ValueError(f"learner_kwargs `safety_signal` = {opts.safety_signal!r}: {spec.env_id}'s step() info has "
                             f"no `{key}`.{did_you_mean(key, numeric)} Its numeric entries: {', '.join(numeric)} "
                             f"(a leading '-' negates one, e.g. a margin that is > 0 when safe)")


def _fit_diagnostics(model: LinearConstraintModel, obs: np.ndarray, act: np.ndarray, h: np.ndarray,
                     mse: float) -> dict[str, float]:
    """The fitted model on its own random-action data: a model that predicts no violation cannot shield (the layer
    would be the unconstrained learner), so the report shows these beside the layer's projected steps."""
    with torch.no_grad():
        predicted = model.predict(torch.as_tensor(obs), torch.as_tensor(act)).numpy()
    unsafe = h > 0
    variance = float(np.var(h))
    return {"safety model R^2 on its data": 1.0 - mse / variance if variance > 0 else float("nan"),
            "share of its data's steps that violate": float(unsafe.mean()),
            "share of those it predicts unsafe": float((predicted[unsafe] > 0).mean()) if unsafe.any() else float("nan")}


def exact_model(base: gym.Env, env_id: str) -> Any:
    """The env's own next-step constraint model at its current (exact, float64) state, for `safety_model = "exact"`."""
    if not hasattr(base, "next_constraint_model"):
        raise TypeError(f"safety_model = 'exact' needs an env with `next_constraint_model(state)`; {env_id} has none")

    def fn(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, w = base.next_constraint_model()
        return np.asarray(c, dtype=np.float64).reshape(-1), np.asarray(w, dtype=np.float64).reshape(np.size(c), -1)

    return fn
