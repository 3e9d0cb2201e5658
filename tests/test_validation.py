"""Every mistake in a preset or on the command line: one clear message, said before anything runs, nothing lost."""

from __future__ import annotations

import re
import sys
import textwrap
from pathlib import Path

import pytest
from conftest import TINY_PRESET, snapshot

from icrl_bench.suite.checks import plan
from icrl_bench.suite.cli import main
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, load_preset, preset_names, with_overrides
from icrl_bench.suite.spec import _grid as grid_points


def _preset(tmp_path: Path, body: str, name: str = "mine") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(textwrap.dedent(body))
    return path


def _grid(algo: str = 'name = "al-rl"', experiment: str = "", budget: str = "iterations = 2", top: str = "seeds = 1") -> str:
    """A one-experiment preset on the grid with the given lines spliced in."""
    head = f"{top}\n[[experiment]]\nenv = \"icrl/Grid-v0\"\nbudget = {{ {budget} }}\n{experiment}\n"
    return f"{head}[[experiment.algo]]\n{algo}\n"


def _refused(finished: Path, argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    """Run the command against the finished store: it must exit 2 and leave every stored file as it was."""
    before = snapshot(finished)
    assert main([*argv, "--results", str(finished), "--quiet"]) == 2
    assert snapshot(finished) == before
    return capsys.readouterr().err


# unknown names: the closest match and every valid choice


def test_unknown_algorithm_in_a_preset(tmp_path, finished, capsys):
    err = _refused(finished, ["run", str(_preset(tmp_path, _grid('name = "al_rl"')))], capsys)
    where = f"preset file {tmp_path / 'mine.toml'}, [[experiment]] 1 (env icrl/Grid-v0), [[experiment.algo]] 1 (`al_rl`)"
    assert f"icrl-bench: error: {where}: no algorithm `al_rl`. Did you mean `al-rl`? Registered: al-rl, " in err
    assert err.rstrip().endswith("If it is defined in a module of yours, pass --import MODULE (or install it with an "
                                 "entry point).")


def test_unknown_env_in_a_preset(tmp_path, finished, capsys):
    body = _grid().replace("icrl/Grid-v0", "icrl/Grd-v0")
    err = _refused(finished, ["run", str(_preset(tmp_path, body))], capsys)
    assert "[[experiment]] 1 (env icrl/Grd-v0): no env `icrl/Grd-v0`. Did you mean `icrl/Grid-v0`? " \
           "The suite's: icrl/Grid-v0, icrl/GridTwoConstraints-v0, icrl/LinearSystem-v0" in err


def test_unknown_preset(finished, capsys):
    err = _refused(finished, ["run", "tabulr"], capsys)
    assert "icrl-bench: error: no preset `tabulr`. Did you mean `tabular`? Shipped presets (or give a .toml path): " in err


def test_missing_preset_file(tmp_path, finished, capsys):
    err = _refused(finished, ["run", str(tmp_path / "nope.toml")], capsys)
    assert f"preset file `{tmp_path / 'nope.toml'}` does not exist" in err
    assert "shipped presets: car-following, car-following-jax-tuning, car-following-tuning, cheetah," in err


def test_unknown_executor(finished, capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["run", "tabular", "--executor", "proces", "--results", str(finished)])
    assert exit_.value.code == 2
    assert "argument --executor: no executor `proces`. Did you mean `process`? Valid: process, ray, serial." in \
        capsys.readouterr().err


def test_unknown_executor_in_a_preset(tmp_path, finished, capsys):
    err = _refused(finished, ["run", str(_preset(tmp_path, _grid(top='seeds = 1\nexecutor = "proces"')))], capsys)
    assert f"preset file {tmp_path / 'mine.toml'}: `executor`: no executor `proces`. Did you mean `process`? " in err


def test_the_long_presets_run_one_process_per_core_unless_told_otherwise():
    assert {name: load_preset(name).executor for name in ("pendulum", "cheetah", "linear", "highway", "paper")} == \
        dict.fromkeys(("pendulum", "cheetah", "linear", "highway", "paper"), "process")
    assert load_preset("quick").executor == load_preset("tabular").executor == "serial"


@pytest.mark.parametrize(("flag", "used"), [([], "process"), (["--executor", "serial"], "serial")])
def test_the_preset_executor_is_the_default_and_the_flag_wins(tmp_path, monkeypatch, flag, used):
    from icrl_bench.suite import runner

    seen = {}
    monkeypatch.setattr(runner, "run_benchmark", lambda specs, store, **kw: seen.update(kw) or runner.Summary())
    preset = _preset(tmp_path, _grid(top='seeds = 1\nexecutor = "process"'))
    main(["run", str(preset), "--results", str(tmp_path / "r"), "--quiet", *flag])
    assert seen["executor"] == used


def test_unknown_learner_and_learner_option(tmp_path, finished, capsys):
    err = _refused(finished, ["run", str(_preset(tmp_path, _grid(experiment='learner = "DDGP"')))], capsys)
    assert "no learner `DDGP`. Did you mean `DDPG`? Known: policy-iteration, A2C," in err
    body = _grid(experiment='learner = "PPO"\nlearner_kwargs = { learning_rat = 0.1 }')
    err = _refused(finished, ["run", str(_preset(tmp_path, body))], capsys)
    assert "learner `PPO` has no option `learning_rat` (in learner_kwargs). Did you mean `learning_rate`? Valid: " in err


def test_unknown_cli_filters(finished, capsys):
    err = _refused(finished, ["run", "tabular", "--algo", "al_rl"], capsys)
    assert "--algo `al_rl` is not in preset `tabular`. Did you mean `al-rl`? Its algorithms: al-rl, ipo, lagrangian," in err
    err = _refused(finished, ["run", "tabular", "--env", "icrl/Grid-v1"], capsys)
    assert "--env `icrl/Grid-v1` is not in preset `tabular`. Did you mean `icrl/Grid-v0`? Its envs: icrl/Grid-v0." in err
    err = _refused(finished, ["run", "tabular", "--learner", "policy-iteratio"], capsys)
    assert ("--learner `policy-iteratio` is not used by preset `tabular` (after --algo / --env). Did you mean "
            "`policy-iteration`? Its learners: policy-iteration.") in err


def test_the_learner_filter_keeps_only_that_learner_s_runs():
    linear = load_preset("linear")
    on_jax = plan(linear, learners=["rejax:PPO"]).specs
    assert on_jax and {spec.learner for spec in on_jax} == {"rejax:PPO"}
    assert len(on_jax) == sum(spec.learner == "rejax:PPO" for spec in plan(linear).specs)


# parameters out of range or of the wrong type: which parameter, what value, what is allowed

PARAMETERS = [
    ('name = "al-rl"\nparams = { rho0 = -1.0 }', "`al-rl`: parameter `rho0` = -1.0 is out of range: it must be > 0"),
    ('name = "al-rl"\nparams = { c_rho = 0.5 }', "`al-rl`: parameter `c_rho` = 0.5 is out of range: it must be >= 1"),
    ('name = "lagrangian"\nparams = { lr = 0.0 }', "`lagrangian`: parameter `lr` = 0.0 is out of range: it must be > 0"),
    ('name = "reward-shaping"\nparams = {c = -2}', "`reward-shaping`: parameter `c` = -2.0 is out of range: it must be >= 0"),
    ('name = "al-rl"\nparams = { rho0 = "big" }', "`al-rl`: parameter `rho0` takes float (default 1.0), got 'big'"),
    ('name = "al-rl"\nparams = { rho0 = true }', "`al-rl`: parameter `rho0` takes float (default 1.0), got True"),
    ('name = "al-rl"\nparams = {rho_0 = 1}',
     "`al-rl` has no parameter `rho_0`. Did you mean `rho0`? Valid: c_rho, lam0, lr, rho0"),
    ('name = "al-rl"\ngrid = { lr = [0.1, -0.1] }', "`al-rl`: parameter `lr` = -0.1 is out of range: it must be > 0"),
]


@pytest.mark.parametrize(("algo", "message"), PARAMETERS, ids=[m.split(": ")[-1][:30] for _, m in PARAMETERS])
def test_parameter_mistakes_name_the_parameter_value_and_range(tmp_path, finished, capsys, algo, message):
    err = _refused(finished, ["run", str(_preset(tmp_path, _grid(algo)))], capsys)
    where = f"preset file {tmp_path / 'mine.toml'}, [[experiment]] 1 (env icrl/Grid-v0), [[experiment.algo]] 1"
    assert f"icrl-bench: error: {where}" in err and message in err


BUDGETS_AND_SEEDS = [
    ({"budget": "iterations = 0"}, "budget.iterations must be an integer >= 1, got 0"),
    ({"budget": "iterations = 2.5"}, "budget: `iterations` must be an integer, got 2.5"),
    ({"budget": "iterations = 2, steps_per_iter = -5"}, "budget.steps_per_iter must be an integer >= 0, got -5"),
    ({"budget": "iterations = 2, steps_per_iter = 1000, eval_every = 400"},
     "budget.eval_every = 400 does not divide budget.steps_per_iter = 1000: curve points must fall on every iteration's "
     "end; use a divisor of 1000 (e.g. 250) or 0 for no curve"),
    ({"top": "seeds = -1"}, "`seeds` = -1 must be >= 1 (the number of seeds) or a list of seeds"),
    ({"top": "seeds = [0, -2]"}, "`seeds`: every seed must be an integer >= 0, got -2"),
    ({"top": "seeds = [0, 1.5]"}, "`seeds`: every seed must be an integer >= 0, got 1.5"),
    ({"top": "seeds = 2.5"}, "`seeds` must be an integer or an array, got 2.5"),
    ({"top": "seeds = [1, 1]"}, "`seeds` = [1, 1] must be a non-empty list of distinct seeds"),
]


@pytest.mark.parametrize(("parts", "message"), BUDGETS_AND_SEEDS, ids=[m[:40] for _, m in BUDGETS_AND_SEEDS])
def test_budget_and_seed_mistakes(tmp_path, finished, capsys, parts, message):
    err = _refused(finished, ["run", str(_preset(tmp_path, _grid(**parts)))], capsys)
    assert f"preset file {tmp_path / 'mine.toml'}" in err and message in err


def test_seeds_on_the_command_line(finished, capsys):
    for bad in ("0", "-1", "two"):
        with pytest.raises(SystemExit):
            main(["run", "tabular", "--seeds", bad, "--results", str(finished)])
        shown = repr(bad) if bad == "two" else bad
        assert f"argument --seeds: must be an integer >= 1, got {shown}" in capsys.readouterr().err


def test_discounts_outside_zero_one(tmp_path, finished, capsys):
    err = _refused(finished, ["run", str(_preset(tmp_path, _grid(experiment="env_kwargs = { gamma = 1.5 }")))], capsys)
    assert "(env icrl/Grid-v0), [[experiment.algo]] 1 (`al-rl`): gamma must lie in [0, 1), got 1.5" in err
    body = _grid(experiment='learner = "PPO"\nlearner_kwargs = { gamma = 1.0 }')
    err = _refused(finished, ["run", str(_preset(tmp_path, body))], capsys)
    assert "learner_kwargs `gamma` = 1.0 is out of range: the discount must lie in [0, 1)" in err


def test_env_options_are_checked(tmp_path, finished, capsys):
    err = _refused(finished, ["run", str(_preset(tmp_path, _grid(experiment="env_kwargs = { rowz = 4 }")))], capsys)
    assert "env `icrl/Grid-v0` has no option `rowz` (in env_kwargs). Did you mean `rows`? Valid: " in err


def test_every_mistake_is_listed_at_once(tmp_path, finished, capsys):
    second = '[[experiment.algo]]\nname = "lagrangian"\nparams = { lr = -1.0 }\n'
    body = _grid('name = "al-rl"\nparams = { rho0 = -1.0 }') + second
    err = _refused(finished, ["run", str(_preset(tmp_path, body))], capsys)
    assert "icrl-bench: error: 2 mistakes, nothing was run:" in err
    assert "parameter `rho0` = -1.0 is out of range" in err and "parameter `lr` = -1.0 is out of range" in err


# malformed or inconsistent TOML: the file, the line or the key, what was expected

PRESETS = [
    ("seeds = 1\n[[experiment]\nenv = 1\n", "not valid TOML: Expected ']]' at the end of an array declaration (at line 2, "),
    ("seed = 1\n", "unknown key `seed`. Did you mean `seeds`? Valid: description, executor, experiment, hypothesis, include, "
                   "reference, seeds."),
    (_grid(experiment="budgets = {}"), "[[experiment]] 1: unknown key `budgets`. Did you mean `budget`? Valid: algo, budget,"),
    (_grid(experiment="smok = true"), "unknown key `smok`. Did you mean `smoke`? Valid: algo, budget, env, env_kwargs, "
                                      "learner, learner_kwargs, smoke."),
    (_grid(experiment='smoke = "yes"'), "[[experiment]] 1: `smoke` must be true or false, got 'yes'"),
    (_grid(budget="iteration = 3"), "budget: unknown key `iteration`. Did you mean `iterations`? Valid: eval_episodes, "),
    (_grid('name = "al-rl"\nparam = { rho0 = 1.0 }'), "[[experiment.algo]] 1: unknown key `param`. Did you mean `params`?"),
    (_grid('name = "al-rl"\ngrid = { rho0 = 0.5 }'), "(`al-rl`): grid `rho0` must be a non-empty array of values, got 0.5"),
    (_grid('name = "al-rl"\nparams = { rho0 = 1.0 }\ngrid = { rho0 = [0.5] }'), "`rho0` is in both params and grid"),
    ("seeds = 1\n[[experiment]]\nbudget = { iterations = 2 }\n[[experiment.algo]]\nname = \"al-rl\"\n",
     "[[experiment]] 1: missing `env` (required)"),
    (_grid().replace('env = "icrl/Grid-v0"', "env = 3"), "[[experiment]] 1: `env` must be a string, got 3"),
    ('seeds = 1\n[[experiment]]\nenv = "icrl/Grid-v0"\nbudget = { iterations = 2 }\nalgo = []\n',
     "no [[experiment.algo]] entries; add at least one"),
    ('include = ["tabulr"]\n', "include `tabulr`: no preset `tabulr`. Did you mean `tabular`?"),
    ('include = ["mine.toml"]\n', "includes itself:"),
]


@pytest.mark.parametrize(("body", "message"), PRESETS, ids=[m[:40] for _, m in PRESETS])
def test_malformed_presets_say_file_and_line_or_key(tmp_path, finished, capsys, body, message):
    path = _preset(tmp_path, body)
    with pytest.raises((KeyError, ValueError)) as caught:
        load_preset(str(path))
    assert str(caught.value).startswith(f"preset file {path}") and message in str(caught.value)
    assert message in _refused(finished, ["run", str(path)], capsys)


def test_smoke_marks_its_experiment_and_changes_no_run_id(tmp_path):
    plain = load_preset(str(_preset(tmp_path, _grid())))
    marked = load_preset(str(_preset(tmp_path, _grid(experiment="smoke = true"))))
    assert [s.run_id for s in marked.expand()] == [s.run_id for s in plain.expand()]
    assert [marked.is_smoke(s) for s in marked.expand()] == [True] and not plain.is_smoke(plain.expand()[0])
    # a run made with `--set learner_kwargs...` is still read as its experiment's (the report loads the plain preset)
    changed = with_overrides(marked, ["learner_kwargs.safety_epochs=3"]).expand()
    assert dict(changed[0].learner_kwargs) == {"safety_epochs": 3} and marked.is_smoke(changed[0])


def test_shipped_presets_pass_every_check():
    for name in ("tabular", "quick"):
        assert len(plan(load_preset(name)).specs) == len(load_preset(name).expand(resolve=ALGORITHMS.resolve))


def test_each_run_is_located_at_the_entry_that_wrote_it():
    """Two entries of one algorithm (the outer and the per-rollout Lagrangian) are told apart by their parameters."""
    for name in preset_names():
        preset = load_preset(name)
        specs = preset.expand(resolve=ALGORITHMS.resolve)
        for i, exp in enumerate(preset.experiments):
            for j, algo in enumerate(exp["algo"]):
                defaults = ALGORITHMS.get(algo["name"]).defaults  # a parameter at its `added` default is left out
                for params in _points(algo):
                    spec = next(s for s in specs if s.algo == algo["name"]
                                and s.env_id == exp["env"] and s.budget == Budget(**exp.get("budget", {}))
                                and dict(s.env_kwargs) == exp.get("env_kwargs", {})
                                and all(s.params.get(k, defaults.get(k)) == v for k, v in params.items()))
                    assert preset.locate(spec, defaults) == preset.where(i, j), (name, algo["name"], params)


def _points(algo: dict) -> list[dict]:
    return grid_points(algo.get("params", {}), algo.get("grid", {}))


# an env or a learner that does not fit: said before any training starts


def test_env_without_constraint_info_is_refused_before_training(tmp_path, finished, capsys):
    body = _grid(experiment='learner = "policy-iteration"').replace("icrl/Grid-v0", "CartPole-v1")
    err = _refused(finished, ["run", str(_preset(tmp_path, body))], capsys)
    assert "env `CartPole-v1` reports no info[\"constraint\"] nor info[\"cost\"] from step(), so `al-rl` cannot see the " \
           "constraint: return info[\"constraint\"] = h (<= 0 is safe) and info[\"cost\"] = max(h, 0) from step()" in err
    assert not (finished / "mine").exists()


def test_learner_that_cannot_act_in_the_action_space_is_refused_before_training(tmp_path, finished, capsys):
    body = _grid(experiment='learner = "DDPG"', budget="iterations = 2, steps_per_iter = 100")
    err = _refused(finished, ["run", str(_preset(tmp_path, body))], capsys)
    assert "learner `DDPG` cannot act in the action space Discrete(5) (Discrete); learners that can: A2C, ARS, DQN," in err
    assert not (finished / "mine").exists()


def test_an_experiment_on_an_env_without_a_default_learner_must_name_one(tmp_path, finished, capsys):
    body = _grid().replace("icrl/Grid-v0", "icrl/LinearSystem-v0")
    err = _refused(finished, ["run", str(_preset(tmp_path, body))], capsys)
    assert "(env icrl/LinearSystem-v0): no `learner`, and the env declares no default one: name one" in err
    assert load_preset(str(_preset(tmp_path, _grid()))).expand()[0].learner == "policy-iteration"  # the grid's own


def test_tabular_learner_on_a_continuous_env(tmp_path, finished, capsys):
    body = _grid(experiment='learner = "policy-iteration"').replace("icrl/Grid-v0", "icrl/LinearSystem-v0")
    err = _refused(finished, ["run", str(_preset(tmp_path, body))], capsys)
    assert "learner `policy-iteration` needs an env with a tabular `.model`; icrl/LinearSystem-v0 has none" in err


# out-of-tree algorithms that fail: the module and the error, and the rest of the benchmark still runs


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    """A folder on sys.path for user modules; their registrations and imports are undone afterwards."""
    monkeypatch.syspath_prepend(str(tmp_path / "plugins"))
    (tmp_path / "plugins").mkdir()
    names, errors = set(ALGORITHMS._specs), dict(ALGORITHMS.import_errors)
    yield tmp_path / "plugins"
    for name in set(ALGORITHMS._specs) - names:
        ALGORITHMS._specs.pop(name)
    ALGORITHMS.import_errors.clear()
    ALGORITHMS.import_errors.update(errors)
    for module in ("user_broken", "user_raises"):
        sys.modules.pop(module, None)


def test_an_entry_point_that_fails_to_import_leaves_out_only_its_algorithm(tmp_path, finished, plugin_dir, monkeypatch,
                                                                          capsys):
    (plugin_dir / "user_broken.py").write_text("import not_installed_dependency\n")
    dist = plugin_dir / "user_broken-0.1.dist-info"  # an installed plugin (a module given by --import that fails is an
    dist.mkdir()                                      # error: tests/test_cli_mistakes.py)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: user-broken\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[icrl_bench.algorithms]\nuser_broken = user_broken\n")
    monkeypatch.setattr(ALGORITHMS, "_loaded", False)
    body = _grid('name = "user-algo"') + '[[experiment.algo]]\nname = "lagrangian"\n'
    before = snapshot(finished)
    code = main(["run", str(_preset(tmp_path, body)), "--results", str(finished), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    failure = "module `user_broken` failed to import: ModuleNotFoundError: No module named 'not_installed_dependency'"
    assert "icrl-bench: warning: algorithm `user-algo` left out: no algorithm `user-algo`." in err and failure in err
    assert "done 1," in err  # lagrangian ran
    assert all(snapshot(finished)[path] == data for path, data in before.items())


def test_a_factory_that_raises_leaves_out_only_its_algorithm(tmp_path, finished, plugin_dir, capsys):
    (plugin_dir / "user_raises.py").write_text(textwrap.dedent("""
        from icrl_bench.suite.registry import register

        @register("user-raises")
        def user_raises(c: float = 1.0):
            '''Needs a licence server.'''
            raise RuntimeError("no licence server at localhost:27000")
    """))
    body = _grid('name = "user-raises"') + '[[experiment.algo]]\nname = "lagrangian"\n'
    code = main(["--import", "user_raises", "run", str(_preset(tmp_path, body)), "--results", str(finished), "--quiet"])
    err = capsys.readouterr().err
    assert code == 1
    assert "icrl-bench: warning: algorithm `user-raises` left out: algorithm `user-raises` (user_raises.user_raises) " \
           "failed to build: RuntimeError: no licence server at localhost:27000" in err
    assert "done 1," in err


def test_a_broken_entry_point_does_not_hide_the_builtins(tmp_path, monkeypatch, plugin_dir):
    (plugin_dir / "user_broken.py").write_text("raise ImportError('compiled for another Python')\n")
    dist = plugin_dir / "user_broken-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: user-broken\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[icrl_bench.algorithms]\nuser_broken = user_broken\n")
    monkeypatch.setattr(ALGORITHMS, "_loaded", False)
    assert "al-rl" in ALGORITHMS.names()
    assert ALGORITHMS.import_errors["user_broken"] == "ImportError: compiled for another Python"
    with pytest.raises(KeyError, match=re.escape("Not loaded: module `user_broken` failed to import: ImportError: compiled")):
        ALGORITHMS.get("user-algo")


def test_tiny_preset_is_valid(tmp_path):
    assert len(plan(load_preset(str(_preset(tmp_path, TINY_PRESET)))).specs) == 2


# mistakes that used to pass the pre-flight check and fail (or mislead) later


@pytest.fixture
def out_of_tree():
    """A registered out-of-tree algorithm that is no built-in outer loop: it yields no records."""

    @ALGORITHMS.register("test-out-of-tree")
    def factory(scale: float = 1.0):
        """Test-only: trains nothing."""
        return type("Nothing", (), {"run": lambda self, ctx: iter(())})()

    yield "test-out-of-tree"
    ALGORITHMS._specs.pop("test-out-of-tree", None)


@pytest.mark.parametrize(("experiment", "message"), [
    ('env = "icrl/Grdi-v0"', "no env `icrl/Grdi-v0`. Did you mean `icrl/Grid-v0`?"),
    ('learner = "PPOO"\nbudget = { iterations = 2, steps_per_iter = 1000 }', "no learner `PPOO`. Did you mean `PPO`?"),
    ('learner = "PPO"\nbudget = { iterations = 2, steps_per_iter = 2048 }\nlearner_kwargs = { gama = 0.9 }',
     "learner `PPO` has no option `gama` (in learner_kwargs). Did you mean `gamma`?"),
])
def test_an_out_of_tree_algorithm_gets_the_env_and_learner_checks(tmp_path, finished, capsys, out_of_tree, experiment,
                                                                  message):
    body = f'seeds = 1\n[[experiment]]\n{experiment}\n'
    body += "" if "env =" in experiment else 'env = "icrl/Grid-v0"\n'
    body += "" if "budget =" in experiment else "budget = { iterations = 2 }\n"
    err = _refused(finished, ["run", str(_preset(tmp_path, body + f'[[experiment.algo]]\nname = "{out_of_tree}"\n'))], capsys)
    assert message in err


LINEAR = 'env = "icrl/LinearSystem-v0"\nlearner = "{learner}"\nbudget = {{ iterations = 2, steps_per_iter = {steps} }}\n'
DEEP_MISTAKES = [
    (LINEAR.format(learner="TD3", steps=0), 'name = "lagrangian"',
     "budget.steps_per_iter = 0: learner `TD3` would train nothing in any outer iteration"),
    (LINEAR.format(learner="PPO", steps=100), 'name = "lagrangian"',
     "budget.steps_per_iter = 100 is not a multiple of PPO's rollout of 2048 steps (n_steps = 2048, 1 env): it collects "
     "whole rollouts, so its iterations would not take 100 steps each; set learner_kwargs.n_steps to a divisor of 100 "
     "(e.g. 100) or budget.steps_per_iter to a multiple of 2048"),
    (LINEAR.format(learner="TD3", steps=100).replace("LinearSystem", "ConstrainedPendulum"), 'name = "safety-layer"\n'
     'params = { model = "exact" }', "safety-layer model = 'exact' needs an env with `next_constraint_model"),
    (LINEAR.format(learner="TD3", steps=100), 'name = "safety-layer"\nparams = { signal = "constrant" }',
     "safety-layer `signal` = 'constrant': icrl/LinearSystem-v0's step() info has no `constrant`. Did you mean "
     "`constraint`? Its numeric entries: "),
    (LINEAR.format(learner="TD3", steps=100), 'name = "safety-layer"\nlearner_kwargs = { safety_model = "exact" }',
     "learner_kwargs `safety_model` is now the `safety-layer` algorithm's parameter `model`: move it there"),
    (LINEAR.format(learner="TD3", steps=100).replace("LinearSystem", "ConstrainedPendulum"), 'name = "safety-layer"\n'
     'params = { filter = "invariant" }', "safety-layer filter = 'invariant' (model = 'learned') needs an env declaring "
     "`invariant_set()`; icrl/ConstrainedPendulum-v0 has no `invariant_set`"),
    (LINEAR.format(learner="TD3", steps=100) + 'learner_kwargs = { tensorboard_log = "tb" }\n', 'name = "lagrangian"',
     "learner_kwargs `tensorboard_log` would log every run into one folder and make logging part of the run id: drop "
     "it and run with `icrl-bench run ... --learner-logs tensorboard`"),
]


@pytest.mark.parametrize(("experiment", "algo", "message"), DEEP_MISTAKES, ids=[m[:40] for *_, m in DEEP_MISTAKES])
def test_deep_learner_budget_and_safety_mistakes_are_refused_before_training(tmp_path, finished, capsys, experiment, algo,
                                                                             message):
    body = f"seeds = 1\n[[experiment]]\n{experiment}[[experiment.algo]]\n{algo}\n"
    assert message in _refused(finished, ["run", str(_preset(tmp_path, body))], capsys)


def test_every_unknown_parameter_is_listed_at_once(tmp_path, finished, capsys):
    body = _grid('name = "al-rl"\nparams = { rh0 = 1.0, lrr = 0.1 }') + '[[experiment.algo]]\nname = "lagrangian"\n' \
        'params = { lamm0 = -1.0 }\n'
    err = _refused(finished, ["run", str(_preset(tmp_path, body))], capsys)
    assert "icrl-bench: error: 2 mistakes, nothing was run:" in err
    assert "`al-rl` has no parameters `rh0` (did you mean `rho0`?), `lrr` (did you mean `lr`?). Valid: " in err
    assert "(`lagrangian`): `lagrangian` has no parameter `lamm0`. Did you mean `lam0`?" in err


def test_a_negative_run_timeout_is_refused(finished, capsys):
    for bad in ("-1", "0", "nan", "soon"):
        with pytest.raises(SystemExit):
            main(["run", "tabular", "--run-timeout", bad, "--results", str(finished)])
        assert "argument --run-timeout: must be a number of seconds > 0" in capsys.readouterr().err


def test_seeds_n_takes_the_first_n_listed_seeds(tmp_path, finished, capsys):
    preset = load_preset(str(_preset(tmp_path, _grid(top="seeds = [10, 20, 30]"))))
    assert sorted({s.seed for s in plan(preset, seeds=2).specs}) == [10, 20]
    err = _refused(finished, ["run", str(tmp_path / "mine.toml"), "--seeds", "4"], capsys)
    assert "--seeds 4: preset `mine` has 3 seeds (10, 20, 30); ask for at most 3, or list more seeds in the preset" in err


def test_a_run_named_twice_runs_once_and_says_so(tmp_path, capsys):
    body = _grid('name = "lagrangian"', top="seeds = 2") + '[[experiment.algo]]\nname = "lagrangian"\n'
    path = _preset(tmp_path, body)
    planned = plan(load_preset(str(path)))
    assert len(planned.specs) == 2 and len({s.run_id for s in planned.specs}) == 2
    assert len(planned.duplicates) == 2 and "is named 2 times in the preset (the same spec); it runs once" in \
        planned.duplicates[0]
    assert main(["run", str(path), "--results", str(tmp_path / "results"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "mine: 2 runs" in err and "done 2, skipped (already done) 0" in err and "it runs once" in err


# the preset's reference (what the report's probability-of-improvement table compares against)


@pytest.mark.parametrize(("reference", "said"), [
    ('{ name = "lagrangan" }', "reference `lagrangan` is no algorithm of the preset. Did you mean `lagrangian`?"),
    ('{ name = "lagrangian", params = { lam0 = -2.0 } }',
     "reference `lagrangian lam0=-2` matches none of the preset's `lagrangian` runs"),
    ('{ name = "lagrangian", colour = "red" }', "reference: unknown key `colour`"),
])
def test_a_reference_that_names_no_run_is_refused(tmp_path, finished, capsys, reference, said):
    body = _grid('name = "lagrangian"', top=f"seeds = 1\nreference = {reference}")
    assert said in _refused(finished, ["run", str(_preset(tmp_path, body))], capsys)


def test_a_reference_matches_with_the_defaults_a_spec_leaves_out(tmp_path):
    body = _grid('name = "lagrangian"\ngrid = { update_every = [0, 10] }',
                 top='seeds = 1\nreference = { name = "lagrangian", params = { update_every = 0, lam0 = 0.0 } }')
    preset = load_preset(str(_preset(tmp_path, body)))
    defaults = ALGORITHMS.get("lagrangian").defaults
    specs = preset.expand(resolve=ALGORITHMS.resolve)
    assert [preset.is_reference(s, defaults) for s in specs] == [True, False]
    assert "update_every" not in specs[0].params  # at its default: left out of the spec (and of the run id)
    assert preset.reference_label == "lagrangian lam0=0 update_every=0"
