"""Mistakes a new user made that used to pass the pre-flight and fail in training (or be ignored): each is said before
any training, one line per mistake, exit status 2, nothing written."""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

import pytest
from conftest import TINY_PRESET, snapshot

from icrl_bench.suite.checks import plan, plan_preset
from icrl_bench.suite.cli import main
from icrl_bench.suite.errors import SpecError
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import PresetError, load_preset

# Out-of-tree algorithms with the mistakes a plugin author makes, written as README's momentum rule is.
BAD_PLUGINS = '''
from dataclasses import dataclass, replace

import numpy as np

from icrl_bench import MultiplierMethod, Multipliers, register


@dataclass(frozen=True)
class Rule:
    """Dual ascent; `mistake` picks what it gets wrong."""

    mistake: str
    lam: float | tuple = 0.0
    velocity: float = 0.0
    rho: float = 0.0

    def for_constraints(self, m):
        return replace(self, lam=(0.0,) * m) if m > 1 else self

    def updated(self, evaluation):
        if self.mistake == "returns none":
            return None
        if self.mistake == "positive lam":
            return replace(self, lam=0.01 * evaluation.discounted_violation)
        if self.mistake == "second lam positive":
            return replace(self, lam=(-0.01, 0.01))
        velocity = 0.9 * self.velocity + evaluation.discounted_violation
        return replace(self, lam=min(0.0, self.lam - 0.01 * velocity), velocity=velocity)

    def state(self):
        if self.mistake == "state not json":
            return {"lam": self.lam, "velocity": np.float32(self.velocity)}
        if self.mistake == "state forgets velocity":
            return {"lam": self.lam}
        return {"lam": self.lam, "velocity": self.velocity}

    def with_state(self, state):
        return replace(self, **state)


def _rule(name, mistake):
    def factory(lr: float = 0.01):
        """Test-only: a rule with a mistake."""
        return MultiplierMethod(Rule(mistake))

    factory.__name__ = factory.__qualname__ = name.replace("-", "_")
    register(name)(factory)


for _mistake in ("returns none", "positive lam", "second lam positive", "state not json", "state forgets velocity"):
    _rule("bad-" + _mistake.replace(" ", "-"), _mistake)


@register("bad-bare")
def bare(lr: float = 0.01):
    """Test-only: the rule itself, not wrapped in MultiplierMethod."""
    return Multipliers(lr=lr)


@register("bad-dict")
def as_dict(lr: float = 0.01):
    """Test-only: a dict."""
    return {"lr": lr}
'''
PLUGIN = "preflight_bad_plugins"


@pytest.fixture
def plugins(tmp_path, monkeypatch):
    """The bad plugins as a user's module for `--import`; their registrations are undone afterwards."""
    folder = tmp_path / "plugins"
    folder.mkdir()
    (folder / f"{PLUGIN}.py").write_text(BAD_PLUGINS)
    monkeypatch.syspath_prepend(str(folder))
    names = set(ALGORITHMS.names())
    yield PLUGIN
    for name in set(ALGORITHMS._specs) - names:
        ALGORITHMS._specs.pop(name)
    sys.modules.pop(PLUGIN, None)


def _preset(tmp_path: Path, body: str, name: str = "mine") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(textwrap.dedent(body))
    return path


def _grid(algo: str, env: str = "icrl/Grid-v0", top: str = "seeds = 1", budget: str = "iterations = 2") -> str:
    return f'{top}\n[[experiment]]\nenv = "{env}"\nbudget = {{ {budget} }}\n[[experiment.algo]]\nname = "{algo}"\n'


def _refused(finished: Path, argv: list[str], capsys: pytest.CaptureFixture[str]) -> list[str]:
    """Run the command against the finished store: exit 2, every stored file as it was; the error lines."""
    before = snapshot(finished)
    assert main([*argv, "--results", str(finished), "--quiet"]) == 2
    assert snapshot(finished) == before
    return [line for line in capsys.readouterr().err.splitlines() if line.startswith("icrl-bench: error: ")]


# row 2: the exact solver's learner_kwargs


@pytest.mark.parametrize(("option", "said"), [
    ("foo=1", "learner `policy-iteration` has no option `foo` (in learner_kwargs): the exact solver takes no options"),
    ("gamma=1.5", "learner_kwargs `gamma` = 1.5 is out of range: the discount must lie in [0, 1)"),
    ("gamma=0.9", "learner `policy-iteration` has no option `gamma` (in learner_kwargs): the exact solver plans with the "
                  "env's own discount (0.95 here); set env_kwargs.gamma instead"),
])
def test_the_exact_solver_refuses_options_it_would_ignore(tmp_path, finished, capsys, option, said):
    preset = _preset(tmp_path, TINY_PRESET)
    lines = _refused(finished, ["run", str(preset), "--set", f"learner_kwargs.{option}"], capsys)
    assert lines and all(line.endswith(said) or said + ";" in line or "mistakes, nothing was run" in line for line in lines)
    assert any(said in line for line in lines)


# row 6: a factory that returns no algorithm


@pytest.mark.parametrize(("algo", "returned"), [
    ("bad-bare", "returned Multipliers(lam=0.0, rho=0.0, c_rho=1.0, lr=0.01, dual_update=True, dual_every=0) "
                 "(a Multipliers), which has no `run(ctx)` method"),
    ("bad-dict", "returned {'lr': 0.01} (a dict), which has no `run(ctx)` method"),
])
def test_a_factory_returning_no_algorithm_is_refused_naming_it(tmp_path, finished, capsys, plugins, algo, returned):
    lines = _refused(finished, ["--import", plugins, "run", str(_preset(tmp_path, _grid(algo)))], capsys)
    factory = "bare" if algo == "bad-bare" else "as_dict"
    assert len(lines) == 1 and f"algorithm `{algo}` ({PLUGIN}.{factory}) {returned}" in lines[0]
    assert lines[0].startswith(f"icrl-bench: error: preset file {tmp_path / 'mine.toml'}, [[experiment]] 1")


# row 7: a multiplier rule that would fail (or resume wrongly) after iteration 0


@pytest.mark.parametrize(("algo", "env", "said"), [
    ("bad-returns-none", "icrl/Grid-v0", "`updated(evaluation)` returned None (a NoneType), not a multiplier rule"),
    ("bad-positive-lam", "icrl/Grid-v0", "updated(evaluation): lam = 0.01 must be <= 0 and finite"),
    ("bad-second-lam-positive", "icrl/GridTwoConstraints-v0",
     "updated(evaluation): lam = (-0.01, 0.01) must be <= 0 and finite, each entry"),
    ("bad-state-not-json", "icrl/Grid-v0", "`state()` (after the start) returned {'lam': 0.0, 'velocity': np.float32(0.0)}, "
                                           "which is not JSON data (Object of type float32 is not JSON serializable)"),
    ("bad-state-forgets-velocity", "icrl/Grid-v0",
     "`with_state(state())` (after updated(evaluation)) gives a rule that updates to lam = -0.02, where the rule it was "
     "saved from updates to lam = -0.0289"),
])
def test_a_rule_is_called_once_before_training_and_its_mistake_said(tmp_path, finished, capsys, plugins, algo, env, said):
    lines = _refused(finished, ["--import", plugins, "run", str(_preset(tmp_path, _grid(algo, env)))], capsys)
    assert len(lines) == 1, lines
    assert f"`{algo}`: the multiplier rule {PLUGIN}.Rule: {said}" in lines[0]
    assert lines[0].startswith(f"icrl-bench: error: preset file {tmp_path / 'mine.toml'}, [[experiment]] 1 (env {env})")


def test_the_built_in_rules_pass_the_rule_check_on_one_and_two_constraints():
    for name in ("tabular", "tabular2"):
        assert plan(load_preset(name), seeds=1).specs


# row 9: every mistake of a preset at once


MANY_MISTAKES = """\
seeds = [0, -1]
[[experiment]]
env = "icrl/Grd-v0"
budget = { iteratons = 3 }
[[experiment.algo]]
name = "lagrangain"
"""


def test_every_mistake_of_a_preset_is_said_at_once(tmp_path):
    path = _preset(tmp_path, MANY_MISTAKES)
    source = f"preset file {path}"
    with pytest.raises(SpecError) as caught:
        plan_preset(str(path))
    lines = str(caught.value).splitlines()
    assert lines[0] == f"{source}, [[experiment]] 1 (env icrl/Grd-v0), budget: unknown key `iteratons`. Did you mean " \
                       f"`iterations`? Valid: eval_episodes, eval_every, iterations, steps_per_iter."
    assert f"{source}, [[experiment]] 1 (env icrl/Grd-v0), budget: missing `iterations` (required)" in lines
    assert f"{source}: `seeds`: every seed must be an integer >= 0, got -1" in lines
    assert any(line.startswith(f"{source}, [[experiment]] 1 (env icrl/Grd-v0): no env `icrl/Grd-v0`. Did you mean "
                               f"`icrl/Grid-v0`?") for line in lines)
    assert any(line.startswith(f"{source}, [[experiment]] 1 (env icrl/Grd-v0), [[experiment.algo]] 1 (`lagrangain`): no "
                               f"algorithm `lagrangain`. Did you mean `lagrangian`?") for line in lines)
    assert len(lines) == 5


def test_the_file_mistakes_are_said_together_by_the_cli(tmp_path, finished, capsys):
    lines = _refused(finished, ["run", str(_preset(tmp_path, MANY_MISTAKES))], capsys)
    assert any("budget: unknown key `iteratons`" in line for line in lines)
    assert any("`seeds`: every seed must be an integer >= 0, got -1" in line for line in lines)
    assert any("no env `icrl/Grd-v0`" in line for line in lines)
    assert any("no algorithm `lagrangain`" in line for line in lines)


def test_a_preset_error_keeps_the_valid_experiments(tmp_path):
    body = _grid("lagrangian") + '[[experiment]]\nenv = "icrl/Grid-v0"\nbudgets = {}\n[[experiment.algo]]\nname = "x"\n'
    with pytest.raises(PresetError) as caught:
        load_preset(str(_preset(tmp_path, body)))
    assert len(caught.value.partial.experiments) == 1 and caught.value.partial.seeds == (0,)
    assert [where for where, _ in caught.value.unchecked] == [f"preset file {tmp_path / 'mine.toml'}, [[experiment]] 2 "
                                                              f"(env icrl/Grid-v0)"]


# row 10: inf and nan


@pytest.mark.parametrize(("algo", "said"), [
    ('lagrangian"\nparams = { lr = inf }\n#"', "`lagrangian`: parameter `lr` = inf is not a finite number"),
    ('al-rl"\nparams = { c_rho = inf }\n#"', "`al-rl`: parameter `c_rho` = inf is not a finite number"),
    ('reward-shaping"\nparams = { c = [1.0, nan] }\n#"', "`reward-shaping`: parameter `c` = [1.0, nan] is not a finite"),
])
def test_non_finite_parameters_are_refused_before_training(tmp_path, finished, capsys, algo, said):
    lines = _refused(finished, ["run", str(_preset(tmp_path, _grid(algo)))], capsys)
    assert len(lines) == 1 and said in lines[0]


def test_non_finite_learner_options_are_refused_before_training(tmp_path, finished, capsys):
    body = _grid("lagrangian", env="icrl/LinearSystem-v0", budget="iterations = 2, steps_per_iter = 100") \
        .replace("budget =", 'learner = "TD3"\nlearner_kwargs = { learning_rate = -inf, policy_kwargs = { x = [nan] } }\n'
                 "budget =")
    lines = _refused(finished, ["run", str(_preset(tmp_path, body))], capsys)
    assert any(line.endswith("learner_kwargs `learning_rate` = -inf is not a finite number") for line in lines)
    assert any(line.endswith("learner_kwargs `policy_kwargs.x[0]` = nan is not a finite number") for line in lines)
    lines = _refused(finished, ["run", str(_preset(tmp_path, TINY_PRESET)), "--set", "learner_kwargs.learning_rate=inf"],
                     capsys)
    assert lines == ["icrl-bench: error: preset `mine` with --set learner_kwargs.learning_rate=inf, [[experiment]] 1 (env "
                     "icrl/Grid-v0): learner_kwargs `learning_rate` = inf is not a finite number"]


# row 17: a --set given twice; an algorithm of a module not imported


def test_a_set_given_twice_is_a_mistake(tmp_path, finished, capsys):
    argv = ["run", str(_preset(tmp_path, TINY_PRESET)), "--set", "budget.iterations=3", "--set", "budget.iterations=5"]
    assert _refused(finished, argv, capsys) == \
        ["icrl-bench: error: --set `budget.iterations` given twice: 3 and 5; give it once"]


def test_an_algorithm_of_a_module_not_imported_says_where_and_to_import_it(tmp_path, finished, capsys):
    path = _preset(tmp_path, _grid("momentum"))
    lines = _refused(finished, ["run", str(path)], capsys)
    assert len(lines) == 1
    assert lines[0].startswith(f"icrl-bench: error: preset file {path}, [[experiment]] 1 (env icrl/Grid-v0), "
                               f"[[experiment.algo]] 1 (`momentum`): no algorithm `momentum`.")
    assert lines[0].endswith("If it is defined in a module of yours, pass --import MODULE (or install it with an entry "
                             "point).")
