"""Runs record their origin when they are created: the preset, experiment and entry that made them, smoke and
reference marks and the --set overrides, in origin.json (no run id changes); a broken origin makes the run unreadable."""

import json
from pathlib import Path

import pandas as pd

from icrl_bench.suite.cli import main
from icrl_bench.suite.store import ResultsStore

PRESET = """seeds = 1
reference = { name = "lagrangian", params = { lam0 = 0.0 } }
[[experiment]]
env = "icrl/Grid-v0"
learner = "policy-iteration"
budget = { iterations = 2 }
  [[experiment.algo]]
  name = "lagrangian"
  grid = { lam0 = [0.0, -1.0] }
[[experiment]]
env = "icrl/Grid-v0"
learner = "policy-iteration"
env_kwargs = { slip = 0.2 }
smoke = true
budget = { iterations = 2 }
  [[experiment.algo]]
  name = "al-rl"
  [[experiment.algo]]
  name = "lagrangian"
"""


def _origins(results: Path) -> dict[tuple[str, float | None, float], dict]:
    """(algo, lam0, slip) -> origin.json of each run of the `mine` benchmark."""
    store, out = ResultsStore(results), {}
    for run in store.runs("mine"):
        spec = run.spec()
        out[spec.algo, spec.params.get("lam0"), spec.env_kwargs.get("slip", 0.0)] = run.origin().to_dict()
    return out


def test_each_run_records_the_entry_that_made_it_and_its_marks(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(PRESET)
    results = tmp_path / "results"
    assert main(["run", str(path), "--results", str(results), "--quiet", "--set", "budget.eval_episodes=1"]) == 0
    origins = _origins(results)
    assert len(origins) == 4
    first = origins["lagrangian", 0.0, 0.0]
    assert first["where"] == f"preset file {path}, [[experiment]] 1 (env icrl/Grid-v0), [[experiment.algo]] 1 (`lagrangian`)"
    assert (first["experiment"], first["entry"], first["smoke"], first["reference"]) == (1, 1, False, True)
    assert first["reference_label"] == "lagrangian lam0=0" and first["overrides"] == ["budget.eval_episodes=1"]
    assert origins["lagrangian", -1.0, 0.0]["reference"] is False
    smoke = origins["lagrangian", 0.0, 0.2]  # the same configuration in the smoke experiment: its own entry, marked
    assert (smoke["experiment"], smoke["entry"], smoke["smoke"], smoke["reference"]) == (2, 2, True, True)
    assert origins["al-rl", 0.0, 0.2]["entry"] == 1


def test_the_first_command_that_creates_a_run_keeps_its_origin(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(PRESET)
    results = tmp_path / "results"
    assert main(["run", str(path), "--results", str(results), "--quiet", "--algo", "al-rl"]) == 0
    before = {p: p.read_text() for p in results.glob("mine/*/origin.json")}
    assert len(before) == 1
    assert main(["run", str(path), "--results", str(results), "--quiet"]) == 0
    assert {p: p.read_text() for p in before} == before  # a done run is not re-stamped
    assert len(list(results.glob("mine/*/origin.json"))) == 4


def test_a_damaged_origin_makes_the_run_unreadable(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(PRESET)
    results = tmp_path / "results"
    assert main(["run", str(path), "--results", str(results), "--quiet", "--algo", "al-rl"]) == 0
    [origin] = results.glob("mine/*/origin.json")
    origin.write_text(json.dumps({**json.loads(origin.read_text()), "smoke": "yes"}))
    [(run, problem)] = ResultsStore(results).unreadable()
    assert run.path == origin.parent and problem == "origin.json: not a run origin (field `smoke` = 'yes' has the wrong type)"


def test_an_origin_alone_is_a_run_not_started(tmp_path):
    """The origin is written before a run starts: a command killed then leaves no run, and no unreadable one."""
    path = tmp_path / "mine.toml"
    path.write_text(PRESET)
    results = tmp_path / "results"
    assert main(["run", str(path), "--results", str(results), "--quiet", "--algo", "al-rl"]) == 0
    [folder] = [p.parent for p in results.glob("mine/*/origin.json")]
    for name in ("spec.json", "status.json", "iterations.jsonl", "curve.jsonl"):
        (folder / name).unlink()
    for p in (folder / "checkpoint").iterdir():
        p.unlink()
    (folder / "checkpoint").rmdir()
    store = ResultsStore(results)
    assert list(store.folders()) == [] and store.unreadable() == []


def test_the_runs_table_carries_each_runs_origin(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(PRESET)
    results = tmp_path / "results"
    assert main(["run", str(path), "--results", str(results), "--quiet"]) == 0
    assert main(["export", str(results), "--table", "runs", "--out", str(tmp_path / "runs.csv")]) == 0
    runs = pd.read_csv(tmp_path / "runs.csv")
    assert runs.origin_smoke.sum() == 2 and runs.origin_reference.sum() == 2
    al_rl = "[[experiment]] 2 (env icrl/Grid-v0), [[experiment.algo]] 1 (`al-rl`)"
    assert runs.origin.str.endswith(al_rl).sum() == 1


OWN_HYPOTHESIS = """
[[hypothesis]]
id = "H1"
says = "the Lagrangian from 0 violates less in training than from -1"
kind = "pairwise"
metrics = ["train_violation"]
a = { algo = "lagrangian", params = { lam0 = 0.0 } }
b = { algo = "lagrangian", params = { lam0 = -1.0 } }
"""


def test_a_report_of_a_custom_preset_store_without_benchmark_reads_its_reference_and_hypotheses(tmp_path):
    """The runs recorded their preset, so the report needs no --benchmark to compare against the reference and judge
    the preset's own hypothesis (before, it found neither for a preset that is not shipped)."""
    path = tmp_path / "mine.toml"
    path.write_text(PRESET + OWN_HYPOTHESIS)
    results = tmp_path / "results"
    assert main(["run", str(path), "--results", str(results), "--quiet", "--set", "budget.iterations=3"]) == 0
    assert main(["report", str(results), "--out", str(tmp_path / "site")]) == 0
    board = (tmp_path / "site" / "leaderboard.md").read_text()
    assert "Probability that each configuration beats the preset's reference, lagrangian lam0=0" in board
    assert "| H1 the Lagrangian from 0 violates less in training than from -1 | icrl/Grid-v0 |" in board
