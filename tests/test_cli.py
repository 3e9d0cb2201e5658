"""The `icrl-bench` command as a user types it: list, run, resume, export, report and its errors."""

import csv
import os
import subprocess
import sys
from pathlib import Path

from icrl_bench.suite.cli import main

CLI = [sys.executable, "-c", "import sys; from icrl_bench.suite.cli import main; sys.exit(main())"]
ROOT = Path(__file__).resolve().parents[1]

ITER_COLUMNS = {"run_id", "benchmark", "algo", "env_id", "seed", "params.rho0", "params.c_rho", "k", "env_steps", "lam", "rho",
                "eval_return", "eval_violation", "eval_discounted_violation", "train_violation", "solved", "optimum",
                "dual", "dual_gap"}
RUN_COLUMNS = {"run_id", "benchmark", "algo", "env_id", "seed", "params.rho0", "params.c_rho", "status",
               "convergence_iteration", "convergence_steps", "cumulative_train_violation", "final_return", "final_violation",
               "wall_s"}


def test_list_shows_algorithms_envs_and_presets(capsys):
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    assert "al-rl" in out and "rho0=1.0" in out and "icrl/Grid-v0" in out and "tabular" in out


def test_run_export_report_end_to_end(tmp_path, capsys):
    results = str(tmp_path / "results")
    assert main(["run", "tabular", "--seeds", "1", "--algo", "al-rl", "--results", results, "--quiet"]) == 0
    assert "done 5" in capsys.readouterr().err
    assert main(["run", "tabular", "--seeds", "1", "--algo", "al-rl", "--results", results, "--quiet"]) == 0
    assert "done 0, skipped (already done) 5" in capsys.readouterr().err

    for table, columns, n in [("iterations", ITER_COLUMNS, 5 * 40), ("runs", RUN_COLUMNS, 5)]:
        out = tmp_path / f"{table}.csv"
        assert main(["export", results, "--table", table, "--out", str(out)]) == 0
        rows = list(csv.DictReader(out.open()))
        assert len(rows) == n and columns <= set(rows[0])

    report = tmp_path / "report"
    assert main(["report", results, "--out", str(report)]) == 0
    md = (report / "leaderboard.md").read_text()
    assert "rho0=1 |" in md and "| rank |" in md
    assert (report / "figures" / "tabular-icrl-grid-v0_return.png").stat().st_size > 1000


def test_errors_are_clear_and_exit_2(tmp_path, capsys):
    assert main(["run", "tabulr", "--results", str(tmp_path)]) == 2
    assert "Did you mean `tabular`?" in capsys.readouterr().err
    assert main(["run", "tabular", "--algo", "nope", "--results", str(tmp_path)]) == 2
    assert "--algo `nope` is not in preset `tabular`. Its algorithms: al-rl," in capsys.readouterr().err


def test_import_registers_an_out_of_tree_algorithm(tmp_path, monkeypatch, capsys):
    (tmp_path / "user_algo.py").write_text(
        "from icrl_bench.baselines.multipliers import Multipliers\n"
        "from icrl_bench.baselines.outer_loop import MultiplierMethod\n"
        "from icrl_bench.suite.registry import register\n\n"
        "@register('user-shaping')\n"
        "def user_shaping(c: float = 3.0):\n"
        "    '''Penalty 3.'''\n"
        "    return MultiplierMethod(Multipliers(lam=-c, dual_update=False))\n"
    )
    preset = tmp_path / "mine.toml"
    preset.write_text('seeds = 1\n[[experiment]]\nenv = "icrl/Grid-v0"\nbudget = { iterations = 2 }\n'
                      '[[experiment.algo]]\nname = "user-shaping"\n')
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        assert main(["--import", "user_algo", "run", str(preset), "--results", str(tmp_path / "r"), "--quiet"]) == 0
        assert "done 1" in capsys.readouterr().err
    finally:
        from icrl_bench.suite.registry import ALGORITHMS

        ALGORITHMS._specs.pop("user-shaping", None)


USER_ENV = """import gymnasium as gym

gym.register("user/Corridor-v0", entry_point="icrl_bench.envs.grid:GridEnv", kwargs={"rows": 3, "cols": 4})
"""


def test_import_works_from_the_current_folder_after_the_command_and_list_shows_its_envs(tmp_path):
    (tmp_path / "user_env.py").write_text(USER_ENV)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}  # the suite importable; the current folder is not on the path
    listed = subprocess.run([*CLI, "list", "--import", "user_env"], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert listed.returncode == 0, listed.stderr
    assert "user/Corridor-v0" in listed.stdout and "failed" not in listed.stderr


def test_list_into_a_closed_pipe_ends_quietly():
    command = f"{sys.executable} -c 'import sys; from icrl_bench.suite.cli import main; sys.exit(main())' list | head -1"
    done = subprocess.run(command, shell=True, capture_output=True, text=True, cwd=ROOT)
    assert done.stdout == "algorithms:\n" and "Traceback" not in done.stderr and "BrokenPipe" not in done.stderr


def test_export_of_a_benchmark_the_store_lacks_is_an_error(finished, tmp_path, capsys):
    assert main(["export", str(finished), "--table", "runs", "--out", str(tmp_path / "x.csv"), "--benchmark", "tinny"]) == 2
    assert "no benchmark `tinny`. Did you mean `tiny`? In " in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


def test_a_bug_keeps_its_traceback_and_is_not_reported_as_a_user_mistake(tmp_path, monkeypatch, capsys):
    def broken_plan(*args, **kwargs):
        return {}["a bug's KeyError"]

    monkeypatch.setattr("icrl_bench.suite.checks.plan", broken_plan)
    assert main(["run", "tabular", "--results", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err and "in broken_plan" in err
    assert "icrl-bench: internal error: KeyError: \"a bug's KeyError\"" in err and "this is a bug" in err
    assert "icrl-bench: error:" not in err
