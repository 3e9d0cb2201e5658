"""The safety layer as one object (Dalal et al. 2018, and filters with a horizon): the model it filters with, the
projection wrappers it drives, its fit on random-action data and its checkpoint. The maths is `baselines/projection.py`.

Filters (`SafetySettings.filter`):
- "one-step": Dalal et al.'s layer, rows h(s') = c + W a <= 0 from the env's exact next-step constraint model or one
  fitted on random actions. Myopic where a constraint has relative degree 2 (the linear system's z_2, car-following's
  headway): the action cannot reach h(s') and the layer lets the state drift to where no action helps.
- "invariant": rows that keep the next state inside a control-invariant subset of the constraint set, which the env
  declares (`invariant_set(x)`, barriers over `state_vector()`); from a start inside it no step ever violates. The
  next state comes from the env's exact linear model (`next_state_model()`) or one fitted by least squares.
- "cbf": the same barriers as a discrete-time control barrier function, h_j(s') >= (1 - cbf_gamma) h_j(s).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from icrl_bench.baselines.projection import (
    LinearConstraintModel,
    LinearDynamics,
    ModelFn,
    ProjectionWrapper,
    barrier_rows,
    collect_random,
    collect_transitions,
    save_model,
)
from icrl_bench.baselines.safety_layer import SafetySettings
from icrl_bench.suite.env_check import first_step_info
from icrl_bench.suite.errors import did_you_mean
from icrl_bench.suite.spec import RunSpec

WEIGHTS = "constraint_model.pt"
HELD_OUT = 1000
"""At most this many fresh random steps score a learned one-step model (in an env of its own, not training steps)."""
DYNAMICS = "dynamics_model.npy"


class SafetyLayer:
    """Projects every action of the envs it is attached to with one filter (`settings.filter`) and one model: the env's
    own exact model (`settings.model = "exact"`, each attached env its own) or one fitted on random-action data
    (`"learned"`: the next-step constraint model for the one-step filter, the next-state model for the others).

    Until `fit` (or `load`) the attached envs pass actions through unchanged."""

    def __init__(self, settings: SafetySettings, env_id: str) -> None:
        self.settings, self.env_id = settings, env_id
        self.wrappers: list[ProjectionWrapper] = []
        self.model: LinearConstraintModel | None = None
        self.dynamics: LinearDynamics | None = None
        self.fitted = False
        self._fn: ModelFn | None = None
        self.diagnostics: dict[str, float] = {}
        """How the learned model fits (empty for the exact model): for the one-step model R^2 of h(s') on its data, the
        share of steps that violate, and the share of those it predicts unsafe for the action taken; for the next-state
        model its R^2."""

    @property
    def horizon(self) -> bool:
        """Whether the filter looks past the next step's h (the invariant and CBF filters)."""
        return self.settings.filter != "one-step"

    def attach(self, env: gym.Env) -> ProjectionWrapper:
        """`env` behind a projection this layer drives (armed at once when the layer is already fitted)."""
        wrapper = ProjectionWrapper(env, self.settings.margin, self.settings.projection_name, inside=self.horizon)
        self.wrappers.append(wrapper)
        if self.fitted:
            self._arm(wrapper)
        return wrapper

    def fit(self, env: gym.Env, seed: int) -> None:
        """Take the exact model from the env, or fit one on `pretrain_steps` random actions in `env` (pass the training
        env: those steps are training steps, and are counted as such by its accounting)."""
        s = self.settings
        data_seed = seed * 100_003 + 99_991
        if s.model == "learned" and self.horizon:
            self.dynamics, r2 = LinearDynamics.fit(*collect_transitions(env, s.pretrain_steps, seed=data_seed))
            self.diagnostics = {"next-state model R^2 on its data": r2}
        elif s.model == "learned":
            obs, act, h = collect_random(env, s.pretrain_steps, s.signal, seed=data_seed)
            self.model = LinearConstraintModel(obs.shape[1], act.shape[1], h.shape[1])
            torch.manual_seed(seed)
            mse = self.model.fit(obs, act, h, epochs=s.epochs, seed=seed)
            self.diagnostics = _fit_diagnostics(self.model, obs, act, h, mse)
            self.diagnostics |= _held_out_diagnostics(self.model, env, min(s.pretrain_steps, HELD_OUT), s.signal,
                                                      seed=data_seed + 1)
        self._fitted()

    def save(self, path: Path) -> None:
        """Write the fitted model into the checkpoint folder `path` (nothing for the exact model)."""
        save_model(self.model, path / WEIGHTS)
        if self.dynamics is not None:
            np.save(path / DYNAMICS, self.dynamics.theta)

    def load(self, path: Path, env: gym.Env) -> None:
        """Restore what `save` wrote (`env`: any env of the run, for the model's input sizes)."""
        obs_dim = int(np.prod(env.observation_space.shape))
        if self.settings.model == "learned" and self.horizon:
            self.dynamics = LinearDynamics(np.load(path / DYNAMICS), obs_dim)
        elif self.settings.model == "learned":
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
        base = wrapper.unwrapped
        if self.horizon:
            wrapper.model = horizon_model(base, self.env_id, self.settings.decay, wrapper.action_space, self.dynamics)
        else:
            wrapper.model = exact_model(base, self.env_id) if self.settings.model == "exact" else self._fn

    @staticmethod
    def check(settings: SafetySettings, spec: RunSpec, env: gym.Env) -> None:
        """Before training: the env has what the filter needs (the exact one-step model, the invariant set and, for the
        exact model, the next-state model, a Box action space), the learned one-step model's `signal` is in its info."""
        if settings.filter != "one-step":
            if not isinstance(env.action_space, gym.spaces.Box):
                raise TypeError(f"safety-layer filter = {settings.filter!r} projects continuous actions; {spec.env_id}'s "
                                f"action space is {env.action_space}")
            needs = ["invariant_set"] + (["next_state_model", "state_vector"] if settings.model == "exact" else [])
            if missing := [name for name in needs if not hasattr(env.unwrapped, name)]:
                raise TypeError(f"safety-layer filter = {settings.filter!r} (model = {settings.model!r}) needs an env "
                                f"declaring {', '.join(f'`{n}()`' for n in needs)}; {spec.env_id} has no "
                                f"{', '.join(f'`{n}`' for n in missing)} (use filter = 'one-step')")
            return
        if settings.model == "exact":
            exact_model(env.unwrapped, spec.env_id)
            return
        info = first_step_info(spec)
        key = settings.signal.removeprefix("-")
        if key not in info:
            numeric = sorted(k for k, v in info.items() if np.asarray(v).dtype.kind in "fiub")
            raise ValueError(f"safety-layer `signal` = {settings.signal!r}: {spec.env_id}'s step() info has "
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


def _held_out_diagnostics(model: LinearConstraintModel, env: gym.Env, steps: int, signal: str,
                          seed: int) -> dict[str, float]:
    """Precision and recall of the model's "unsafe" (predicted h(s') > 0 for the action taken) on fresh random steps of
    a new env like `env` (its own instance: these steps neither train the model nor count as training): a shield is
    useful when it flags the steps that violate (recall) without flagging the rest (precision)."""
    spec = env.unwrapped.spec
    if spec is None:
        raise TypeError("the held-out diagnostics need an env made by gymnasium.make (one with a spec)")
    fresh = gym.make(spec)
    try:
        obs, act, h = collect_random(fresh, steps, signal, seed=seed)
    finally:
        fresh.close()
    with torch.no_grad():
        flagged = (model.predict(torch.as_tensor(obs), torch.as_tensor(act)).numpy() > 0).ravel()
    unsafe = (h > 0).ravel()
    hits = float(np.sum(flagged & unsafe))
    return {"held-out precision of predicted unsafe": hits / float(flagged.sum()) if flagged.any() else float("nan"),
            "held-out recall of violating steps": hits / float(unsafe.sum()) if unsafe.any() else float("nan")}


def exact_model(base: gym.Env, env_id: str) -> Any:
    """The env's own next-step constraint model at its current (exact, float64) state, for the exact one-step filter."""
    if not hasattr(base, "next_constraint_model"):
        raise TypeError(f"safety-layer model = 'exact' needs an env with `next_constraint_model(state)`; {env_id} has none")

    def fn(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, w = base.next_constraint_model()
        return np.asarray(c, dtype=np.float64).reshape(-1), np.asarray(w, dtype=np.float64).reshape(np.size(c), -1)

    return fn


def horizon_model(base: gym.Env, env_id: str, decay: float, space: gym.spaces.Box,
                  dynamics: LinearDynamics | None = None) -> ModelFn:
    """The rows of the invariant (decay = 1) or CBF filter: the env's declared barriers at the next state, which comes
    from the env's exact model at its exact state, or from the learned `dynamics` at the observation."""
    if not hasattr(base, "invariant_set"):
        raise TypeError(f"the invariant and CBF filters need an env declaring `invariant_set(x)`; {env_id} has none")

    def fn(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if dynamics is None:
            x = base.state_vector()
            f, b = base.next_state_model()
        else:
            x = np.asarray(obs, dtype=np.float64).reshape(-1)
            f, b = dynamics(x)
        return barrier_rows(x, f, b, base.invariant_set(x), decay, space)

    return fn
