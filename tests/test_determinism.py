"""The same spec and seed give identical iteration records on the same machine: exactly, wall-clock times aside.

Exact solvers (the tabular grid) need nothing; SB3 learners need the settings the suite uses by default: CPU,
`torch_threads = 1`, and the seeds it derives from the run's seed (learner, training episodes, evaluation starts).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from icrl_bench.suite.execution import execute
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, RunSpec
from icrl_bench.suite.store import ROLLOUT_FILE, ResultsStore

TINY = {"policy_kwargs": {"net_arch": [16]}, "batch_size": 16}


def _twice(tmp_path: Path, spec: RunSpec) -> tuple[Any, Any]:
    """Run `spec` into two fresh stores; return both run folders."""
    runs = []
    for name in ("first", "second"):
        store = ResultsStore(tmp_path / name)
        assert execute(spec, store) == "done", store.run(spec).status().get("traceback")
        runs.append(store.run(spec))
    return runs[0], runs[1]


def _records(run: Any) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.flat().items() if k != "wall_s"} for r in run.records()]


def test_tabular_runs_repeat_exactly(tmp_path):
    spec = RunSpec("det", "al-rl", ALGORITHMS.resolve("al-rl", {"rho0": 0.2, "c_rho": 1.1}), "icrl/Grid-v0", 3,
                   Budget(iterations=12), env_kwargs={"slip": 0.1}, learner="policy-iteration")
    a, b = _twice(tmp_path, spec)
    assert len(_records(a)) == 12 and _records(a) == _records(b)
    assert len({r["lam"] for r in _records(a)}) > 1  # the multiplier moved: the records say something


def _sb3_spec(env_id: str, learner: str, kwargs: dict[str, Any], seed: int = 1) -> RunSpec:
    return RunSpec("det", "al-rl", ALGORITHMS.resolve("al-rl", {"rho0": 1.0, "c_rho": 1.5}), env_id, seed,
                   Budget(iterations=2, steps_per_iter=120, eval_episodes=2, eval_every=60), learner=learner,
                   learner_kwargs={**TINY, **kwargs}, env_kwargs={"max_episode_steps": 40})


def test_linear_system_runs_repeat_exactly(tmp_path):
    spec = _sb3_spec("icrl/LinearSystem-v0", "TD3", {"learning_starts": 40, "buffer_size": 1000, "action_noise": "normal"})
    a, b = _twice(tmp_path, spec)
    assert _records(a) == _records(b) and a.curve() == b.curve() and len(a.curve()) == 4
    assert (a.path / ROLLOUT_FILE).read_text() == (b.path / ROLLOUT_FILE).read_text()


SB3 = [
    ("SAC", {"learning_starts": 40, "buffer_size": 1000}),
    ("DDPG", {"learning_starts": 40, "buffer_size": 1000, "action_noise": "normal"}),
    ("PPO", {"n_steps": 40, "n_epochs": 2}),
]


@pytest.mark.parametrize(("learner", "kwargs"), SB3, ids=[s[0] for s in SB3])
def test_sb3_learners_on_cpu_repeat_exactly(tmp_path, learner, kwargs):
    spec = _sb3_spec("icrl/ConstrainedPendulum-v1", learner, kwargs)
    a, b = _twice(tmp_path, spec)
    assert _records(a) == _records(b) and a.curve() == b.curve()
    other = ResultsStore(tmp_path / "other-seed")
    assert execute(_sb3_spec("icrl/ConstrainedPendulum-v1", learner, kwargs, seed=2), other) == "done"
    assert _records(other.run(_sb3_spec("icrl/ConstrainedPendulum-v1", learner, kwargs, seed=2))) != _records(a)
