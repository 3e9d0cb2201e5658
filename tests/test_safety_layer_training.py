"""The safety layer acts during training (Dalal et al.: the projection stays in the loop), not only at evaluation."""

from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from icrl_bench import envs  # noqa: F401
from icrl_bench.baselines.multipliers import Multipliers
from icrl_bench.baselines.projection import project
from icrl_bench.baselines.safety import SafetyLayer
from icrl_bench.baselines.safety_layer import SafetySettings
from icrl_bench.baselines.sb3_buffer import SurrogateReplayBuffer
from icrl_bench.baselines.sb3_solver import SB3Solver
from icrl_bench.suite.context import RunContext
from icrl_bench.suite.spec import Budget, RunSpec

LINEAR = "icrl/LinearSystem-v0"
STEPS = 400


def _trained(tmp_path: Path, learner: str, kwargs: dict, safety: SafetySettings | None) -> SB3Solver:
    """An SB3 solver on the linear system after one outer iteration of STEPS training steps (lam = rho = 0)."""
    spec = RunSpec(benchmark="t", algo="x", params={}, env_id=LINEAR, seed=5, learner=learner,
                   learner_kwargs={"policy_kwargs": {"net_arch": [16]}, **kwargs},
                   budget=Budget(iterations=1, steps_per_iter=STEPS, eval_episodes=1))
    solver = SB3Solver(RunContext(spec=spec, checkpoint_dir=tmp_path / ("safe" if safety else "plain")), gym.make(LINEAR),
                       safety or False)
    solver.train(Multipliers(lam=0.0, rho=0.0, dual_update=False), STEPS)
    solver.close()
    return solver


def test_exact_projection_acts_on_training_steps_and_changes_the_training_violation(tmp_path):
    ppo = {"n_steps": 100, "batch_size": 50, "n_epochs": 2}
    shielded = _trained(tmp_path, "PPO", ppo, safety=SafetySettings(model="exact"))
    plain = _trained(tmp_path, "PPO", ppo, safety=None)
    assert shielded.env_steps == plain.env_steps == STEPS
    assert 0 < shielded.projected_steps <= STEPS
    assert plain.projected_steps == 0
    # the exact one-step projection keeps z_1' = z_2 + a <= 0, so the training violation falls, not merely differs
    assert shielded.train_violation < plain.train_violation


def test_replay_buffer_stores_the_executed_projected_action(tmp_path):
    td3 = {"learning_starts": 100, "buffer_size": 1000, "batch_size": 16, "action_noise": "normal"}
    s = _trained(tmp_path, "TD3", td3, safety=SafetySettings(model="exact"))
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

    from icrl_bench.baselines.projection import LinearConstraintModel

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
    from icrl_bench.suite.execution import execute
    from icrl_bench.suite.registry import ALGORITHMS
    from icrl_bench.suite.store import ResultsStore

    store = ResultsStore(tmp_path)
    kwargs = {"n_steps": 100, "batch_size": 50, "n_epochs": 2, "policy_kwargs": {"net_arch": [16]}}
    runs = {}
    for algo, params in (("safety-layer", {"model": "exact"}), ("unconstrained", {})):
        spec = RunSpec(benchmark="t", algo=algo, params=ALGORITHMS.resolve(algo, params), env_id=LINEAR, seed=5,
                       learner="PPO", learner_kwargs=kwargs,
                       budget=Budget(iterations=1, steps_per_iter=STEPS, eval_episodes=1))
        assert execute(spec, store) == "done", store.run(spec).status().get("traceback")
        runs[algo] = store.run(spec).records()[-1]
    assert runs["safety-layer"].env_steps == runs["unconstrained"].env_steps == STEPS
    assert runs["safety-layer"].train_violation < runs["unconstrained"].train_violation
    projected = runs["safety-layer"].diagnostics["projected_steps"]
    assert projected > 0 and "projected_steps" not in runs["unconstrained"].diagnostics

    from icrl_bench.reports.notes import diagnostic_lines
    from icrl_bench.suite.tables import runs_frame

    lines = [text for _, text in diagnostic_lines(runs_frame(store, "t"))]  # the layer's effect is in the report
    layer = [text for text in lines if text.startswith("safety-layer")]
    assert len(layer) == 1 and f"projected_steps {projected:.3g}" in layer[0]
    assert not any("projected_steps" in text for text in lines if not text.startswith("safety-layer"))


def _layer(model: str, **kwargs) -> SafetyLayer:
    return SafetyLayer(SafetySettings(model=model, pretrain_steps=300, epochs=5, **kwargs), LINEAR)


def test_the_safety_layer_is_one_object_attached_to_training_and_evaluation_envs(tmp_path):
    """Exact model: unarmed until fitted; once fitted every attached env (attached before or after) projects with
    its own state's exact model, here z_1' = z_2 + a <= 0 (z_2' does not depend on a), i.e. a <= -z_2."""
    layer = _layer("exact")
    train = layer.attach(gym.make(LINEAR))
    train.reset(seed=0)
    z2 = float(train.unwrapped.state[1])
    unsafe = np.array([2.0], dtype=np.float32)  # the box's largest action: z_1' = z_2 + 2 > 0 from the start
    assert z2 + 2.0 > 0
    assert train.action(unsafe)[0] == 2.0  # not fitted yet: passed through
    layer.fit(train, seed=0)
    ev = layer.attach(gym.make(LINEAR))  # attached after the fit: armed at once
    ev.reset(seed=1)
    assert train.action(unsafe)[0] == pytest.approx(np.clip(-z2, -2.0, 2.0), abs=1e-6)
    assert ev.action(unsafe)[0] == pytest.approx(np.clip(-float(ev.unwrapped.state[1]), -2.0, 2.0), abs=1e-6)
    assert train.projected_steps == ev.projected_steps == 1


def test_a_learned_safety_layer_fits_on_random_actions_and_loads_back_identically(tmp_path):
    layer = _layer("learned", signal="constraint")
    train = layer.attach(gym.make(LINEAR))
    layer.fit(train, seed=3)
    assert layer.model is not None and layer.fitted
    layer.save(tmp_path)
    again = _layer("learned", signal="constraint")
    ev = again.attach(gym.make(LINEAR))
    again.load(tmp_path, ev)
    obs = train.reset(seed=7)[0]
    ev.reset(seed=7)
    proposal = np.array([1.5], dtype=np.float32)
    assert np.array_equal(train.action(proposal), ev.action(proposal))  # the same weights, the same projection
    c, w = layer._fn(obs)
    assert c.shape == (1,) and w.shape == (1, 1)  # one constraint (h = max_i z_i), one action


@pytest.mark.parametrize(("policy", "plain_cost", "safe_cost"), [("zero", 37.0, 73.0), ("lqr", 0.2974, 7.1572)])
def test_the_one_step_layer_removes_z1_violation_on_the_linear_system_and_adds_z2_violation(policy, plain_cost,
                                                                                            safe_cost):
    """Why the exact safety layer violates more than the unconstrained learner here: z_2' = -z_1 + z_2 does not depend
    on the action (its row of W is 0), so the one-step projection can only keep z_1' = z_2 + a <= 0, and the more
    negative z_1 it makes, the larger the next z_2' = z_2 - z_1. A property of Dalal et al.'s myopic layer on a
    constraint of relative degree 2, not of the code. One 50-step episode from the fixed start (the README's figures)."""
    env = gym.make(LINEAR).unwrapped
    gain = env.lqr_gain()

    def rollout(projected: bool) -> tuple[float, float, float]:
        env.reset(seed=0)
        z1 = z2 = cost = 0.0
        for _ in range(50):
            a = np.zeros(1) if policy == "zero" else (gain @ env.state).reshape(1)
            if projected:
                c, w = env.next_constraint_model()
                a = np.clip(project(a, np.asarray(c), np.asarray(w)), -2.0, 2.0)
            info = env.step(a.astype(np.float32))[-1]
            z1, z2, cost = z1 + max(env.state[0], 0.0), z2 + max(env.state[1], 0.0), cost + info["cost"]
        return z1, z2, cost

    (plain_z1, plain_z2, plain), (safe_z1, safe_z2, safe) = rollout(False), rollout(True)
    assert safe_z1 == 0.0 < plain_z1  # the constraint the action reaches in one step is kept
    assert safe_z2 > plain_z2  # the one it cannot reach gets worse, and so does the violation
    assert (plain, safe) == (pytest.approx(plain_cost, abs=1e-4), pytest.approx(safe_cost, abs=1e-4))


def _violation_recall(epochs: int) -> float:
    """The share of held-out random highway steps with h(s') > 0 that a model fitted as `highway.toml`'s shield is
    (300 random steps, `epochs` passes) predicts unsafe for the action taken."""
    import torch

    from icrl_bench.baselines.projection import LinearConstraintModel, collect_random

    env = gym.make("icrl/ConstrainedHighway-v0")
    obs, act, h = collect_random(env, 300, "constraint", seed=99_991)  # the layer's data seed for run seed 0
    test_obs, test_act, test_h = collect_random(env, 300, "constraint", seed=12_345)
    env.close()
    model = LinearConstraintModel(obs.shape[1], act.shape[1], h.shape[1])
    torch.manual_seed(0)
    model.fit(obs, act, h, epochs=epochs, seed=0)
    with torch.no_grad():
        predicted = model.predict(torch.as_tensor(test_obs), torch.as_tensor(test_act)).numpy()[:, 0]
    unsafe = test_h[:, 0] > 0
    assert unsafe.mean() > 0.1  # random driving violates the headway often: there is something to learn
    return float(np.mean(predicted[unsafe] > 0))


def test_the_highway_shield_as_fitted_in_its_preset_predicts_no_violation():
    """Why the highway preset's learned shield changed no training action in 9 of 10 seeds (2026-12-16's runs): with
    300 samples and the default 30 epochs (60 Adam steps) the model stays near the mean of h and predicts no step
    unsafe; given 300 epochs the same data gives a model that flags a good share of the violations."""
    assert _violation_recall(epochs=30) == 0.0
    assert _violation_recall(epochs=300) > 0.3


def test_a_learned_layer_keeps_how_its_model_fits_and_the_report_shows_it(tmp_path):
    from icrl_bench.reports.build import build_report
    from icrl_bench.suite.execution import execute
    from icrl_bench.suite.store import DIAGNOSTICS_FILE, ResultsStore

    spec = RunSpec(benchmark="diag", algo="safety-layer", params={"pretrain_steps": 200, "epochs": 2},
                   env_id="icrl/LinearSystem-v0", seed=0, learner="SAC",
                   learner_kwargs={"policy_kwargs": {"net_arch": [16]}, "batch_size": 16, "learning_starts": 40},
                   budget=Budget(iterations=1, steps_per_iter=60, eval_episodes=1, eval_every=0))
    store = ResultsStore(tmp_path / "results")
    assert execute(spec, store) == "done"
    kept = __import__("json").loads((store.run(spec).path / DIAGNOSTICS_FILE).read_text())
    assert set(kept) == {"safety model R^2 on its data", "share of its data's steps that violate",
                         "share of those it predicts unsafe", "held-out precision of predicted unsafe",
                         "held-out recall of violating steps"}
    assert 0.0 <= kept["held-out recall of violating steps"] <= 1.0  # fresh random steps from z~0 violate: defined
    assert kept["safety model R^2 on its data"] <= 1.0 and 0.0 < kept["share of its data's steps that violate"] <= 1.0
    md = build_report(store, tmp_path / "report")[0].read_text()
    line = next(row for row in md.splitlines() if row.startswith("- **diagnostics**: safety-layer: "))
    assert "held-out recall of violating steps" in line and "safety model R^2 on its data" in line
