"""The store as frames: one configuration = the spec less its seed; labels name whatever varies; export columns."""

import math

import pytest

from icrl_bench.reports.leaderboard import leaderboard
from icrl_bench.suite.execution import execute
from icrl_bench.suite.records import IterationRecord
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, RunSpec
from icrl_bench.suite.store import ResultsStore
from icrl_bench.suite.tables import config_id, iterations_frame, runs_frame


def test_config_labels_show_whatever_varies_and_nothing_else(tmp_path):
    store = ResultsStore(tmp_path)
    specs = [
        RunSpec("b", "al-rl", ALGORITHMS.resolve("al-rl", {"rho0": r}), "icrl/Grid-v0", 0, Budget(2),
                learner="policy-iteration") for r in (0.5, 1.0)
    ] + [
        RunSpec("b", "safety-layer", {}, "icrl/Grid-v0", 0, Budget(2), env_kwargs=kw,
                learner="policy-iteration") for kw in ({}, {"slip": 0.1})
    ]
    for spec in specs:
        assert execute(spec, store) == "done"
    runs = runs_frame(store)
    assert sorted(runs.config) == ["al-rl rho0=0.5", "al-rl rho0=1", "safety-layer env.slip=0.1",  # c_rho = 1 in both
                                   "safety-layer env.slip=default"]
    assert "c_rho" not in runs and set(runs["params.c_rho"].dropna()) == {1.0}  # AL-RL's parameter, as any other's
    assert "rho0" not in runs and list(runs.sort_values("config")["diagnostic: rho"]) == [0.5, 1.0, 0.0, 0.0]  # the rule's own
    iters = iterations_frame(store)
    assert len(iters) == 8 and set(iters.config) == set(runs.config)


def _write(store: ResultsStore, spec: RunSpec) -> None:
    """A finished run with two solved iterations (hand-made records, no training)."""
    run = store.run(spec)
    run.write_spec(spec)
    run.write_records([IterationRecord(k=k, env_steps=100 * (k + 1), wall_s=0.1, eval_return=1.0,
                                       eval_violation=0.0, eval_discounted_violation=0.0, train_violation=0.0,
                                       train_violation_steps=0, solved=True, target_return=0.0, target_tolerance=0.0)
                       for k in range(spec.budget.iterations)])
    run.write_status({"status": "done", "wall_s": 0.2})


BASE = {"benchmark": "mine", "algo": "lagrangian", "params": {"lr": 0.01}, "env_id": "icrl/LinearSystem-v0",
        "budget": Budget(3, 100), "learner": "PPO"}


@pytest.mark.parametrize(("change", "labels"), [
    ({"learner": "A2C"}, {"lagrangian learner=PPO", "lagrangian learner=A2C"}),
    ({"env_kwargs": {"limit": -1.0}}, {"lagrangian env.limit=0.5", "lagrangian env.limit=-1"}),
    ({"budget": Budget(20, 100)}, {"lagrangian K=3", "lagrangian K=20"}),
    ({"learner_kwargs": {"learning_rate": 0.001}}, {"lagrangian learning_rate=default", "lagrangian learning_rate=0.001"}),
])
def test_runs_that_differ_in_one_spec_field_are_separate_rows_with_distinct_labels(tmp_path, change, labels):
    store = ResultsStore(tmp_path)
    first = RunSpec(**{**BASE, "env_kwargs": {"limit": 0.5}} if "env_kwargs" in change else BASE, seed=0)
    other = RunSpec(**{**BASE, **change}, seed=0)
    for spec in (first, other, RunSpec(**{**BASE, **change}, seed=1)):
        _write(store, spec)
    runs = runs_frame(store)
    assert runs.config_id.nunique() == 2 and set(runs.config) == labels
    assert config_id(other) == config_id(RunSpec(**{**BASE, **change}, seed=1))  # the seed is not part of it
    board = leaderboard(runs, reps=50)
    assert len(board) == 2 and set(board.config) == labels
    assert sorted(board.seeds) == [1, 2]  # nothing pooled


def test_flattened_spec_columns_are_nan_only_where_a_field_does_not_apply(tmp_path):
    store = ResultsStore(tmp_path)
    al = RunSpec("b", "al-rl", ALGORITHMS.resolve("al-rl", {"rho0": 2.0}), "icrl/Grid-v0", 0, Budget(2),
                 learner="policy-iteration")
    rs = RunSpec("b", "reward-shaping", ALGORITHMS.resolve("reward-shaping", {"c": 5.0}), "icrl/Grid-v0", 0, Budget(3),
                 env_kwargs={"slip": 0.1}, learner="policy-iteration")
    for spec in (al, rs):
        _write(store, spec)
    for frame in (runs_frame(store), iterations_frame(store)):
        by = frame.drop_duplicates("run_id").set_index("algo")
        assert by.at["al-rl", "params.c_rho"] == 1.0 and math.isnan(by.at["reward-shaping", "params.c_rho"])  # no such one
        assert by.at["al-rl", "params.rho0"] == 2.0 and math.isnan(by.at["reward-shaping", "params.rho0"])
        assert by.at["reward-shaping", "params.c"] == 5.0 and math.isnan(by.at["al-rl", "params.c"])
        assert by.at["reward-shaping", "env_kwargs.slip"] == 0.1 and math.isnan(by.at["al-rl", "env_kwargs.slip"])
        assert list(by.budget_iterations) == [2, 3] and "budget_steps_per_iter" in by and "budget_eval_episodes" in by
        assert by.at["al-rl", "config_id"] == config_id(al)


def test_a_second_learner_s_own_options_and_budget_are_said_by_its_name_only(tmp_path):
    store = ResultsStore(tmp_path)
    ppo = [RunSpec(**{**BASE, "learner_kwargs": {"n_steps": 100}, "params": {"lr": lr}}, seed=0) for lr in (0.01, 0.1)]
    jax = RunSpec(**{**BASE, "learner": "rejax:PPO", "learner_kwargs": {"num_envs": 10}, "budget": Budget(10, 100)}, seed=0)
    for spec in (*ppo, jax):
        _write(store, spec)
    assert set(runs_frame(store).config) == {"lagrangian lr=0.01 learner=PPO", "lagrangian lr=0.1 learner=PPO",
                                             "lagrangian learner=rejax:PPO"}
