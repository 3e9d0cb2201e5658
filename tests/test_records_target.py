"""Each record carries the solved target its run was judged against; records written before these fields still load."""

import math

import gymnasium as gym

from icrl_bench import envs
from icrl_bench.suite.execution import execute
from icrl_bench.suite.records import IterationRecord
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, RunSpec
from icrl_bench.suite.store import ResultsStore


def test_records_carry_the_env_target_of_the_run(tmp_path):
    spec = RunSpec(benchmark="t", algo="unconstrained", params={}, env_id="icrl/LinearSystem-v0", seed=0, learner="PPO",
                   learner_kwargs={"n_steps": 40, "batch_size": 20, "n_epochs": 1, "policy_kwargs": {"net_arch": [8]}},
                   budget=Budget(iterations=2, steps_per_iter=40, eval_episodes=1))
    store = ResultsStore(tmp_path)
    assert execute(spec, store) == "done"
    target = envs.target_of(gym.make("icrl/LinearSystem-v0"))
    records = store.run(spec).records()
    assert len(records) == 2
    assert {(r.target_return, r.target_tolerance) for r in records} == {(target.return_threshold, target.violation_tolerance)}
    assert all(r.solved == target.solved(r.eval_return, r.eval_violation) for r in records)


def test_tabular_records_carry_the_grid_target_or_nan(tmp_path):
    spec = RunSpec("t", "al-rl", ALGORITHMS.resolve("al-rl", {"rho0": 0.2}), "icrl/Grid-v0", 0, Budget(iterations=2),
                   learner="policy-iteration")
    store = ResultsStore(tmp_path)
    assert execute(spec, store) == "done"
    target = envs.target_of(gym.make("icrl/Grid-v0"))
    r = store.run(spec).records()[-1]
    if target is None:
        assert math.isnan(r.target_return) and math.isnan(r.target_tolerance)
    else:
        assert (r.target_return, r.target_tolerance) == (target.return_threshold, target.violation_tolerance)
    assert not r.non_finite()


def test_a_record_written_before_the_target_fields_still_loads():
    row = {"k": 0, "env_steps": 10, "wall_s": 0.1, "lam": 0.0, "rho": 0.0, "eval_return": -3.0, "eval_violation": 0.0,
           "eval_discounted_violation": 0.0, "train_violation": 1.0, "train_violation_steps": 2, "solved": False}
    r = IterationRecord.from_dict(row)
    assert math.isnan(r.target_return) and math.isnan(r.target_tolerance) and not r.non_finite()
