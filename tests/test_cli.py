"""The `icrl-bench` command as a user types it: list, run, resume, export, report and its errors."""

import csv

from suite.cli import main

ITER_COLUMNS = {"run_id", "benchmark", "algo", "env_id", "seed", "rho0", "c_rho", "k", "env_steps", "lambda", "rho",
                "eval_return", "eval_violation", "eval_discounted_violation", "train_violation", "solved", "optimum",
                "dual", "dual_gap"}
RUN_COLUMNS = {"run_id", "benchmark", "algo", "env_id", "seed", "rho0", "c_rho", "status", "convergence_iteration",
               "convergence_steps", "cumulative_train_violation", "final_return", "final_violation", "wall_s"}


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
        "from baselines.multipliers import Multipliers\n"
        "from baselines.outer_loop import MultiplierMethod\n"
        "from suite.registry import register\n\n"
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
        from suite.registry import ALGORITHMS

        ALGORITHMS._specs.pop("user-shaping", None)
