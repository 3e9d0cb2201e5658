"""Any stable-baselines3 (or sb3-contrib, or SBX) learner as the warm-started inner solver of Algorithm 1: training
and checkpoints. The account of training steps is `baselines/accounting.py`, the batched evaluation
`baselines/evaluation.py`, the safety layer `baselines/safety.py`, the learner lookup `baselines/learners.py`.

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

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm
from stable_baselines3.common.vec_env import DummyVecEnv

from icrl_bench.baselines.accounting import AccountingWrapper
from icrl_bench.baselines.evaluation import evaluate
from icrl_bench.baselines.learners import learner_setup
from icrl_bench.baselines.multipliers import Lam, MultiplierRule, Multipliers, total, update_every
from icrl_bench.baselines.projection import ProjectionWrapper
from icrl_bench.baselines.safety import SafetyLayer
from icrl_bench.baselines.safety_layer import SafetySettings, as_settings
from icrl_bench.baselines.sb3_buffer import SurrogateReplayBuffer
from icrl_bench.baselines.solver import Evaluation
from icrl_bench.envs.costs import declared_constraints
from icrl_bench.suite.context import RunContext
from icrl_bench.suite.spec import RunSpec, divisor_below
from icrl_bench.suite.store import DIAGNOSTICS_FILE, ROLLOUT_FILE


class _CurveCallback(BaseCallback):
    """Moves an in-learner rule every `update_every` training steps of the iteration, logs a learning-curve row every
    `eval_every` training steps and, where the run keeps a learner log, the multipliers, the training violation and
    the surrogate beside the learner's own scalars after each rollout."""

    def __init__(self, solver: SB3Solver) -> None:
        super().__init__()
        self.solver = solver

    def _on_step(self) -> bool:
        s = self.solver
        every = update_every(s.rule)
        if every and (s.acc.steps - s.iteration_start) % every == 0:
            s.update_in_learner()
        if s.eval_every and s.acc.steps % s.eval_every == 0:
            s.log_curve()
        return True

    def _on_rollout_end(self) -> None:
        s = self.solver
        if s.ctx.learner_logs:
            reward, shaped = s.acc.take_window()
            for key, value in (("lambda", total(s.lam)), ("rho", s.rho), ("train_violation", s.acc.violation),
                               ("train_violation_steps", s.acc.violation_steps), ("reward_mean", reward),
                               ("surrogate_mean", shaped)):
                self.logger.record(f"icrl/{key}", value)


class SB3Solver:
    """A warm-started SB3 learner on the surrogate reward; evaluation on a fresh, unshaped env.

    Iteration k trains until (k+1) * steps_per_iter training steps in all (a learner that collects in chunks, e.g.
    PPO's n_steps, may overshoot by less than one chunk; the next iteration makes up for it), from a fresh episode
    seeded by (seed, k), so that a run resumed from iteration k's checkpoint repeats the uninterrupted run exactly.
    """

    def __init__(self, ctx: RunContext, env: gym.Env, safety_layer: bool | SafetySettings) -> None:
        spec = ctx.spec
        self.ctx, self.seed = ctx, spec.seed
        self.cls, self.opts, kwargs = learner_setup(spec.learner, dict(spec.learner_kwargs), env.action_space)
        if spec.budget.steps_per_iter < 1:
            raise ValueError(f"budget.steps_per_iter = 0: learner `{spec.learner}` would train nothing in any outer "
                             f"iteration; set budget.steps_per_iter (env steps per iteration; only the exact "
                             f"`policy-iteration` learner goes without)")
        settings = as_settings(safety_layer)
        if settings is not None:
            SafetyLayer.check(settings, spec, env)
        torch.set_num_threads(self.opts.torch_threads)
        self.off_policy = issubclass(self.cls, OffPolicyAlgorithm)
        self.acc = AccountingWrapper(env, shape_reward=not self.off_policy, constraints=declared_constraints(env))
        self.eval_envs: list[gym.Env] = [gym.make(spec.env_id, **spec.env_kwargs) for _ in range(spec.budget.eval_episodes)]
        self.safety = SafetyLayer(settings, spec.env_id) if settings is not None else None
        self.proj: ProjectionWrapper | None = None
        train_env: gym.Env = self.acc
        if self.safety is not None:  # the learner trains through the layer, and is evaluated through it
            self.proj = train_env = self.safety.attach(self.acc)
            self.eval_envs = [self.safety.attach(e) for e in self.eval_envs]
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
        self.k, self.target_steps = 0, 0
        self.acc.gamma = float(getattr(self.model, "gamma", 0.99))
        self.rule: MultiplierRule = Multipliers(dual_update=False)
        self.lam: Lam = 0.0
        self.rho, self.iteration_start = 0.0, 0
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
    def train_violations(self) -> tuple[float, ...]:
        """The training violation of each constraint (empty for one constraint)."""
        return () if self.acc.violations is None else tuple(map(float, self.acc.violations))

    def diagnostics(self) -> dict[str, float]:
        """`projected_steps`, the training steps so far whose action the safety layer changed (its effect, not its
        presence), where a layer is attached; nothing otherwise."""
        return {"projected_steps": float(self.projected_steps)} if self.proj is not None else {}

    @property
    def projected_steps(self) -> int:
        """Training steps whose action the safety layer changed (0 without one)."""
        return self.proj.projected_steps if self.proj is not None else 0

    def train(self, rule: MultiplierRule, steps: int) -> MultiplierRule:
        """Learn until the step budget (k+1)*steps is reached, from a fresh episode seeded by (seed, k); an in-learner
        rule moves every `update_every` steps of the iteration. Returns the rule as training left it."""
        self.rule = rule
        self._set_weights(rule)
        if self.safety is not None and not self.safety.fitted:
            self.safety.fit(self.acc, self.seed)  # random-action steps of a learned model count as training
            if self.safety.diagnostics:
                self.ctx.save_artifact(DIAGNOSTICS_FILE, json.dumps(self.safety.diagnostics))
            if self.eval_every and self.acc.steps and self.acc.steps % self.eval_every == 0:
                self.log_curve()
        self.iteration_start = self.acc.steps
        self.acc.ended.clear()  # in-learner windows are within an iteration: nothing carries over, resumes are exact
        self.target_steps += steps
        todo = self.target_steps - self.acc.steps
        if todo > 0:
            self.venv.seed(self.seed * 100_003 + self.k)
            self.model._last_obs = None
            self.model.learn(todo, callback=self._callback, reset_num_timesteps=False,
                             log_interval=1 if self.ctx.learner_logs else None)
        self.k += 1
        return self.rule

    def _set_weights(self, rule: MultiplierRule) -> None:
        """The rule's surrogate (its weights, or its own `shaping`) for the training steps from now on (the reward
        wrapper and the replay buffer)."""
        self.lam, self.rho = rule.lam, rule.rho
        self.acc.lam, self.acc.rho = rule.lam, rule.rho
        self.acc.shaping = getattr(rule, "shaping", None)
        if self.off_policy:
            self.model.replay_buffer.set_multipliers(rule.lam, rule.rho, self.acc.shaping)

    def update_in_learner(self) -> None:
        """One in-learner update of the rule from the training episodes ended in this window (none ended: no move)."""
        costs = self.acc.take_ended()
        if costs is None:
            return
        self.rule = self.rule.updated_in_learner(costs)  # type: ignore[attr-defined]  # an InLearnerRule: it has update_every
        self._set_weights(self.rule)

    def log_curve(self) -> None:
        """Evaluate now and hand the row to the run's curve log."""
        ev = self.evaluate()
        self.ctx.log_curve({"k": self.k, "env_steps": self.acc.steps, "eval_return": ev.ret, "eval_violation": ev.violation,
                            "eval_discounted_violation": ev.discounted_violation, "lam": total(self.lam), "rho": self.rho,
                            "train_violation": self.acc.violation, "train_violation_steps": self.acc.violation_steps})

    def evaluate(self) -> Evaluation:
        """Deterministic policy on unshaped eval envs, `eval_episodes` episodes from the fixed evaluation starts, in
        lockstep (`baselines.evaluation`; cached per step count). After the last iteration the first episode is also
        kept as the run's `rollout.jsonl` (t, constraint, cost, and x_velocity where the env reports it)."""
        final = self.k >= self.ctx.spec.budget.iterations  # the final policy: also keep its rollout
        if self._cached is not None and self._cached[0] == self.acc.steps and not final:
            return self._cached[1]
        t0 = time.perf_counter()
        ev, rollout = evaluate(self.model, self.eval_envs, self.acc.gamma, keep_rollout=final)
        self._cached = (self.acc.steps, ev)
        if rollout:
            self.ctx.save_artifact(ROLLOUT_FILE, "".join(json.dumps(r) + "\n" for r in rollout))
        self.eval_seconds += time.perf_counter() - t0
        return ev

    def oracle(self, lam: Lam) -> dict[str, float]:
        return {}

    def save(self, path: Path) -> None:
        """Learner (networks, optimisers), replay buffer, counters, constraint model and every RNG state."""
        self.model.save(path / "model.zip")
        if self.off_policy:
            self.model.save_replay_buffer(path / "replay.pkl")
        if self.safety is not None:
            self.safety.save(path)
        pretrained = self.safety is None or self.safety.fitted
        state = {"k": self.k, "target_steps": self.target_steps, "pretrained": pretrained,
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
        self.k, self.target_steps = state["k"], state["target_steps"]
        self.acc.restore(state)
        if self.proj is not None:
            self.proj.projected_steps = state.get("projected_steps", 0)
        if self.safety is not None and state["pretrained"]:
            self.safety.load(path, self.acc)
        rng = pickle.loads((path / "rng.pkl").read_bytes())
        torch.set_rng_state(rng["torch"])
        np.random.set_state(rng["numpy"])
        random.setstate(rng["python"])
        self.model.action_space.np_random.bit_generator.state = rng["action_space"]
        if rng.get("jax_key") is not None:
            self.model.key = rng["jax_key"]
        self._cached = None

    def close(self) -> None:
        for env in self.eval_envs:
            env.close()


def _check_rollout(model: BaseAlgorithm, spec: RunSpec) -> None:
    """An on-policy learner collects whole rollouts: `steps_per_iter` must be a multiple of one, or budgets lie."""
    rollout, steps = int(model.n_steps) * model.n_envs, spec.budget.steps_per_iter
    if steps % rollout:
        fit = divisor_below(steps, rollout)
        raise ValueError(f"budget.steps_per_iter = {steps} is not a multiple of {type(model).__name__}'s rollout of "
                         f"{rollout} steps (n_steps = {model.n_steps}, {model.n_envs} env): it collects whole rollouts, so "
                         f"its iterations would not take {steps} steps each; set learner_kwargs.n_steps to a divisor of "
                         f"{steps} (e.g. {fit}) or budget.steps_per_iter to a multiple of {rollout}")


def make_solver(ctx: RunContext, env: gym.Env, safety_layer: bool | SafetySettings) -> SB3Solver:
    """The SB3 solver for `ctx.spec.learner` (DDPG, TD3, SAC, PPO, A2C, DQN, TQC, CrossQ, TRPO, ...)."""
    return SB3Solver(ctx, env, safety_layer)
