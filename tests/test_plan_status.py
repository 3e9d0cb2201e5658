"""`icrl-bench plan` (runs by configuration, what the store has, a time estimate from its measured rates) and
`icrl-bench status` (run states per benchmark with each failure's reason), against stores with known contents."""

from __future__ import annotations

import statistics
from pathlib import Path

import pytest
from conftest import TINY_PRESET

from icrl_bench.suite.checks import plan
from icrl_bench.suite.cli import main
from icrl_bench.suite.execution import record_failure
from icrl_bench.suite.executors import estimated_cost
from icrl_bench.suite.forecast import forecast
from icrl_bench.suite.spec import load_preset
from icrl_bench.suite.store import ResultsStore


def _tiny(tmp_path: Path, seeds: int) -> Path:
    path = tmp_path / "tiny.toml"  # the benchmark of the `finished` store, with more seeds
    path.write_text(TINY_PRESET.replace("seeds = 1", f"seeds = {seeds}"))
    return path


def test_plan_shows_each_configuration_with_its_runs_in_the_store_and_estimates_the_rest(tmp_path, finished, capsys):
    preset = load_preset(str(_tiny(tmp_path, 3)))
    specs = plan(preset).specs
    store = ResultsStore(finished)
    done = [run for run in store.runs() if run.status()["status"] == "done"]
    rate = statistics.median(float(r.status()["wall_s"]) / estimated_cost(r.spec()) for r in done)
    todo = [s for s in specs if store.run(s).state() != "done"]
    fc = forecast(specs, store, slots=2)
    assert fc.to_run == len(todo) == 4 and fc.measured_from == 2
    assert fc.seconds == pytest.approx(rate * sum(map(estimated_cost, todo)) / 2)

    assert main(["plan", str(tmp_path / "tiny.toml"), "--results", str(finished), "--executor", "process", "--workers",
                 "2"]) == 0
    out = capsys.readouterr().out
    assert "icrl/Grid-v0\n  lagrangian " in out and "3 runs  (done 1, new 2)" in out
    assert "tiny: 6 runs (2 configurations x 3 seeds), 2 done in the store, 4 to run: ~0 s on 2 workers" in out


def test_plan_says_when_the_store_measures_nothing_like_the_runs(tmp_path, capsys):
    assert main(["plan", str(_tiny(tmp_path, 2)), "--results", str(tmp_path / "empty")]) == 0
    assert "4 to run: no estimate (no done run of this store has the env and learner of icrl/Grid-v0 with " \
           "policy-iteration)" in capsys.readouterr().out


def test_a_long_run_prints_the_plan_line_first(tmp_path, capsys):
    assert main(["run", str(_tiny(tmp_path, 10)), "--results", str(tmp_path / "results"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert err.startswith("tiny: 20 runs (2 configurations x 10 seeds), 0 done in the store, 20 to run: no estimate")


def test_status_counts_done_failed_and_stale_runs_with_each_failure_reason(tmp_path, finished, capsys):
    specs = plan(load_preset(str(_tiny(tmp_path, 3)))).specs
    store = ResultsStore(finished)
    new = [s for s in specs if store.run(s).state() == "new"]
    assert record_failure(new[0], store, "ValueError: deliberate", "trace")
    stale = store.run(new[1])
    stale.write_spec(new[1])
    stale.write_status({"status": "running", "pid": 999999})  # no process holds its lock
    assert main(["status", str(finished)]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == "tiny: 4 runs: done 2, stale 1, failed 1"
    assert f"  FAILED {new[0].label} on icrl/Grid-v0 seed={new[0].seed} ({store.run(new[0]).path}): ValueError: " \
           "deliberate" in out
    assert "stale: marked running, but no process holds the run" in out


def test_status_of_a_missing_store_is_an_error(tmp_path, capsys):
    assert main(["status", str(tmp_path / "nope")]) == 2
    assert "icrl-bench: error: results store" in capsys.readouterr().err


def test_set_overrides_budget_and_learner_options_as_new_runs_checked_like_the_preset(tmp_path, finished, capsys):
    from icrl_bench.suite.spec import with_overrides

    preset = load_preset(str(_tiny(tmp_path, 1)))
    changed = with_overrides(preset, ["budget.iterations=2", "env_kwargs.gamma=0.9"])
    old, new = plan(preset).specs, plan(changed).specs
    assert [s.budget.iterations for s in new] == [2, 2] and all(s.env_kwargs == {"gamma": 0.9} for s in new)
    assert not {s.run_id for s in old} & {s.run_id for s in new}  # a changed spec is a new run

    assert main(["run", "tabular", "--set", "budget.iterations=2", "--seeds", "1", "--algo", "lagrangian", "--results",
                 str(tmp_path / "r"), "--quiet"]) == 0
    assert all(len(run.records()) == 2 for run in ResultsStore(tmp_path / "r").runs())
    capsys.readouterr()
    assert main(["plan", str(tmp_path / "tiny.toml"), "--set", "bugdet.x=1", "--results", str(finished)]) == 2
    assert "--set `bugdet.x=1`: expected SECTION.KEY=VALUE with SECTION one of budget, learner_kwargs, env_kwargs " \
           "(or learner=NAME). Did you mean `budget`?" in capsys.readouterr().err
    assert main(["plan", "linear", "--set", "learner_kwargs.learnin_rate=1e-3", "--results", str(finished)]) == 2
    err = capsys.readouterr().err  # one mistake, said once for the seven entries that share it, not as a repr
    assert "and 6 more entries: learner `rejax:PPO` has no option `learnin_rate` (in learner_kwargs). Did you mean " \
           "`learning_rate`?" in err and err.count("learnin_rate") == 1
    assert main(["plan", str(tmp_path / "tiny.toml"), "--set", "budget.iteration=2", "--results", str(finished)]) == 2
    assert "budget: unknown key `iteration`. Did you mean `iterations`?" in capsys.readouterr().err
