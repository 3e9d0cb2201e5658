"""A run killed after its first outer iteration resumes from the checkpoint and ends with the same records."""

import gymnasium as gym
import pytest

from icrl_bench import envs  # noqa: F401
from icrl_bench.suite.execution import execute
from icrl_bench.suite.spec import Budget, RunSpec
from icrl_bench.suite.store import ResultsStore

TINY = {"policy_kwargs": {"net_arch": [16]}, "batch_size": 16}
CASES = [
    ("al-rl", {"rho0": 1.0, "c_rho": 1.5, "lr": 0.01}, "SAC", {**TINY, "learning_starts": 60, "buffer_size": 1000}),
    ("safety-layer", {"pretrain_steps": 40, "epochs": 2}, "DDPG", {**TINY, "learning_starts": 30, "action_noise": "normal"}),
    ("lagrangian", {"lr": 0.01}, "PPO", {**TINY, "n_steps": 40, "n_epochs": 2}),
    # in-learner rules: a dual step every 40 training steps, from the episodes that ended in the window
    ("lagrangian", {"lr": 0.5, "update_every": 40}, "PPO", {**TINY, "n_steps": 40, "n_epochs": 2}),
    ("pid-lagrangian", {"kp": 0.1, "ki": 0.05, "kd": 0.1, "update_every": 40}, "SAC",
     {**TINY, "learning_starts": 60, "buffer_size": 1000}),
]


class Killed(Exception):
    """Stands in for the process being killed mid-run."""


def _spec(algo: str, params: dict, learner: str, kwargs: dict) -> RunSpec:
    env_id = "icrl/ConstrainedPendulum-v1" if "icrl/ConstrainedPendulum-v1" in gym.registry else "icrl/LinearSystem-v0"
    if env_id not in gym.registry:
        pytest.skip("no continuous env registered yet")
    return RunSpec(benchmark="resume", algo=algo, params=params, env_id=env_id, seed=1, learner=learner,
                   learner_kwargs=kwargs, env_kwargs={"max_episode_steps": 40},
                   budget=Budget(iterations=3, steps_per_iter=80, eval_episodes=2, eval_every=40))


def _strip(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


IDS = [c[2] + "-" + c[0] + ("-in-learner" if {"update_every"} & set(c[1]) else "") for c in CASES]


@pytest.mark.parametrize(("algo", "params", "learner", "kwargs"), CASES, ids=IDS)
def test_resumed_run_matches_uninterrupted_run(tmp_path, algo, params, learner, kwargs):
    spec = _spec(algo, params, learner, kwargs)
    whole, broken = ResultsStore(tmp_path / "whole"), ResultsStore(tmp_path / "broken")
    assert execute(spec, whole) == "done"

    def kill_in_second_iteration(info: dict) -> None:
        if info["k"] == 1:
            raise Killed("killed during outer iteration 1")

    assert execute(spec, broken, progress=kill_in_second_iteration) == "failed"
    assert [r.k for r in broken.run(spec).records()] == [0]
    assert (broken.run(spec).checkpoint_dir / "outer.json").exists()
    assert execute(spec, broken) == "done"
    a, b = whole.run(spec), broken.run(spec)
    assert _strip([r.to_dict() for r in b.records()]) == _strip([r.to_dict() for r in a.records()])
    assert b.curve() == a.curve()
    assert len(a.curve()) == 6
