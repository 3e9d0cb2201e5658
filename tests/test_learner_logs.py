"""`icrl-bench run --learner-logs`: each run's learner logs into its own folder, with the suite's scalars beside SB3's,
and switching it on changes neither the run id nor a single record."""

from __future__ import annotations

import csv

import pytest

from icrl_bench.suite.checks import plan
from icrl_bench.suite.cli import main
from icrl_bench.suite.spec import load_preset
from icrl_bench.suite.store import ResultsStore

PRESET = """seeds = 2
[[experiment]]
env = "icrl/LinearSystem-v0"
learner = "PPO"
budget = { iterations = 2, steps_per_iter = 256 }
learner_kwargs = { n_steps = 128, batch_size = 64, n_epochs = 1, policy_kwargs = { net_arch = [16] } }
  [[experiment.algo]]
  name = "al-rl"
  params = { rho0 = 1.0, lr = 10.0 }
"""


def _records(store: ResultsStore) -> dict[str, list[dict]]:
    return {run.path.name: [{k: v for k, v in r.to_dict().items() if k != "wall_s"} for r in run.records()]
            for run in store.runs()}


def test_each_run_logs_into_its_own_folder_and_nothing_it_computes_changes(tmp_path, capsys):
    preset = tmp_path / "logs.toml"
    preset.write_text(PRESET)
    logged, plain = tmp_path / "logged", tmp_path / "plain"
    assert main(["run", str(preset), "--results", str(logged), "--learner-logs", "csv", "--quiet"]) == 0
    assert main(["run", str(preset), "--results", str(plain), "--quiet"]) == 0
    assert "--learner-logs" not in capsys.readouterr().err
    ids = {s.run_id for s in plan(load_preset(str(preset))).specs}
    assert {r.path.name for r in ResultsStore(logged).runs()} == ids  # the same run ids as without logs
    assert _records(ResultsStore(logged)) == _records(ResultsStore(plain))
    for run in ResultsStore(logged).runs():
        rows = list(csv.DictReader((run.path / "learner-logs" / "attempt-1" / "progress.csv").open()))
        assert len(rows) == 4  # one row per PPO rollout: 2 iterations x 256 / 128 steps
        lams = [float(r["icrl/lambda"]) for r in rows]
        assert lams[0] == 0.0 and lams[-1] == run.records()[1].diagnostics["lam"]  # the multiplier pi_1 was trained with
        assert {"train/value_loss", "icrl/rho", "icrl/train_violation", "icrl/surrogate_mean"} <= set(rows[0])
    assert not any((run.path / "learner-logs").exists() for run in ResultsStore(plain).runs())


def test_an_unknown_log_format_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main(["run", "tabular", "--learner-logs", "cvs", "--results", str(tmp_path)])
    assert "no learner log format `cvs`. Did you mean `csv`?" in capsys.readouterr().err
