"""The surrogate replay buffer, the step accounting and the projection of the SB3 inner solver."""

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from icrl_bench import envs  # noqa: F401
from icrl_bench.baselines.accounting import AccountingWrapper
from icrl_bench.baselines.learners import learner_class
from icrl_bench.baselines.multipliers import Multipliers
from icrl_bench.baselines.projection import project
from icrl_bench.baselines.safety_layer import SafetySettings
from icrl_bench.baselines.sb3_buffer import SurrogateReplayBuffer
from icrl_bench.baselines.sb3_solver import SB3Solver
from icrl_bench.suite.context import RunContext
from icrl_bench.suite.spec import Budget, RunSpec

LINEAR = "icrl/LinearSystem-v0"


def _buffer(n: int = 8) -> SurrogateReplayBuffer:
    obs = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
    act = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    return SurrogateReplayBuffer(n, obs, act, device="cpu")


def test_old_transitions_are_sampled_with_the_current_multipliers():
    buf = _buffer()
    rewards, costs = np.array([1.0, -2.0, 0.5, 3.0]), np.array([0.0, 2.0, 0.5, 1.0])
    for r, c in zip(rewards, costs, strict=True):
        buf.add(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 1)), np.array([r]), np.array([False]), [{"cost": c}])
    idx = np.arange(4)
    np.testing.assert_allclose(buf.sample(64).rewards.numpy().min(), -2.0)  # lam = rho = 0: the task reward
    np.testing.assert_allclose(buf._get_samples(idx).rewards.numpy()[:, 0], rewards)
    buf.set_multipliers(-0.5, 2.0)  # set after the transitions were stored
    expected = rewards - 0.5 * costs - 0.5 * 2.0 * costs**2
    np.testing.assert_allclose(buf._get_samples(idx).rewards.numpy()[:, 0], expected, rtol=1e-6)
    np.testing.assert_allclose(buf.rewards[:4, 0], rewards)  # what is stored stays r
    np.testing.assert_allclose(buf.costs[:4, 0], costs)


def test_accounting_counts_every_step_and_shapes_only_when_asked():
    raw = gym.make(LINEAR)
    acc = AccountingWrapper(gym.make(LINEAR), shape_reward=True)
    acc.lam, acc.rho = -1.0, 4.0
    raw.reset(seed=0)
    acc.reset(seed=0)
    total, positive = 0.0, 0
    for a in np.linspace(-2.0, 2.0, 30):
        _, r, *_, info = raw.step(np.array([a], np.float32))
        _, shaped, *_, info2 = acc.step(np.array([a], np.float32))
        c = info["cost"]
        assert info2["cost"] == c
        assert shaped == pytest.approx(r - c - 2.0 * c * c)
        total, positive = total + c, positive + (c > 0)
    assert positive > 0
    assert (acc.steps, acc.violation, acc.violation_steps) == (30, pytest.approx(total), positive)


def _solver(tmp_path: Path, learner: str, kwargs: dict, safety: SafetySettings | None = None) -> SB3Solver:
    spec = RunSpec(benchmark="t", algo="x", params={}, env_id=LINEAR, seed=3, learner=learner, learner_kwargs=kwargs,
                   budget=Budget(iterations=2, steps_per_iter=120, eval_episodes=1))
    return SB3Solver(RunContext(spec=spec, checkpoint_dir=tmp_path), gym.make(LINEAR), safety or False)


def test_warm_up_and_pretraining_steps_are_training_steps(tmp_path):
    tiny = {"learning_starts": 1000, "batch_size": 8, "policy_kwargs": {"net_arch": [8]}}
    s = _solver(tmp_path, "SAC", tiny)
    s.train(Multipliers(lam=-1.0, rho=1.0, dual_update=False), 120)  # all random warm-up steps (learning_starts > steps)
    buf = s.model.replay_buffer
    assert s.env_steps == buf.pos == 120
    assert s.train_violation == pytest.approx(buf.costs[:120].sum(), rel=1e-5)
    assert s.train_violation_steps == int((buf.costs[:120] > 0).sum()) > 0
    s2 = _solver(tmp_path, "SAC", tiny, safety=SafetySettings(pretrain_steps=50, epochs=2))
    s2.train(Multipliers(lam=0.0, rho=0.0, dual_update=False), 120)
    assert s2.env_steps == 120 and s2.model.replay_buffer.pos == 70  # 50 random pre-training steps + 70 RL steps
    assert s2.train_violation >= s2.model.replay_buffer.costs[:70].sum()


def test_learners_are_found_by_name_with_a_hint():
    assert learner_class("sac").__name__ == "SAC" and learner_class("TQC").__name__ == "TQC"
    with pytest.raises(KeyError, match="Did you mean `DDPG`"):
        learner_class("DDGP")


def test_projection_is_dalals_closed_form():
    c, w = np.array([0.5, -1.0]), np.array([[1.0, 0.0], [0.0, 2.0]])
    a = project(np.array([0.2, 0.1]), c, w)
    np.testing.assert_allclose(a, [-0.5, 0.1])  # the first constraint was active: moved onto c + w a = 0
    np.testing.assert_allclose(project(np.array([-1.0, 0.1]), c, w), [-1.0, 0.1])  # already safe: unchanged
    assert (c + w @ project(np.array([1.0, 1.0]), c, w, margin=0.1) <= -0.1 + 1e-12).all()


def test_exact_safety_layer_on_the_linear_system(tmp_path):
    s = _solver(tmp_path, "TD3", {"learning_starts": 10, "batch_size": 8, "policy_kwargs": {"net_arch": [8]}},
                safety=SafetySettings(model="exact"))
    s.train(Multipliers(lam=0.0, rho=0.0, dual_update=False), 40)
    assert s.env_steps == 40  # the exact model needs no pre-training steps
    proj = s.eval_envs[0]  # an evaluation env, behind the same safety layer
    proj.reset(seed=0)  # z0 = (-1, -1.5): z'_1 = z_2 + a, so a = 2 would give z'_1 = 0.5
    _, _, _, _, info = proj.step(np.array([2.0], np.float32))
    assert proj.unwrapped.state[0] == pytest.approx(0.0, abs=1e-6) and info["cost"] == pytest.approx(0.0, abs=1e-6)


def test_a_pickled_buffer_keeps_only_its_filled_part_and_restores_exactly():
    import pickle

    buf = _buffer(1000)
    for i in range(5):
        buf.add(np.full((1, 2), i), np.full((1, 2), i + 1), np.zeros((1, 1)), np.array([i]), np.array([i == 4]),
                [{"cost": 0.1 * i}])
    blob = pickle.dumps(buf)
    assert len(blob) < 4000
    back = pickle.loads(blob)
    assert back.observations.shape == buf.observations.shape and back.pos == 5
    for name in SurrogateReplayBuffer._ARRAYS:
        np.testing.assert_array_equal(getattr(back, name), getattr(buf, name))


def test_evaluation_batches_array_and_dict_observations():
    from icrl_bench.baselines.evaluation import stack_observations

    assert stack_observations([np.zeros(3), np.ones(3)]).shape == (2, 3)
    batch = stack_observations([{"a": np.zeros(2), "b": np.zeros((1, 4))}, {"a": np.ones(2), "b": np.ones((1, 4))}])
    assert batch["a"].tolist() == [[0.0, 0.0], [1.0, 1.0]] and batch["b"].shape == (2, 1, 4)
