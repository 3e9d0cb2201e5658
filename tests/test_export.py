"""`icrl-bench export` and `report` from the command line: spec fields in the CSV, a preset report's runs and imports."""

import math

import pandas as pd

from icrl_bench.suite.cli import main
from icrl_bench.suite.execution import execute
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, RunSpec
from icrl_bench.suite.store import ResultsStore


def test_export_tells_configurations_apart(tmp_path, capsys):
    store = ResultsStore(tmp_path / "r")
    specs = [RunSpec("b", "al-rl", ALGORITHMS.resolve("al-rl", {"rho0": 0.5}), "icrl/Grid-v0", 0, Budget(2),
                     learner="policy-iteration"),
             RunSpec("b", "reward-shaping", ALGORITHMS.resolve("reward-shaping", {"c": 1.0}), "icrl/Grid-v0", 0, Budget(3),
                     learner="policy-iteration")]
    for spec in specs:
        assert execute(spec, store) == "done"
    for table in ("runs", "iterations"):
        out = tmp_path / f"{table}.csv"
        assert main(["export", str(store.root), "--table", table, "--out", str(out)]) == 0
        frame = pd.read_csv(out).drop_duplicates("run_id").set_index("algo")
        assert {"config_id", "config", "learner", "params.rho0", "params.c", "budget_iterations", "budget_steps_per_iter",
                "budget_eval_episodes", "budget_eval_every", "target_return", "target_tolerance"} <= set(frame.columns)
        assert "params" not in frame and "learner_kwargs" not in frame and "env_kwargs" not in frame  # dicts flattened
        assert frame.at["al-rl", "params.c_rho"] == 1.0 and math.isnan(frame.at["reward-shaping", "params.c_rho"])
        assert frame.at["reward-shaping", "params.c"] == 1.0 and math.isnan(frame.at["al-rl", "params.c"])
        assert frame.config_id.nunique() == 2 and list(frame.budget_iterations) == [2, 3]


def test_report_of_a_preset_names_its_imports_and_hides_stale_runs_unless_asked(tmp_path, capsys):
    results = str(tmp_path / "r")
    assert main(["run", "tabular", "--seeds", "1", "--algo", "reward-shaping", "--results", results, "--quiet"]) == 0
    stale = RunSpec("tabular", "reward-shaping", ALGORITHMS.resolve("reward-shaping", {"c": 77.0}), "icrl/Grid-v0", 0,
                    Budget(2), learner="policy-iteration")
    assert execute(stale, ResultsStore(results)) == "done"
    out = tmp_path / "rep"
    assert main(["--import", "json", "report", results, "--benchmark", "tabular", "--out", str(out)]) == 0
    text = (out / "leaderboard.md").read_text()
    assert "icrl-bench --import json report" in text and "c=77" not in text and "reward-shaping c=1" in text
    assert main(["report", results, "--benchmark", "tabular", "--all-runs", "--out", str(out)]) == 0
    assert "| reward-shaping c=77 K=2 (not in preset) |" in (out / "leaderboard.md").read_text()  # its budget differs too
