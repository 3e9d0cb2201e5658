"""The multiplier-rule interface: PID-Lagrangian by its effect on known cases, and a stateful out-of-tree rule that
resumes exactly after its benchmark is killed (SIGKILL) mid-run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from icrl_bench.baselines.pid_lagrangian import PIDMultipliers
from icrl_bench.baselines.solver import Evaluation
from icrl_bench.suite.execution import execute
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.runner import run_benchmark
from icrl_bench.suite.spec import RunSpec, load_preset
from icrl_bench.suite.store import ResultsStore

TABULAR = load_preset("tabular")
GRID = TABULAR.experiments[0]


def _records(tmp_path: Path, algo: str, params: dict) -> list[dict]:
    spec = RunSpec("rules", algo, ALGORITHMS.resolve(algo, params), GRID["env"], 0, TABULAR.expand()[0].budget,
                   learner="policy-iteration")
    store = ResultsStore(tmp_path / algo)
    assert execute(spec, store) == "done", store.run(spec).status().get("traceback")
    return [{k: v for k, v in r.flat().items() if k != "wall_s"} for r in store.run(spec).records()]


def test_pid_update_on_a_known_error_sequence():
    rule = PIDMultipliers(kp=1.0, ki=0.5, kd=2.0)
    lams = []
    for error in (2.0, 1.0, 0.0):
        rule = rule.updated(Evaluation(ret=0.0, violation=error, discounted_violation=error))
        lams.append(rule.lam)
    # e = 2: 1*2 + 0.5*2 + 2*2 = 7; e = 1: 1 + 0.5*3 + 2*0 = 2.5; e = 0: 0 + 0.5*3 + 0 = 1.5
    assert lams == [-7.0, -2.5, -1.5] and rule.integral == 3.0 and rule.previous == 0.0


def test_pid_with_only_the_integral_gain_is_the_lagrangian(tmp_path):
    pid = _records(tmp_path, "pid-lagrangian", {"kp": 0.0, "ki": 0.01, "kd": 0.0})
    lag = _records(tmp_path, "lagrangian", {"lr": 0.01})
    assert len({r["lam"] for r in lag}) > 1  # lam moved, so the two are compared on a real trajectory
    assert [r["lam"] for r in pid] == pytest.approx([r["lam"] for r in lag], abs=1e-12)
    assert [r["eval_violation"] for r in pid] == [r["eval_violation"] for r in lag]


def test_the_proportional_and_derivative_terms_change_the_trajectory(tmp_path):
    pid = _records(tmp_path, "pid-lagrangian", {"kp": 0.05, "ki": 0.01, "kd": 0.05})
    lag = _records(tmp_path, "lagrangian", {"lr": 0.01})
    assert pid[1]["lam"] < lag[1]["lam"]  # after one violating iteration Kp and Kd push harder than Ki alone
    assert pid[1]["solved"] and not lag[1]["solved"]  # ... enough to make pi_1 feasible here
    assert pid[1]["eval_violation"] == 0 and pid[2]["lam"] > pid[1]["lam"]  # and let go once it is, as dual ascent
    assert all(b["lam"] <= a["lam"] for a, b in zip(lag[:-1], lag[1:], strict=True))  # (only ever pushing) never does


MOMENTUM = '''
from dataclasses import dataclass, replace

from icrl_bench import MultiplierMethod, register


@dataclass(frozen=True)
class Momentum:
    """Dual ascent with heavy-ball momentum: the velocity is the rule's own state."""

    lr: float
    beta: float
    lam: float = 0.0
    velocity: float = 0.0
    rho: float = 0.0

    def updated(self, evaluation):
        velocity = self.beta * self.velocity + evaluation.discounted_violation
        return replace(self, lam=min(0.0, self.lam - self.lr * velocity), velocity=velocity)

    def state(self):
        return {"lam": self.lam, "velocity": self.velocity}

    def diagnostics(self):
        return {"lam": self.lam, "velocity": self.velocity}

    def with_state(self, state):
        return replace(self, **state)


@register("test-momentum")
def momentum(lr: float = 0.01, beta: float = 0.9):
    """Test-only: dual ascent with momentum."""
    return MultiplierMethod(Momentum(lr, beta))
'''
PRESET = '''seeds = 3
reference = { name = "lagrangian" }
[[experiment]]
env = "icrl/Grid-v0"
learner = "policy-iteration"
env_kwargs = { rows = 4, cols = 20 }
budget = { iterations = 40 }
[[experiment.algo]]
name = "test-momentum"
[[experiment.algo]]
name = "lagrangian"
'''


def _installed(site: Path) -> None:
    """The rule as an installed distribution in `site`: its module and a .dist-info naming its entry point."""
    site.mkdir()
    (site / "momentum_rule.py").write_text(MOMENTUM)
    dist = site / "momentum_rule-1.0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: momentum-rule\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[icrl_bench.algorithms]\nmomentum = momentum_rule\n")


def test_a_stateful_out_of_tree_rule_resumes_exactly_after_sigkill_and_is_compared_in_the_report(tmp_path, monkeypatch):
    site = tmp_path / "site"
    _installed(site)
    preset = tmp_path / "momentum.toml"
    preset.write_text(PRESET)
    env = {**os.environ, "PYTHONPATH": str(site)}  # found by its entry point: no --import, no edit to the suite
    results = tmp_path / "results"
    cli = [sys.executable, "-c", "import sys; from icrl_bench.suite.cli import main; sys.exit(main())"]
    command = [*cli, "run", str(preset), "--results", str(results), "--executor", "process", "--workers", "2", "--quiet"]
    store = ResultsStore(results)
    proc = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while not any(2 < len(r.records()) < 40 for r in store.folders("momentum") if r.problem() is None
                  and r.spec().algo == "test-momentum"):
        assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    cut = [r for r in store.folders("momentum") if r.status()["status"] == "running" and (r.checkpoint_dir / "outer.json")
           .exists()]
    assert cut, "no run was killed part-way with a checkpoint"
    rerun = subprocess.run(command, env=env, capture_output=True, text=True, timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    assert all(r.status()["attempts"] == 2 for r in cut)  # resumed, not started over

    report = subprocess.run([*cli, "report", str(results), "--benchmark", str(preset), "--out", str(tmp_path / "report")],
                            env=env, capture_output=True, text=True, timeout=120)
    assert report.returncode == 0, report.stderr
    text = (tmp_path / "report" / "leaderboard.md").read_text()
    assert "each configuration beats the preset's reference, lagrangian (pooled" in text
    table = text.split("beats the preset's reference")[1]
    assert "| test-momentum | 1 | 0.50 | 0.50 |" in table  # its row in the probability-of-improvement table (a tie here)
    velocity = list((tmp_path / "report" / "figures").glob("*_diagnostic_velocity.png"))  # a name the core never saw:
    assert len(velocity) == 1 and velocity[0].name in text  # a figure of the report ...
    export = subprocess.run([*cli, "export", str(results), "--table", "iterations", "--out", str(tmp_path / "it.csv")],
                            env=env, capture_output=True, text=True, timeout=120)
    assert export.returncode == 0, export.stderr
    exported = pd.read_csv(tmp_path / "it.csv")  # ... and a column of the export, set for its algorithm's rows only
    assert exported.groupby("algo").velocity.apply(lambda v: v.notna().all()).to_dict() == {"lagrangian": False,
                                                                                           "test-momentum": True}
    assert exported[exported.algo == "test-momentum"].velocity.nunique() > 2

    monkeypatch.syspath_prepend(str(site))
    import momentum_rule  # noqa: F401  (registers test-momentum here, for the uninterrupted reference)

    try:
        reference = ResultsStore(tmp_path / "reference")
        specs = load_preset(str(preset)).expand(resolve=ALGORITHMS.resolve)
        assert run_benchmark(specs, reference, quiet=True).ok

        def records(s: ResultsStore) -> dict:
            return {r.path.name: [{k: v for k, v in x.flat().items() if k != "wall_s"} for x in r.records()]
                    for r in s.runs("momentum")}

        assert records(store) == records(reference)
        assert len({x["lam"] for x in records(reference)[cut[0].path.name]}) > 2  # the state really moved lam
    finally:
        ALGORITHMS._specs.pop("test-momentum", None)
        sys.modules.pop("momentum_rule", None)
