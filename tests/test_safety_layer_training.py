"""The safety layer acts during training (Dalal et al.: the projection stays in the loop), not only at evaluation."""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import envs  # noqa: F401
from baselines.sb3_buffer import SurrogateReplayBuffer
from baselines.sb3_solver import SB3Solver
from suite.context import RunContext
from suite.spec import Budget, RunSpec

LINEAR = "icrl/LinearSystem-v0"
STEPS = 400


def _trained(tmp_path: Path, learner: str, kwargs: dict, safety: bool) -> SB3Solver:
    """An SB3 solver on the linear system after one outer iteration of STEPS training steps (lam = rho = 0)."""
    spec = RunSpec(benchmark="t", algo="x", params={}, env_id=LINEAR, seed=5, learner=learner,
                   learner_kwargs={"policy_kwargs": {"net_arch": [16]}, **kwargs},
                   budget=Budget(iterations=1, steps_per_iter=STEPS, eval_episodes=1))
    solver = SB3Solver(RunContext(spec=spec, checkpoint_dir=tmp_path / ("safe" if safety else "plain")), gym.make(LINEAR),
                       safety)
    solver.train(0.0, 0.0, STEPS)
    solver.close()
    return solver


def test_exact_projection_acts_on_training_steps_and_changes_the_training_violation(tmp_path):
    ppo = {"n_steps": 100, "batch_size": 50, "n_epochs": 2}
    shielded = _trained(tmp_path, "PPO", {**ppo, "safety_model": "exact"}, safety=True)
    plain = _trained(tmp_path, "PPO", ppo, safety=False)
    assert shielded.env_steps == plain.env_steps == STEPS
    assert 0 < shielded.projected_steps <= STEPS
    assert plain.projected_steps == 0
    # the exact one-step projection keeps z_1' = z_2 + a <= 0, so the training violation falls, not merely differs
    assert shielded.train_violation < plain.train_violation


def test_replay_buffer_stores_the_executed_projected_action(tmp_path):
    td3 = {"learning_starts": 100, "buffer_size": 1000, "batch_size": 16, "action_noise": "normal", "safety_model": "exact"}
    s = _trained(tmp_path, "TD3", td3, safety=True)
    buf: SurrogateReplayBuffer = s.model.replay_buffer
    n = buf.pos
    assert n == STEPS and s.projected_steps > 0
    low, high = s.acc.action_space.low, s.acc.action_space.high
    executed = low + (buf.actions[:n, 0] + 1.0) * 0.5 * (high - low)  # the buffer holds the learner's scaled action
    z2 = buf.observations[:n, 0, 1]
    # the exact projection gives a <= -z_2 (so z_1' <= 0), clipped to the box [-2, 2]
    assert (executed[:, 0] <= np.maximum(-z2, low[0]) + 1e-4).all()


def test_buffer_add_takes_the_executed_action_from_info():
    obs_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    buf = SurrogateReplayBuffer(4, obs_space, gym.spaces.Box(-2.0, 2.0, (1,), np.float32), device="cpu")
    zeros = np.zeros((1, 2))
    buf.add(zeros, zeros, np.array([[0.9]]), np.array([0.0]), np.array([False]), [{"cost": 0.0, "executed_action": [-1.0]}])
    buf.add(zeros, zeros, np.array([[0.9]]), np.array([0.0]), np.array([False]), [{"cost": 0.0}])
    assert buf.actions[:2, 0, 0] == pytest.approx([-0.5, 0.9])  # -1 in [-2, 2] is -0.5 in the learner's [-1, 1]
    discrete = SurrogateReplayBuffer(4, obs_space, gym.spaces.Discrete(5), device="cpu")
    discrete.add(zeros, zeros, np.array([[3]]), np.array([0.0]), np.array([False]), [{"cost": 0.0, "executed_action": 1}])
    assert discrete.actions[0, 0, 0] == 1


def test_the_numpy_constraint_model_is_the_torch_one():
    import torch

    from baselines.projection import LinearConstraintModel

    torch.manual_seed(0)
    model = LinearConstraintModel(obs_dim=3, act_dim=2, n_constraints=2)
    fn = model.as_fn()
    obs = np.random.default_rng(0).normal(size=(20, 3)).astype(np.float32)
    with torch.no_grad():
        c, w = model(torch.as_tensor(obs))
    for i in range(len(obs)):
        ci, wi = fn(obs[i])
        assert ci.shape == (2,) and wi.shape == (2, 2)
        np.testing.assert_allclose(ci, c[i].numpy(), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(wi, w[i].numpy(), rtol=1e-5, atol=1e-6)


def test_safety_layer_run_differs_from_the_unconstrained_run_in_training_violation(tmp_path):
    from suite.execution import execute
    from suite.registry import ALGORITHMS
    from suite.store import ResultsStore

    store = ResultsStore(tmp_path)
    kwargs = {"n_steps": 100, "batch_size": 50, "n_epochs": 2, "policy_kwargs": {"net_arch": [16]}}
    runs = {}
    for algo, extra in (("safety-layer", {"safety_model": "exact"}), ("unconstrained", {})):
        spec = RunSpec(benchmark="t", algo=algo, params=ALGORITHMS.resolve(algo, {}), env_id=LINEAR, seed=5, learner="PPO",
                       learner_kwargs={**kwargs, **extra}, budget=Budget(iterations=1, steps_per_iter=STEPS, eval_episodes=1))
        assert execute(spec, store) == "done", store.run(spec).status().get("traceback")
        runs[algo] = store.run(spec).records()[-1]
    assert runs["safety-layer"].env_steps == runs["unconstrained"].env_steps == STEPS
    assert runs["safety-layer"].train_violation < runs["unconstrained"].train_violation
    assert runs["safety-layer"].projected_steps > 0 and math.isnan(runs["unconstrained"].projected_steps)

    from reports.notes import projection_lines
    from suite.tables import runs_frame

    lines = projection_lines(runs_frame(store, "t"))
    assert [label for label, _ in lines] == ["safety layer"]  # the layer's effect is in the report, the others' not
    assert f"it changed {runs['safety-layer'].projected_steps:,.0f} training steps' actions (mean over 1 seeds)" in lines[0][1]
