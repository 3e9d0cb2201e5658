"""A new user's mistakes on the command line (issue 28), each caught before any training: one line
`icrl-bench: error: ...`, exit status 2, nothing stored lost; and what is no mistake but no finished store either."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest
from conftest import TINY_PRESET, snapshot

from icrl_bench.suite.cli import EXIT_LOCKED, main
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import load_preset
from icrl_bench.suite.store import ResultsStore

ROOT = Path(__file__).resolve().parents[1]


def _one_error(capsys: pytest.CaptureFixture[str]) -> str:
    """The one line of stderr (no traceback, no second line), without its `icrl-bench: error: ` prefix."""
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("icrl-bench: error: "), lines
    return lines[0].removeprefix("icrl-bench: error: ")


# row 4: output paths that cannot be written


def test_export_into_a_missing_folder_is_refused_before_writing(finished, tmp_path, capsys):
    out = tmp_path / "nodir" / "x.csv"
    before = snapshot(finished)
    assert main(["export", str(finished), "--table", "runs", "--out", str(out)]) == 2
    assert _one_error(capsys) == f"--out `{out}`: its folder `{out.parent}` does not exist (create it first)"
    assert not out.parent.exists() and snapshot(finished) == before


def test_export_onto_a_folder_is_refused(finished, tmp_path, capsys):
    assert main(["export", str(finished), "--table", "runs", "--out", str(tmp_path)]) == 2
    assert _one_error(capsys) == f"--out `{tmp_path}` is a folder, not a file"


def test_a_report_under_a_file_is_refused_before_writing(finished, tmp_path, capsys):
    (tmp_path / "afile").write_text("mine")
    out = tmp_path / "afile" / "rep"
    assert main(["report", str(finished), "--out", str(out)]) == 2
    assert _one_error(capsys) == f"--out `{out}`: `{tmp_path / 'afile'}` is a file, not a folder"
    assert (tmp_path / "afile").read_text() == "mine"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through permission bits")
def test_a_report_into_a_read_only_folder_is_refused_before_writing(finished, tmp_path, capsys):
    (tmp_path / "ro").mkdir(mode=0o555)
    try:
        assert main(["report", str(finished), "--out", str(tmp_path / "ro" / "rep")]) == 2
    finally:
        (tmp_path / "ro").chmod(0o755)
    assert _one_error(capsys) == (f"--out `{tmp_path / 'ro' / 'rep'}`: cannot write into `{tmp_path / 'ro'}`: no "
                                  f"permission, or a read-only filesystem")


# row 5: a store that does not exist


@pytest.mark.parametrize("command", [["export", "--table", "runs", "--out", "x.csv"], ["report", "--out", "rep"], ["status"]])
def test_a_store_that_does_not_exist_is_an_error_for_every_reader(tmp_path, monkeypatch, capsys, command):
    monkeypatch.chdir(tmp_path)
    assert main([command[0], "nonexistent", *command[1:]]) == 2
    assert _one_error(capsys) == f"results store `nonexistent` does not exist ({tmp_path / 'nonexistent'} is no folder)"
    assert list(tmp_path.iterdir()) == []


# row 8: an --import module that fails


@pytest.fixture
def plugin_dir(tmp_path, monkeypatch):
    """A folder on sys.path for user modules; whatever they register is undone afterwards."""
    monkeypatch.syspath_prepend(str(tmp_path / "plugins"))
    (tmp_path / "plugins").mkdir()
    names, envs = set(ALGORITHMS.names()), set(gym.registry)
    yield tmp_path / "plugins"
    for name in set(ALGORITHMS._specs) - names:
        ALGORITHMS._specs.pop(name)
    for env_id in set(gym.registry) - envs:
        del gym.registry[env_id]
    ALGORITHMS.import_errors.pop("user_half", None)
    sys.modules.pop("user_half", None)


def test_an_import_that_does_not_exist_stops_before_anything_runs(tmp_path, capsys):
    results = tmp_path / "r"
    code = main(["--import", "no_such_mod", "run", "tabular", "--algo", "lagrangian", "--seeds", "1",
                 "--results", str(results), "--quiet"])
    assert code == 2
    assert _one_error(capsys) == ("--import `no_such_mod` failed: ModuleNotFoundError: No module named 'no_such_mod'; "
                                  "nothing was done (fix the module, or leave out --import no_such_mod)")
    assert not results.exists()


HALF_MODULE = """import gymnasium as gym
from icrl_bench.baselines.multipliers import Multipliers
from icrl_bench.baselines.outer_loop import MultiplierMethod
from icrl_bench.suite.registry import register

@register("user-half")
def user_half(c: float = 1.0):
    '''Registered, then the module fails.'''
    return MultiplierMethod(Multipliers(lam=-c, dual_update=False))

gym.register("user/HalfGrid-v0", entry_point="icrl_bench.envs.grid:GridEnv")
raise RuntimeError("licence server unreachable")
"""


def test_a_module_that_fails_half_way_leaves_nothing_registered(tmp_path, plugin_dir, capsys):
    (plugin_dir / "user_half.py").write_text(HALF_MODULE)
    preset = tmp_path / "half.toml"
    preset.write_text('seeds = 1\n[[experiment]]\nenv = "icrl/Grid-v0"\nbudget = { iterations = 2 }\n'
                      '[[experiment.algo]]\nname = "user-half"\n[[experiment.algo]]\nname = "lagrangian"\n')
    results = tmp_path / "r"
    assert main(["--import", "user_half", "run", str(preset), "--results", str(results), "--quiet"]) == 2
    assert _one_error(capsys).startswith("--import `user_half` failed: RuntimeError: licence server unreachable; nothing")
    assert not results.exists()
    assert "user-half" not in ALGORITHMS.names() and "user/HalfGrid-v0" not in gym.registry
    assert "al-rl" in ALGORITHMS.names()  # the built-ins it imported stay


# row 11: --results that is a file


@pytest.mark.parametrize("command", ["run", "plan"])
def test_results_that_is_a_file_is_refused_before_the_plan_line(tmp_path, monkeypatch, capsys, command):
    monkeypatch.chdir(tmp_path)
    Path("afile").write_text("mine")
    assert main([command, "tabular", "--seeds", "1", "--results", "afile"]) == 2
    assert _one_error(capsys) == "--results `afile` is a file, not a folder"
    assert Path("afile").read_text() == "mine"


# row 12: runs left to another process


def test_runs_left_to_another_process_exit_with_their_own_status(tmp_path, capsys):
    preset = tmp_path / "tiny.toml"
    preset.write_text(TINY_PRESET)
    store = ResultsStore(tmp_path / "results")
    held = load_preset(str(preset)).expand(resolve=ALGORITHMS.resolve)[0]
    with store.run(held).lock() as mine:  # as another `run` on the same store holds it while computing it
        assert mine
        assert main(["run", str(preset), "--results", str(store.root), "--quiet"]) == EXIT_LOCKED == 3
    err = capsys.readouterr().err
    assert "done 1, skipped (already done) 0, locked by another process 1," in err
    assert ("1 runs are being computed by another process on this store, so the benchmark is not finished (exit "
            "status 3): run the same command again once that process is done") in err
    assert main(["run", str(preset), "--results", str(store.root), "--quiet"]) == 0
    assert "done 1, skipped (already done) 1, locked by another process 0," in capsys.readouterr().err


def test_run_help_documents_the_exit_statuses(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "exit status: 0 every run is done;" in out and "3 the other runs ended well but some are being computed" in out


# row 14: `list` imports no learner library


def test_list_imports_no_learner_library():
    code = ("import sys; from icrl_bench.suite.cli import main; main(['list']); "
            "print(sorted(m for m in ('torch', 'jax', 'stable_baselines3', 'sb3_contrib', 'sbx', 'highway_env', 'mujoco') "
            "if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    out = done.stdout.splitlines()
    assert out[-1] == "[]" and "PPO" in done.stdout and "icrl/Grid-v0" in done.stdout


def test_listed_learners_are_the_importable_ones():
    from icrl_bench.baselines.learner_catalog import listed_learner_names
    from icrl_bench.baselines.learners import learner_names

    assert listed_learner_names() == learner_names()


# row 17: nothing to run, learner logs nobody writes


def test_filters_that_leave_no_run_say_which(tmp_path, capsys):
    preset = tmp_path / "two.toml"
    preset.write_text('seeds = 1\n[[experiment]]\nenv = "icrl/Grid-v0"\nbudget = { iterations = 2 }\n'
                      '[[experiment.algo]]\nname = "lagrangian"\n'
                      '[[experiment]]\nenv = "icrl/GridTwoConstraints-v0"\nbudget = { iterations = 2 }\n'
                      '[[experiment.algo]]\nname = "al-rl"\n')
    code = main(["run", str(preset), "--algo", "al-rl", "--env", "icrl/Grid-v0", "--results", str(tmp_path / "r")])
    assert code == 2
    assert _one_error(capsys) == (f"nothing to run: no run of preset `two` matches --algo al-rl and --env icrl/Grid-v0 "
                                  f"(`icrl-bench plan {preset}` lists its runs)")
    assert not (tmp_path / "r").exists()
    code = main(["run", str(preset), "--env", "icrl/Grid-v0", "--learner", "policy-iteration",
                 "--results", str(tmp_path / "r")])
    assert code == 0 and (tmp_path / "r" / "two").is_dir()


def test_a_preset_that_names_no_runs_says_so(tmp_path, capsys):
    preset = tmp_path / "empty.toml"
    preset.write_text("seeds = 1\n")
    assert main(["run", str(preset), "--results", str(tmp_path / "r")]) == 2
    assert _one_error(capsys) == "nothing to run: preset `empty` names no runs"


def test_learner_logs_of_an_exact_solver_are_refused_before_training(tmp_path, capsys):
    code = main(["run", "tabular", "--algo", "lagrangian", "--seeds", "1", "--learner-logs", "csv",
                 "--results", str(tmp_path / "r"), "--quiet"])
    assert code == 2
    assert _one_error(capsys) == ("--learner-logs csv: no run would write a learner log: learner policy-iteration has no "
                                  "log of its own (the stable-baselines3 and SBX learners log); drop --learner-logs")
    assert not (tmp_path / "r").exists()


MIXED_PRESET = """seeds = 1
[[experiment]]
env = "icrl/Grid-v0"
learner = "policy-iteration"
budget = { iterations = 2 }
  [[experiment.algo]]
  name = "lagrangian"
[[experiment]]
env = "icrl/LinearSystem-v0"
learner = "PPO"
budget = { iterations = 1, steps_per_iter = 128 }
learner_kwargs = { n_steps = 128, batch_size = 64, n_epochs = 1, policy_kwargs = { net_arch = [16] } }
  [[experiment.algo]]
  name = "lagrangian"
"""


def test_learner_logs_of_a_preset_mixing_learners_name_the_runs_that_write_none(tmp_path, capsys):
    preset = tmp_path / "mixed.toml"
    preset.write_text(MIXED_PRESET)
    store = ResultsStore(tmp_path / "r")
    assert main(["run", str(preset), "--learner-logs", "csv", "--results", str(store.root), "--quiet"]) == 0
    assert ("icrl-bench: warning: --learner-logs: the 1 runs with learner policy-iteration write no learner log (it has "
            "none of its own)") in capsys.readouterr().err
    logged = {run.spec().learner: (run.path / "learner-logs").is_dir() for run in store.runs()}
    assert logged == {"policy-iteration": False, "PPO": True}
