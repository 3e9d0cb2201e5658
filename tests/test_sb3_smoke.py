"""Every built-in algorithm on every continuous env with a tiny SB3 learner: 120 steps each."""

import gymnasium as gym
import pytest

from icrl_bench import envs  # noqa: F401
from icrl_bench.suite.execution import execute
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, RunSpec
from icrl_bench.suite.store import ResultsStore

STEPS = 60
TINY = {"policy_kwargs": {"net_arch": [16]}, "batch_size": 10}
OFF_POLICY = {**TINY, "learning_starts": 30, "buffer_size": 1000, "train_freq": 1}
# env id -> (learner, learner kwargs): the paper's learner where it has one
CASES = {
    "icrl/LinearSystem-v0": ("TD3", OFF_POLICY),
    "icrl/ConstrainedPendulum-v1": ("DDPG", {**OFF_POLICY, "action_noise": "normal"}),
    "icrl/ConstrainedHalfCheetah-v0": ("SAC", OFF_POLICY),
    "icrl/ConstrainedHighway-v0": ("DQN", OFF_POLICY),
}
PARAMS = {"al-rl": {"rho0": 1.0, "c_rho": 1.5}, "reward-shaping": {"c": 1.0},
          "safety-layer": {"pretrain_steps": 30, "epochs": 2}}
"""Non-default parameters where the defaults would not exercise the method (every other algorithm runs on its defaults)."""


BUILTIN = [spec.name for spec in ALGORITHMS if spec.factory.__module__.startswith("icrl_bench.baselines.")]
"""Every algorithm the suite ships (test modules register throwaway ones of their own)."""


def test_the_builtin_algorithms_are_all_here():
    assert {"al-rl", "lagrangian", "reward-shaping", "safety-layer", "unconstrained"} <= set(BUILTIN)


@pytest.mark.parametrize("algo", BUILTIN)
@pytest.mark.parametrize("env_id", sorted(CASES))
def test_algorithm_runs_on_continuous_env(tmp_path, env_id, algo):
    if env_id not in gym.registry:
        pytest.skip(f"{env_id} is not registered")
    learner, kwargs = CASES[env_id]
    env_kwargs = {"max_episode_steps": 40}
    spec = RunSpec(benchmark="smoke", algo=algo, params=ALGORITHMS.resolve(algo, PARAMS.get(algo, {})), env_id=env_id, seed=0,
                   budget=Budget(iterations=2, steps_per_iter=STEPS, eval_episodes=1, eval_every=STEPS), learner=learner,
                   learner_kwargs=kwargs, env_kwargs=env_kwargs)
    store = ResultsStore(tmp_path)
    assert execute(spec, store) == "done", store.run(spec).status().get("traceback")
    records = store.run(spec).records()
    assert [r.env_steps for r in records] == [STEPS, 2 * STEPS]
    assert all(r.train_violation_steps <= r.env_steps for r in records)
    assert [r["env_steps"] for r in store.run(spec).curve()] == [STEPS, 2 * STEPS]
    rollout = (store.run(spec).path / "rollout.jsonl").read_text().splitlines()
    assert 0 < len(rollout) <= 40


@pytest.mark.parametrize("fail", [False, True], ids=["done", "failed"])
def test_a_run_closes_its_solver_and_with_it_the_evaluation_envs(tmp_path, monkeypatch, fail):
    from icrl_bench.baselines.sb3_solver import SB3Solver

    closed: list[int] = []
    original = SB3Solver.close

    def close(self: SB3Solver) -> None:
        closed.append(len(self.eval_envs))
        original(self)

    monkeypatch.setattr(SB3Solver, "close", close)
    learner, kwargs = CASES["icrl/LinearSystem-v0"]
    spec = RunSpec(benchmark="smoke", algo="lagrangian", params=ALGORITHMS.resolve("lagrangian", {}),
                   env_id="icrl/LinearSystem-v0", seed=0, learner=learner, learner_kwargs=kwargs,
                   budget=Budget(iterations=2, steps_per_iter=STEPS, eval_episodes=2, eval_every=STEPS))

    def progress(info: dict) -> None:
        if fail:
            raise RuntimeError("stop here")

    assert execute(spec, ResultsStore(tmp_path), progress=progress) == ("failed" if fail else "done")
    assert closed == [2]
