"""SBX (JAX) learners as inner solvers: found by name, repeatable, resumable, and trained on the surrogate reward."""

from __future__ import annotations

import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from icrl_bench import envs  # noqa: F401
from icrl_bench.baselines.learners import jax_environment, learner_class, learner_names, sbx_installed
from icrl_bench.baselines.multipliers import Multipliers, surrogate
from icrl_bench.baselines.sb3_solver import SB3Solver
from icrl_bench.suite.context import RunContext
from icrl_bench.suite.execution import execute
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, RunSpec
from icrl_bench.suite.store import ResultsStore

pytestmark = pytest.mark.skipif(not sbx_installed(), reason="the SBX learners need the `jax` extra")

PENDULUM, LINEAR = "icrl/ConstrainedPendulum-v1", "icrl/LinearSystem-v0"
TINY = {"policy_kwargs": {"net_arch": [16]}, "batch_size": 16}
KWARGS = {"sbx:SAC": {**TINY, "learning_starts": 40, "buffer_size": 1000}, "sbx:PPO": {**TINY, "n_steps": 40, "n_epochs": 2}}
CASES = [(learner, env_id) for learner in KWARGS for env_id in (PENDULUM, LINEAR)]


def _spec(learner: str, env_id: str, algo: str = "al-rl", params: dict | None = None, seed: int = 1,
          iterations: int = 2, kwargs: dict | None = None) -> RunSpec:
    params = {"rho0": 1.0, "c_rho": 1.5} if params is None and algo == "al-rl" else params or {}
    return RunSpec("sbx", algo, ALGORITHMS.resolve(algo, params), env_id, seed,
                   Budget(iterations=iterations, steps_per_iter=120, eval_episodes=2, eval_every=60), learner=learner,
                   learner_kwargs=KWARGS[learner] if kwargs is None else kwargs, env_kwargs={"max_episode_steps": 40})


def _records(store: ResultsStore, spec: RunSpec) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.to_dict().items() if k != "wall_s"} for r in store.run(spec).records()]


def _run(root: Path, spec: RunSpec) -> ResultsStore:
    store = ResultsStore(root)
    assert execute(spec, store) == "done", store.run(spec).status().get("traceback")
    return store


def test_sbx_learners_are_listed_and_found_by_name():
    names = learner_names()
    assert {"sbx:SAC", "sbx:PPO", "sbx:TD3", "sbx:DDPG", "sbx:TQC", "sbx:CrossQ", "sbx:DQN"} <= set(names) and "SAC" in names
    assert learner_class("sbx:sac").__module__.startswith("sbx") and learner_class("SAC").__module__.startswith("stable")
    with pytest.raises(KeyError, match="Did you mean `sbx:SAC`"):
        learner_class("sbx:SACC")


def test_activation_names_become_flax_functions_for_sbx():
    import flax.linen
    from torch import nn

    from icrl_bench.baselines.learners import learner_setup

    box = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    tanh = {"policy_kwargs": {"activation_fn": "tanh"}}
    assert learner_setup("sbx:SAC", tanh, box)[2]["policy_kwargs"]["activation_fn"] is flax.linen.tanh
    assert learner_setup("SAC", tanh, box)[2]["policy_kwargs"]["activation_fn"] is nn.Tanh
    with pytest.raises(TypeError, match="sbx:DQN"):  # SBX's SAC cannot act in a Discrete space; the message names who can
        learner_setup("sbx:SAC", {}, gym.spaces.Discrete(3))


@pytest.mark.parametrize(("learner", "env_id"), CASES)
def test_sbx_runs_repeat_exactly(tmp_path, learner, env_id):
    spec = _spec(learner, env_id)
    a, b = _run(tmp_path / "a", spec), _run(tmp_path / "b", spec)
    assert len(_records(a, spec)) == 2 and _records(a, spec) == _records(b, spec)
    assert a.run(spec).curve() == b.run(spec).curve() and len(a.run(spec).curve()) == 4
    other = _spec(learner, env_id, seed=2)
    assert _records(_run(tmp_path / "c", other), other) != _records(a, spec)  # the seed matters: equality says something


class Killed(Exception):
    """Stands in for the process being killed mid-run."""


@pytest.mark.parametrize(("learner", "env_id"), CASES)
def test_resumed_sbx_run_matches_uninterrupted_run(tmp_path, learner, env_id):
    spec = _spec(learner, env_id, iterations=3)
    whole = _run(tmp_path / "whole", spec)

    def kill_in_second_iteration(info: dict) -> None:
        if info["k"] == 1:
            raise Killed("killed during outer iteration 1")

    broken = ResultsStore(tmp_path / "broken")
    assert execute(spec, broken, progress=kill_in_second_iteration) == "failed"
    assert [r.k for r in broken.run(spec).records()] == [0]
    assert execute(spec, broken) == "done"
    assert _records(broken, spec) == _records(whole, spec) and broken.run(spec).curve() == whole.run(spec).curve()


def _registered() -> list[str]:
    """Every registered algorithm but the deliberately faulty ones that test modules register."""
    return [n for n in ALGORITHMS.names() if not ALGORITHMS.get(n).factory.__module__.rpartition(".")[2].startswith("test_")]


@pytest.mark.parametrize("algo", _registered())
def test_every_algorithm_trains_an_sbx_learner(tmp_path, algo):
    params = {"pretrain_steps": 40, "epochs": 2} if algo == "safety-layer" else None
    spec = _spec("sbx:SAC", LINEAR, algo=algo, params=params, kwargs=KWARGS["sbx:SAC"])
    store = _run(tmp_path, spec)
    records = store.run(spec).records()
    assert [r.k for r in records] == [0, 1] and [r.env_steps for r in records] == [120, 240]
    assert all(not r.non_finite() and r.train_violation >= 0 for r in records)
    assert all(r.diagnostics.get("lam", 0.0) <= 0 and r.diagnostics.get("rho", 0.0) >= 0 for r in records)  # where kept
    assert math.isfinite(records[-1].eval_return)


def test_surrogate_reaches_sbx_training(tmp_path):
    spec = _spec("sbx:SAC", LINEAR, algo="reward-shaping", params={"c": 50.0})
    solver = SB3Solver(RunContext(spec=spec, checkpoint_dir=tmp_path), gym.make(LINEAR, max_episode_steps=40), False)
    seen: list[np.ndarray] = []
    buffer, train = solver.model.replay_buffer, solver.model._train
    sample = buffer.sample

    def spy_sample(*args: Any, **kwargs: Any) -> Any:
        data = sample(*args, **kwargs)
        spy_sample.last = data
        return data

    def spy_train(*args: Any) -> Any:
        seen.append(np.asarray(args[3].rewards))  # the ReplayBufferSamplesNp that SBX's jitted update trains on
        return train(*args)

    buffer.sample, solver.model._train = spy_sample, spy_train
    solver.train(Multipliers(lam=-50.0, rho=0.0, dual_update=False), 120)
    assert seen, "SBX never trained"
    rewards = seen[-1]
    np.testing.assert_array_equal(rewards, spy_sample.last.rewards.numpy().ravel())
    stored, costs = buffer.rewards[: buffer.pos, 0], buffer.costs[: buffer.pos, 0]
    shaped = surrogate(stored, costs, -50.0, 0.0).astype(np.float32)
    assert np.isin(rewards, shaped).all()  # every reward SBX trained on is a stored transition's surrogate ...
    assert not np.isin(rewards, stored).all() and rewards.min() < stored.min() - 1.0  # ... not its raw reward
    assert solver.train_violation == pytest.approx(float(costs.sum()), rel=1e-5) and (costs > 0).any()


def test_batched_evaluation_predicts_a_batch(tmp_path):
    spec = _spec("sbx:SAC", PENDULUM)
    solver = SB3Solver(RunContext(spec=spec, checkpoint_dir=tmp_path), gym.make(PENDULUM, max_episode_steps=40), False)
    obs = np.stack([e.reset(seed=i)[0] for i, e in enumerate(solver.eval_envs)])
    actions, _ = solver.model.predict(obs, deterministic=True)
    assert actions.shape == (len(obs), *solver.eval_envs[0].action_space.shape)
    singles = [solver.model.predict(o, deterministic=True)[0] for o in obs]
    np.testing.assert_allclose(actions, np.stack(singles), rtol=1e-6)


_REDUCTIONS = """
import hashlib, jax, jax.numpy as jnp, numpy as np
a = jax.random.normal(jax.random.PRNGKey(0), (512, 256)); b = jax.random.normal(jax.random.PRNGKey(1), (256, 256))
print(hashlib.md5(np.asarray(jnp.mean(a, axis=0)).tobytes() + np.asarray(jnp.var(a @ b, axis=0)).tobytes()).hexdigest())
"""


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two cores to compare with one")
def test_jax_floats_do_not_depend_on_the_cores_a_process_may_use():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    jax_environment(env)
    one_core = f"import os; os.sched_setaffinity(0, {{min(os.sched_getaffinity(0))}})\n{_REDUCTIONS}"
    digests = [subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout
               for code in (_REDUCTIONS, one_core)]
    assert digests[0] == digests[1] and len(digests[0].strip()) == 32


def test_process_executor_gives_the_serial_sbx_records(tmp_path):
    from icrl_bench.suite.runner import run_benchmark

    specs = [_spec("sbx:SAC", LINEAR, seed=seed) for seed in (1, 2)]
    serial, process = ResultsStore(tmp_path / "serial"), ResultsStore(tmp_path / "process")
    assert run_benchmark(specs, serial, quiet=True).done == 2
    assert run_benchmark(specs, process, quiet=True, executor="process", workers=2).done == 2
    assert [_records(process, s) for s in specs] == [_records(serial, s) for s in specs]


def test_list_names_the_sbx_learners(capsys):
    from icrl_bench.suite.cli import main

    assert main(["list"]) == 0
    listing = capsys.readouterr().out.split("learners")[1].split("presets:")[0]
    assert "sbx:SAC" in listing and "sbx:PPO" in listing and "TD3" in listing
