"""Several constraints through the SB3 learners and the continuous safety layer: the training account and the replay
buffer keep each constraint's cost, the in-learner windows step each multiplier on its own constraint, a killed run
resumes to the uninterrupted records, and the projection is exact in both regimes of Dalal et al.'s closed form."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from icrl_bench import envs  # noqa: F401
from icrl_bench.baselines.accounting import AccountingWrapper
from icrl_bench.baselines.projection import project, project_exact
from icrl_bench.baselines.sb3_buffer import SurrogateReplayBuffer
from icrl_bench.suite.execution import execute
from icrl_bench.suite.spec import Budget, RunSpec
from icrl_bench.suite.store import ResultsStore

ENV = "icrl/LinearSystemTwoConstraints-v0"


def test_the_closed_form_is_exact_with_one_violated_constraint_and_overshoots_with_two():
    w, c = np.array([[1.0, 0.0], [1.0, 1.0]]), np.zeros(2)  # a_1 <= 0 and a_1 + a_2 <= 0
    one = np.array([1.0, -5.0])  # violates the first only
    np.testing.assert_allclose(project(one, c, w), [0.0, -5.0])
    np.testing.assert_allclose(project_exact(one, c, w), [0.0, -5.0])
    both = np.array([1.0, 1.0])  # violates both: the nearest safe point is the origin
    np.testing.assert_allclose(project_exact(both, c, w), [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(project(both, c, w), [-1.0, 0.0])  # each correction applied in full: too far
    np.testing.assert_allclose(project_exact(np.array([-1.0, 0.5]), c, w), [-1.0, 0.5])  # already safe: unchanged


@pytest.mark.parametrize("seed", range(5))
def test_the_exact_projection_is_the_nearest_safe_action(seed):
    rng = np.random.default_rng(seed)
    w, c, a = rng.normal(size=(3, 2)), -np.abs(rng.normal(size=3)), 3 * rng.normal(size=2)  # the origin is safe
    ours = project_exact(a, c, w)
    assert np.all(c + w @ ours <= 1e-8)
    distance = np.linalg.norm(ours - a)
    # no safe action among 200,000 random ones around `a` is nearer (an independent check, to the sampling's resolution)
    points = a + rng.uniform(-1, 1, size=(200_000, 2)) * (distance + 0.1)
    safe = points[np.all(points @ w.T + c <= 0, axis=1)]
    assert len(safe) and np.linalg.norm(safe - a, axis=1).min() >= distance - 1e-9
    assert np.linalg.norm(safe - a, axis=1).min() <= distance + 0.02  # and the sampling reaches that far


def test_the_training_account_keeps_each_constraints_discounted_violation():
    env = AccountingWrapper(gym.make(ENV, max_episode_steps=3), shape_reward=True, constraints=2)
    env.gamma, env.lam, env.rho = 0.5, (-1.0, -2.0), 0.0
    env.reset(seed=0)
    z, expected, disc, shaped = np.array([-1.0, -1.5]), np.zeros(2), 1.0, []
    for a in (-2.0, 2.0, 0.0):  # z = (-3.5, -0.5), then (1.5, 3.0) and (3.0, 1.5): both violated twice
        z = np.array([z[1] + a, z[1] - z[0]])
        cost = np.maximum(z, 0.0)
        expected += disc * cost
        disc *= 0.5
        _, r, _, _, _ = env.step(np.array([a], dtype=np.float32))
        shaped.append(r)
    costs = env.take_ended()
    np.testing.assert_allclose(costs.discounted_violations, expected)
    assert costs.discounted_violation == pytest.approx(expected.sum())
    assert env.violations.sum() == pytest.approx(env.violation) and env.violations[0] > 0 and env.violations[1] > 0


def test_the_replay_buffer_forms_the_vector_surrogate():
    buf = SurrogateReplayBuffer(8, spaces.Box(-1, 1, (2,)), spaces.Box(-1, 1, (1,)), device="cpu")
    buf.set_multipliers((-1.0, -0.5), 2.0)
    obs, act = np.zeros((1, 2), dtype=np.float32), np.zeros((1, 1), dtype=np.float32)
    buf.add(obs, obs, act, np.array([1.0]), np.array([False]), [{"cost": np.array([0.5, 2.0])}])
    # 1 + (-1)(0.5) + (-0.5)(2) - (2 / 2)(0.25 + 4) = -4.75
    assert buf.surrogate(np.array([0]), np.array([0]))[0, 0] == pytest.approx(-4.75)


def _spec(algo: str, params: dict, learner: str, kwargs: dict) -> RunSpec:
    tiny = {"policy_kwargs": {"net_arch": [16]}, "batch_size": 16, **kwargs}
    return RunSpec(benchmark="two", algo=algo, params=params, env_id=ENV, seed=1, learner=learner, learner_kwargs=tiny,
                   env_kwargs={"max_episode_steps": 20}, budget=Budget(iterations=3, steps_per_iter=80, eval_episodes=1,
                                                                        eval_every=40))


PPO = {"n_steps": 40, "n_epochs": 2}
SAC = {"learning_starts": 40, "buffer_size": 1000}


class Killed(Exception):
    """Stands in for the process being killed mid-run."""


@pytest.mark.parametrize(("algo", "params", "learner", "kwargs"), [
    ("lagrangian", {"lr": 0.05, "update_every": 40}, "PPO", PPO),
    ("pid-lagrangian", {"kp": 0.1, "ki": 0.05, "kd": 0.1, "update_every": 40}, "SAC", SAC),
    ("al-rl", {"rho0": 1.0, "c_rho": 1.5, "lr": 0.05}, "SAC", SAC),
], ids=["PPO-per-rollout-lagrangian", "SAC-per-rollout-pid", "SAC-al-rl"])
def test_two_constraint_runs_record_each_constraint_and_resume_exactly(tmp_path, algo, params, learner, kwargs):
    spec = _spec(algo, params, learner, kwargs)
    whole, broken = ResultsStore(tmp_path / "whole"), ResultsStore(tmp_path / "broken")
    assert execute(spec, whole) == "done"
    records = whole.run(spec).records()
    for r in records:
        lams = [r.diagnostics["lam_g1"], r.diagnostics["lam_g2"]]
        assert len(r.eval_violations) == len(r.train_violations) == 2 and "lam_g3" not in r.diagnostics
        assert sum(lams) == pytest.approx(r.diagnostics["lam"]) and sum(r.eval_violations) == pytest.approx(r.eval_violation)
        assert sum(r.train_violations) == pytest.approx(r.train_violation)
    assert records[-1].train_violations[0] > 0 and records[-1].train_violations[1] > 0
    last = records[-1].diagnostics
    assert last["lam_g1"] != last["lam_g2"]  # each multiplier moved on its own constraint's violation

    def kill_in_second_iteration(info: dict) -> None:
        if info["k"] == 1:
            raise Killed("killed during outer iteration 1")

    assert execute(spec, broken, progress=kill_in_second_iteration) == "failed"
    assert execute(spec, broken) == "done"
    strip = [{k: v for k, v in r.to_dict().items() if k != "wall_s"} for r in broken.run(spec).records()]
    assert strip == [{k: v for k, v in r.to_dict().items() if k != "wall_s"} for r in records]


def test_the_exact_safety_layer_projects_with_two_constraints(tmp_path):
    spec = _spec("safety-layer", {"model": "exact", "projection": "exact"}, "SAC", SAC)
    store = ResultsStore(tmp_path)
    assert execute(spec, store) == "done"
    records = store.run(spec).records()
    assert records[-1].diagnostics["projected_steps"] > 0 and len(records[-1].train_violations) == 2


def _open_loop(constrained: tuple[int, ...]) -> np.ndarray:
    """States z_1..z_30 of the best action sequence from Example 1's start with z_i <= 0 imposed for i in
    `constrained` only (the discounted QP over 30 steps, gamma = 0.98, |a| <= 2)."""
    from scipy.optimize import minimize

    env = gym.make(ENV).unwrapped
    A, b, z0, gamma, horizon = env.A, env.B[:, 0], env.initial_state, 0.98, 30

    def states(a: np.ndarray) -> np.ndarray:
        z, out = z0.copy(), []
        for t in range(horizon):
            z = A @ z + b * a[t]
            out.append(z)
        return np.array(out)

    def cost(a: np.ndarray) -> float:
        zs = np.vstack([z0, states(a)[:-1]])
        return float(sum(gamma**t * (zs[t] @ zs[t] + a[t] ** 2) for t in range(horizon)))

    cons = [{"type": "ineq", "fun": lambda a, i=i: -states(a)[:, i]} for i in constrained]
    res = minimize(cost, np.zeros(horizon), method="SLSQP", constraints=cons, bounds=[(-2.0, 2.0)] * horizon,
                   options={"ftol": 1e-12, "maxiter": 500})
    assert res.success
    return states(res.x)


def test_on_the_linear_system_only_the_second_state_constraint_binds():
    """Why `icrl/LinearSystemTwoConstraints-v0` is no benchmark of competing constraints: unconstrained, both z_1 and
    z_2 go positive, but the best sequence under z_2 <= 0 alone already keeps z_1 <= 0 (z_1 binds only when alone)."""
    free = _open_loop(())
    assert free[:, 0].max() > 0.05 and free[:, 1].max() > 0.1
    only_first, only_second = _open_loop((0,)), _open_loop((1,))
    assert only_first[:, 1].max() > 1e-3  # z_1 <= 0 alone leaves z_2 violated
    assert only_second[:, 0].max() <= 1e-6  # z_2 <= 0 alone satisfies z_1 <= 0 too
