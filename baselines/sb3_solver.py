"""Any stable-baselines3 (or sb3-contrib) learner as the warm-started inner solver of Algorithm 1.

Off-policy learners sample the surrogate from a `SurrogateReplayBuffer` (r and Relu(g) stored apart);
the others see the current surrogate as their reward. Every training step's Relu(g) is accounted.

With a safety layer the learner trains through it (Dalal et al. keep the projection in the loop: safe exploration):
learner -> ProjectionWrapper -> AccountingWrapper -> env, so the accounting counts what the executed action caused.
Off-policy learners store the executed (projected) action in their replay buffer. On-policy learners (PPO, A2C, ...)
store the action they sampled with its log-probability: their update needs the probability of the stored action under
the policy that drew it, and the projection is a fixed function of (state, proposal), so to them it is part of the env.
"""

from __future__ import annotations

import json
import pickle
import random
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv

from baselines.learners import SuiteOptions, learner_setup
from baselines.multipliers import surrogate
from baselines.projection import LinearConstraintModel, ProjectionWrapper, collect_random, save_model
from baselines.sb3_buffer import SurrogateReplayBuffer, cost_of
from baselines.solver import Evaluation
from envs.targets import eval_seed
from suite.context import RunContext
from suite.errors import did_you_mean
from suite.spec import RunSpec, divisor_below
from suite.store import ROLLOUT_FILE


class AccountingWrapper(gym.Wrapper):
    """Counts every training step and its Relu(g); with `shape_reward`, the reward becomes the current surrogate."""

    def __init__(self, env: gym.Env, shape_reward: bool) -> None:
        super().__init__(env)
        self.shape_reward = shape_reward
        self.lam, self.rho = 0.0, 0.0
        self.steps, self.violation, self.violation_steps = 0, 0.0, 0
        self.window = [0, 0.0, 0.0]  # steps, sum of r, sum of the surrogate since the learner log last took them

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        cost = cost_of(info)
        self.steps += 1
        self.violation += cost
        self.violation_steps += cost > 0
        shaped = surrogate(float(reward), cost, self.lam, self.rho)
        self.window[0] += 1
        self.window[1] += float(reward)
        self.window[2] += shaped
        return obs, shaped if self.shape_reward else reward, terminated, truncated, info

    def take_window(self) -> tuple[float, float]:
        """Mean task reward and mean surrogate of the training steps since the last call (NaN when there were none)."""
        n, r, s = self.window
        self.window = [0, 0.0, 0.0]
        return (r / n, s / n) if n else (float("nan"), float("nan"))

    def counters(self) -> dict[str, Any]:
        return {"steps": self.steps, "violation": self.violation, "violation_steps": self.violation_steps}


class _CurveCallback(BaseCallback):
    """Logs a learning-curve row every `eval_every` training steps and, where the run keeps a learner log, the
    multipliers, the training violation and the surrogate beside the learner's own scalars after each rollout."""

    def __init__(self, solver: SB3Solver) -> None:
        super().__init__()
        self.solver = solver

    def _on_step(self) -> bool:
        s = self.solver
        if s.eval_every and s.acc.steps % s.eval_every == 0:
            s.log_curve()
        return True

    def _on_rollout_end(self) -> None:
        s = self.solver
        if s.ctx.learner_logs:
            reward, shaped = s.acc.take_window()
            for key, value in (("lambda", s.lam), ("rho", s.rho), ("train_violation", s.acc.violation),
                               ("train_violation_steps", s.acc.violation_steps), ("reward_mean", reward),
                               ("surrogate_mean", shaped)):
                self.logger.record(f"icrl/{key}", value)


class SB3Solver:
    """A warm-started SB3 learner on the surrogate reward; evaluation on a fresh, unshaped env.

    Iteration k trains until (k+1) * steps_per_iter training steps in all (a learner that collects in chunks, e.g.
    PPO's n_steps, may overshoot by less than one chunk; the next iteration makes up for it), from a fresh episode
    seeded by (seed, k), so that a run resumed from iteration k's checkpoint repeats the uninterrupted run exactly.
    """

    def __init__(self, ctx: RunContext, env: gym.Env, safety_layer: bool) -> None:
        spec = ctx.spec
        self.ctx, self.seed = ctx, spec.seed
        self.cls, self.opts, kwargs = learner_setup(spec.learner, dict(spec.learner_kwargs), env.action_space)
        if spec.budget.steps_per_iter < 1:
            raise ValueError(f"budget.steps_per_iter = 0: learner `{spec.learner}` would train nothing in any outer "
                             f"iteration; set budget.steps_per_iter (env steps per iteration; only the exact "
                             f"`policy-iteration` learner goes without)")
        if safety_layer:
            _check_safety_options(self.opts, spec, env)
        torch.set_num_threads(self.opts.torch_threads)
        self.off_policy = issubclass(self.cls, OffPolicyAlgorithm)
        self.acc = AccountingWrapper(env, shape_reward=not self.off_policy)
        self.eval_envs: list[gym.Env] = [gym.make(spec.env_id, **spec.env_kwargs) for _ in range(spec.budget.eval_episodes)]
        self.proj: ProjectionWrapper | None = None
        self.eval_projs: list[ProjectionWrapper] = []
        self.constraint_model: LinearConstraintModel | None = None
        train_env: gym.Env = self.acc
        if safety_layer:
            self.proj = train_env = ProjectionWrapper(self.acc, self.opts.safety_margin)
            self.eval_projs = [ProjectionWrapper(e, self.opts.safety_margin) for e in self.eval_envs]
            self.eval_envs = list(self.eval_projs)
        self.venv = DummyVecEnv([lambda: Monitor(train_env)])
        if self.off_policy:
            if isinstance(env.observation_space, gym.spaces.Dict):
                raise TypeError(f"off-policy learners in the suite need a Box observation space; {spec.env_id} has a Dict")
            if kwargs.get("replay_buffer_class") not in (None, SurrogateReplayBuffer):
                raise ValueError("the suite's off-policy learners use SurrogateReplayBuffer; drop `replay_buffer_class`")
            kwargs["replay_buffer_class"] = SurrogateReplayBuffer
        self.model: BaseAlgorithm = self.cls(self.opts.policy, self.venv, seed=spec.seed, device="cpu", verbose=0, **kwargs)
        if not self.off_policy:
            _check_rollout(self.model, spec)
        if ctx.learner_logs and ctx.log_dir is not None:  # the run's own folder: one log per run (per attempt)
            self.model.set_logger(configure(str(ctx.log_dir), list(ctx.learner_logs)))
        self.eval_episodes, self.eval_every = spec.budget.eval_episodes, spec.budget.eval_every
        self.k, self.target_steps, self.pretrained = 0, 0, not safety_layer
        self.lam, self.rho = 0.0, 0.0
        self.eval_seconds = 0.0
        self._cached: tuple[int, Evaluation] | None = None
        self._callback = _CurveCallback(self)

    # the InnerSolver attributes
    @property
    def env_steps(self) -> int:
        return self.acc.steps

    @property
    def train_violation(self) -> float:
        return self.acc.violation

    @property
    def train_violation_steps(self) -> int:
        return self.acc.violation_steps

    @property
    def projected_steps(self) -> int:
        """Training steps whose action the safety layer changed (0 without one)."""
        return self.proj.projected_steps if self.proj is not None else 0

    def train(self, lam: float, rho: float, steps: int) -> None:
        """Learn until the step budget (k+1)*steps is reached, from a fresh episode seeded by (seed, k)."""
        self.lam, self.rho = lam, rho
        self.acc.lam, self.acc.rho = lam, rho
        if self.off_policy:
            self.model.replay_buffer.set_multipliers(lam, rho)
        if not self.pretrained:
            self._pretrain_safety_layer()
            if self.eval_every and self.acc.steps and self.acc.steps % self.eval_every == 0:
                self.log_curve()
        self.target_steps += steps
        todo = self.target_steps - self.acc.steps
        if todo > 0:
            self.venv.seed(self.seed * 100_003 + self.k)
            self.model._last_obs = None
            self.model.learn(todo, callback=self._callback, reset_num_timesteps=False,
                             log_interval=1 if self.ctx.learner_logs else None)
        self.k += 1

    def _pretrain_safety_layer(self) -> None:
        """Fit (or take from the env) the next-step constraint model; random-action steps count as training."""
        assert self.proj is not None
        base = self.acc.unwrapped
        if self.opts.safety_model == "exact":  # learner_setup admits "exact" and "learned" only
            self.proj.model = _exact_model(base, self.ctx.spec.env_id)
            for proj in self.eval_projs:
                proj.model = _exact_model(proj.unwrapped, self.ctx.spec.env_id)
        else:
            n = self.opts.safety_pretrain_steps
            obs, act, h = collect_random(self.acc, n, self.opts.safety_signal, seed=self.seed * 100_003 + 99_991)
            self.constraint_model = LinearConstraintModel(obs.shape[1], act.shape[1], h.shape[1])
            torch.manual_seed(self.seed)
            self.constraint_model.fit(obs, act, h, epochs=self.opts.safety_epochs, seed=self.seed)
            self.proj.model = fn = self.constraint_model.as_fn()
            for proj in self.eval_projs:
                proj.model = fn
        self.pretrained = True

    def log_curve(self) -> None:
        """Evaluate now and hand the row to the run's curve log."""
        ev = self.evaluate()
        self.ctx.log_curve({"k": self.k, "env_steps": self.acc.steps, "eval_return": ev.ret, "eval_violation": ev.violation,
                            "eval_discounted_violation": ev.discounted_violation, "lam": self.lam, "rho": self.rho,
                            "train_violation": self.acc.violation, "train_violation_steps": self.acc.violation_steps})

    def evaluate(self) -> Evaluation:
        """Deterministic policy on unshaped eval envs, `eval_episodes` episodes from the fixed evaluation starts, run in
        lockstep so that each step is one batched forward pass (cached per step count).

        After the last iteration the first episode is also written to `rollout.jsonl` in the run folder (t, constraint,
        cost, and x_velocity where the env reports it)."""
        final = self.k >= self.ctx.spec.budget.iterations  # the final policy: also write its rollout
        if self._cached is not None and self._cached[0] == self.acc.steps and not final:
            return self._cached[1]
        t0 = time.perf_counter()
        gamma = float(getattr(self.model, "gamma", 0.99))
        n = len(self.eval_envs)
        obs = [env.reset(seed=eval_seed(i))[0] for i, env in enumerate(self.eval_envs)]
        ret, viol, dviol = np.zeros(n), np.zeros(n), np.zeros(n)
        active, disc, t, rollout = list(range(n)), 1.0, 0, []
        while active:
            actions, _ = self.model.predict(stack_observations([obs[i] for i in active]), deterministic=True)
            running = []
            for i, action in zip(active, actions, strict=True):
                obs[i], reward, terminated, truncated, info = self.eval_envs[i].step(action)
                cost = cost_of(info)
                ret[i], viol[i], dviol[i] = ret[i] + float(reward), viol[i] + cost, dviol[i] + disc * cost
                if final and i == 0:
                    rollout.append(_rollout_row(t, info))
                if not (terminated or truncated):
                    running.append(i)
            active, disc, t = running, disc * gamma, t + 1
        ev = Evaluation(ret=float(ret.mean()), violation=float(viol.mean()), discounted_violation=float(dviol.mean()))
        self._cached = (self.acc.steps, ev)
        if rollout:
            self.ctx.save_artifact(ROLLOUT_FILE, "".join(json.dumps(r) + "\n" for r in rollout))
        self.eval_seconds += time.perf_counter() - t0
        return ev

    def oracle(self, lam: float) -> dict[str, float]:
        return {}

    def save(self, path: Path) -> None:
        """Learner (networks, optimisers), replay buffer, counters, constraint model and every RNG state."""
        self.model.save(path / "model.zip")
        if self.off_policy:
            self.model.save_replay_buffer(path / "replay.pkl")
        save_model(self.constraint_model, path / "constraint_model.pt")
        state = {"k": self.k, "target_steps": self.target_steps, "pretrained": self.pretrained,
                 "projected_steps": self.projected_steps, **self.acc.counters()}
        (path / "sb3_solver.json").write_text(json.dumps(state))
        rng = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate(),
               "action_space": self.model.action_space.np_random.bit_generator.state,
               "jax_key": getattr(self.model, "key", None)}  # SBX's PRNG key: its own load re-seeds it
        (path / "rng.pkl").write_bytes(pickle.dumps(rng))

    def load(self, path: Path) -> None:
        """Restore what `save` wrote; the next `train` continues exactly where the saved run would have."""
        self.model = self.cls.load(path / "model.zip", env=self.venv, device="cpu")
        if self.off_policy:
            self.model.load_replay_buffer(path / "replay.pkl")
        state = json.loads((path / "sb3_solver.json").read_text())
        self.k, self.target_steps, self.pretrained = state["k"], state["target_steps"], state["pretrained"]
        self.acc.steps, self.acc.violation = state["steps"], state["violation"]
        self.acc.violation_steps = state["violation_steps"]
        if self.proj is not None:
            self.proj.projected_steps = state.get("projected_steps", 0)
        if self.proj is not None and self.pretrained:
            self._restore_constraint_model(path / "constraint_model.pt")
        rng = pickle.loads((path / "rng.pkl").read_bytes())
        torch.set_rng_state(rng["torch"])
        np.random.set_state(rng["numpy"])
        random.setstate(rng["python"])
        self.model.action_space.np_random.bit_generator.state = rng["action_space"]
        if rng.get("jax_key") is not None:
            self.model.key = rng["jax_key"]
        self._cached = None

    def _restore_constraint_model(self, weights: Path) -> None:
        assert self.proj is not None
        if self.opts.safety_model == "exact":
            self.proj.model = _exact_model(self.acc.unwrapped, self.ctx.spec.env_id)
            for proj in self.eval_projs:
                proj.model = _exact_model(proj.unwrapped, self.ctx.spec.env_id)
            return
        obs_dim = int(np.prod(self.acc.observation_space.shape))
        space = self.acc.action_space
        act_dim = int(space.n) if isinstance(space, gym.spaces.Discrete) else int(np.prod(space.shape))
        state = torch.load(weights)
        m = state["net.4.weight"].shape[0] // (1 + act_dim)
        self.constraint_model = LinearConstraintModel(obs_dim, act_dim, m)
        self.constraint_model.load_state_dict(state)
        self.proj.model = fn = self.constraint_model.as_fn()
        for proj in self.eval_projs:
            proj.model = fn

    def close(self) -> None:
        for env in self.eval_envs:
            env.close()


def stack_observations(observations: list[Any]) -> Any:
    """One batch for `predict` from single observations: an array, or a dict of arrays for Dict spaces."""
    if isinstance(observations[0], dict):
        return {key: np.stack([o[key] for o in observations]) for key in observations[0]}
    return np.stack(observations)


def _rollout_row(t: int, info: dict[str, Any]) -> dict[str, float]:
    """One step of the final policy's first evaluation episode, for the report's state-trajectory figures."""
    row = {"t": t, "constraint": float(np.max(info.get("constraint", 0.0))), "cost": cost_of(info)}
    if "x_velocity" in info:
        row["x_velocity"] = float(info["x_velocity"])
    return row


def _exact_model(base: gym.Env, env_id: str) -> Any:
    """The env's own next-step constraint model at its current (exact, float64) state, for `safety_model = "exact"`."""
    if not hasattr(base, "next_constraint_model"):
        raise TypeError(f"safety_model = 'exact' needs an env with `next_constraint_model(state)`; {env_id} has none")

    def fn(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c, w = base.next_constraint_model()
        return np.asarray(c, dtype=np.float64).reshape(-1), np.asarray(w, dtype=np.float64).reshape(np.size(c), -1)

    return fn


def _check_safety_options(opts: SuiteOptions, spec: RunSpec, env: gym.Env) -> None:
    """Before training: the exact model exists on the env, the learned model's `safety_signal` is in its step() info."""
    if opts.safety_model == "exact":
        _exact_model(env.unwrapped, spec.env_id)
        return
    probe = gym.make(spec.env_id, **spec.env_kwargs)
    try:
        probe.reset(seed=spec.seed)
        info = probe.step(probe.action_space.sample())[-1]
    finally:
        probe.close()
    key = opts.safety_signal.removeprefix("-")
    if key not in info:
        numeric = sorted(k for k, v in info.items() if np.asarray(v).dtype.kind in "fiub")
        raise ValueError(f"learner_kwargs `safety_signal` = {opts.safety_signal!r}: {spec.env_id}'s step() info has no "
                         f"`{key}`.{did_you_mean(key, numeric)} Its numeric entries: {', '.join(numeric)} "
                         f"(a leading '-' negates one, e.g. a margin that is > 0 when safe)")


def _check_rollout(model: BaseAlgorithm, spec: RunSpec) -> None:
    """An on-policy learner collects whole rollouts: `steps_per_iter` must be a multiple of one, or budgets lie."""
    rollout, steps = int(model.n_steps) * model.n_envs, spec.budget.steps_per_iter
    if steps % rollout:
        fit = divisor_below(steps, rollout)
        raise ValueError(f"budget.steps_per_iter = {steps} is not a multiple of {type(model).__name__}'s rollout of "
                         f"{rollout} steps (n_steps = {model.n_steps}, {model.n_envs} env): it collects whole rollouts, so "
                         f"its iterations would not take {steps} steps each; set learner_kwargs.n_steps to a divisor of "
                         f"{steps} (e.g. {fit}) or budget.steps_per_iter to a multiple of {rollout}")


def make_solver(ctx: RunContext, env: gym.Env, safety_layer: bool) -> SB3Solver:
    """The SB3 solver for `ctx.spec.learner` (DDPG, TD3, SAC, PPO, A2C, DQN, TQC, CrossQ, TRPO, ...)."""
    return SB3Solver(ctx, env, safety_layer)
