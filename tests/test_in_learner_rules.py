"""Rules that move inside the inner learner (the per-rollout Lagrangian, PID-Lagrangian with `every`): their steps
against hand-computed values, the windows they see against the solver's own accounting, the pre-flight, and the
stored runs of `lagrangian` keeping their ids now that it has an `update_every` parameter."""

from __future__ import annotations

import gymnasium as gym
import pytest

from icrl_bench import envs  # noqa: F401
from icrl_bench.baselines.multipliers import Multipliers, TrainingCosts, update_every
from icrl_bench.baselines.pid_lagrangian import PIDMultipliers
from icrl_bench.baselines.sb3_solver import SB3Solver
from icrl_bench.baselines.solver import Evaluation
from icrl_bench.suite.checks import plan
from icrl_bench.suite.context import RunContext
from icrl_bench.suite.errors import SpecError
from icrl_bench.suite.execution import execute
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, Preset, RunSpec, load_preset
from icrl_bench.suite.store import ResultsStore

EVAL = Evaluation(ret=1.0, violation=5.0, discounted_violation=4.0)


def test_the_per_rollout_lagrangian_steps_inside_the_learner_and_not_between_iterations():
    rule = Multipliers(lam=-0.1, rho=2.0, c_rho=1.5, lr=0.5, dual_every=100)
    assert update_every(rule) == 100
    moved = rule.updated_in_learner(TrainingCosts(discounted_violation=0.4, violation=0.6, episodes=2))
    assert moved.lam == pytest.approx(-0.1 - 0.5 * 0.4)
    assert moved.rho == 2.0  # rho grows per outer iteration only
    after = moved.updated(EVAL)
    assert after.lam == moved.lam  # the evaluation no longer moves lam ...
    assert after.rho == pytest.approx(3.0)  # ... but rho still grows
    outer = Multipliers(lam=-0.1, lr=0.5)  # dual_every = 0: Algorithm 1's once-per-iteration step, as before
    assert update_every(outer) == 0
    assert outer.updated(EVAL).lam == pytest.approx(-0.1 - 0.5 * 4.0)
    assert update_every(Multipliers(dual_update=False, dual_every=100)) == 0  # a rule that never moves lam


def test_pid_with_every_moves_on_training_episodes_only():
    rule = PIDMultipliers(kp=1.0, ki=0.5, kd=2.0, every=50)
    assert rule.updated(EVAL) == rule
    first = rule.updated_in_learner(TrainingCosts(0.4, 1.0, 3))
    assert (first.integral, first.previous) == (0.4, 0.4)
    assert first.lam == pytest.approx(-(1.0 * 0.4 + 0.5 * 0.4 + 2.0 * 0.4))
    second = first.updated_in_learner(TrainingCosts(0.1, 0.2, 1))
    assert second.integral == pytest.approx(0.5)
    assert second.lam == pytest.approx(-(1.0 * 0.1 + 0.5 * 0.5 + 0.0))  # the derivative term only acts on a rise
    assert PIDMultipliers(kp=1.0, ki=0.5, kd=2.0).updated(EVAL).lam == pytest.approx(-(4.0 + 2.0 + 8.0))


def test_an_added_parameter_at_its_default_keeps_the_stored_runs_ids():
    assert ALGORITHMS.resolve("lagrangian", {"lam0": -0.5}) == {"lr": 0.01, "lam0": -0.5}
    assert ALGORITHMS.resolve("lagrangian", {"update_every": 200})["update_every"] == 200
    tabular = load_preset("tabular")
    spec = next(s for s in tabular.expand() if s.algo == "lagrangian" and s.params.get("lam0") == -0.5 and s.seed == 9)
    assert spec.run_id == "0094d727d0f2947c"  # the id this run had before the in-learner interval existed (results/tabular)
    assert spec.label == "lagrangian lam0=-0.5 lr=0.01"


class Recorder(Multipliers):
    """A per-rollout Lagrangian that also keeps every window it was shown (in a class list: `replace` makes a new
    instance at each step)."""

    seen: list[TrainingCosts] = []  # noqa: RUF012  (shared on purpose)

    def updated_in_learner(self, costs: TrainingCosts) -> Multipliers:
        self.seen.append(costs)
        return super().updated_in_learner(costs)


def _solver(tmp_path, learner: str, kwargs: dict, steps: int) -> SB3Solver:
    spec = RunSpec(benchmark="t", algo="lagrangian", params={}, env_id="icrl/LinearSystem-v0", seed=3, learner=learner,
                   learner_kwargs={"policy_kwargs": {"net_arch": [8]}, **kwargs},
                   budget=Budget(iterations=2, steps_per_iter=steps, eval_episodes=1))
    return SB3Solver(RunContext(spec, tmp_path / "ck"), gym.make(spec.env_id), safety_layer=False)


@pytest.mark.parametrize(("learner", "kwargs"), [("PPO", {"n_steps": 100, "n_epochs": 1, "batch_size": 50}),
                                                 ("SAC", {"learning_starts": 50, "batch_size": 16})])
def test_each_window_holds_exactly_the_training_episodes_that_ended_in_it(tmp_path, learner, kwargs):
    # the linear system's episodes are 50 steps and each iteration starts a fresh one: 200 steps, a window of 100,
    # so every window holds exactly two whole episodes and together they are all of the iteration's training steps
    solver = _solver(tmp_path, learner, kwargs, steps=200)
    Recorder.seen = []
    rule = Recorder(lam=0.0, lr=0.001, dual_every=100)
    for _ in range(2):
        before = solver.train_violation
        rule = solver.train(rule, 200)
        windows = Recorder.seen[-2:]
        assert [w.episodes for w in windows] == [2, 2]
        assert sum(w.violation * w.episodes for w in windows) == pytest.approx(solver.train_violation - before)
        assert all(0 < w.discounted_violation <= w.violation for w in windows)  # the untrained policy violates
    assert len(Recorder.seen) == 4
    expected = 0.0
    for w in Recorder.seen:
        expected = min(0.0, expected - 0.001 * w.discounted_violation)
    assert rule.lam == pytest.approx(expected) and rule.lam < 0
    assert solver.lam == rule.lam  # the surrogate the learner now trains on is the moved rule's
    if learner == "SAC":
        assert solver.model.replay_buffer.lam == rule.lam


def test_the_records_start_each_iteration_where_the_learner_left_lam(tmp_path):
    spec = RunSpec(benchmark="t", algo="lagrangian", params={"lr": 0.01, "update_every": 100}, env_id="icrl/LinearSystem-v0",
                   seed=0, learner="PPO", learner_kwargs={"policy_kwargs": {"net_arch": [8]}, "n_steps": 100,
                                                          "n_epochs": 1, "batch_size": 50},
                   budget=Budget(iterations=3, steps_per_iter=200, eval_episodes=2, eval_every=100))
    store = ResultsStore(tmp_path)
    assert execute(spec, store) == "done", store.run(spec).status().get("traceback")
    records, curve = [r.flat() for r in store.run(spec).records()], store.run(spec).curve()
    assert records[0]["lam"] == 0.0
    ends = {row["env_steps"]: row["lam"] for row in curve}  # curve rows log lam after the window's update
    for k in (1, 2):
        assert records[k]["lam"] == pytest.approx(ends[200 * k])  # not the evaluation-based step of Algorithm 1
        assert ends[200 * k - 100] != ends[200 * k]  # lam moved twice in each iteration, not once
    assert records[2]["lam"] < records[1]["lam"] < 0


def _preset(**algo: object) -> Preset:
    exp = {"env": "icrl/LinearSystem-v0", "learner": "PPO", "learner_kwargs": {"n_steps": 100, "batch_size": 50},
           "budget": {"iterations": 2, "steps_per_iter": 300}, "algo": [algo]}
    return Preset("p", "", (0,), (exp,))


def test_the_pre_flight_refuses_windows_that_do_not_divide_the_iteration():
    with pytest.raises(SpecError, match=r"every 200 training steps must divide budget.steps_per_iter = 300.*e.g. 150"):
        plan(_preset(name="lagrangian", params={"update_every": 200}))
    plan(_preset(name="lagrangian", params={"update_every": 150}))  # fits


def test_the_pre_flight_refuses_an_in_learner_rule_on_the_exact_solver():
    grid = {"env": "icrl/Grid-v0", "budget": {"iterations": 2},
            "algo": [{"name": "pid-lagrangian", "params": {"update_every": 10}}]}
    with pytest.raises(SpecError, match="needs a learner that samples training steps; `policy-iteration` takes none"):
        plan(Preset("g", "", (0,), (grid,)))


@pytest.mark.parametrize(("algo", "old"), [("lagrangian", "dual_every"), ("pid-lagrangian", "every")])
def test_the_in_learner_interval_has_one_name_and_the_old_ones_say_it(algo, old):
    assert "update_every" in ALGORITHMS.get(algo).defaults
    with pytest.raises(KeyError, match=f"`{algo}`: parameter `{old}` is now `update_every`"):
        ALGORITHMS.resolve(algo, {old: 100})
