"""Hostile files: a store that cannot be written or fills up, record files truncated, edited or of another schema,
names full of HTML and shell metacharacters, presets that try to run code. Each is detected and reported; nothing
computed before is lost, and the rest of the store still reports."""

from __future__ import annotations

import errno
import html
import json
import math
import os
import re
import shlex
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from conftest import TINY_PRESET, snapshot

from icrl_bench.reports.build import build_report
from icrl_bench.suite.cli import main
from icrl_bench.suite.errors import SpecError
from icrl_bench.suite.execution import execute
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, RunSpec, load_preset
from icrl_bench.suite.store import ResultsStore, RunDir, StoreWriteError
from icrl_bench.suite.tables import runs_frame


def _runs(store: Path) -> dict[str, RunDir]:
    """The tiny benchmark's runs by algorithm."""
    return {run.spec().algo: run for run in ResultsStore(store).folders("tiny")}


def _strip(records: list[Any]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.to_dict().items() if k != "wall_s"} for r in records]


# a store that cannot be written, a disk that fills up


def test_a_store_under_a_file_is_refused_before_anything_runs(tmp_path, finished, capsys):
    (tmp_path / "afile").write_text("not a folder")
    results = tmp_path / "afile" / "results"
    assert main(["run", str(tmp_path / "tiny.toml"), "--results", str(results), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err == f"icrl-bench: error: --results `{results}`: `{tmp_path / 'afile'}` is a file, not a folder\n"


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through permission bits")
def test_a_read_only_store_is_refused_before_anything_runs(tmp_path, finished, capsys):
    before = snapshot(finished)
    finished.chmod(0o555)
    try:
        assert main(["run", str(tmp_path / "tiny.toml"), "--results", str(finished), "--quiet"]) == 1
    finally:
        finished.chmod(0o755)
    assert "Permission denied (no permission: fix the folder's permissions" in capsys.readouterr().err
    assert snapshot(finished) == before


class _FullDisk:
    """`os.fdopen` for suite.store: once `full` is set, every write raises ENOSPC, as on a full filesystem."""

    def __init__(self, real: Callable[..., Any]) -> None:
        self.real, self.full = real, False

    def __call__(self, fd: int, *args: Any, **kwargs: Any) -> Any:
        f = self.real(fd, *args, **kwargs)
        if self.full:
            def write(text: str) -> int:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

            f.write = write
        return f


@pytest.fixture
def disk(monkeypatch) -> _FullDisk:
    full = _FullDisk(os.fdopen)
    monkeypatch.setattr("icrl_bench.suite.store.os.fdopen", full)
    return full


def _grow_spec(benchmark: str = "grow") -> RunSpec:
    return RunSpec(benchmark, "al-rl", ALGORITHMS.resolve("al-rl", {"rho0": 0.5}), "icrl/Grid-v0", 0, Budget(4),
                   learner="policy-iteration")


def test_a_disk_that_fills_mid_run_keeps_every_record_and_the_run_resumes(tmp_path, finished, disk):
    before, store, spec = snapshot(finished), ResultsStore(finished), _grow_spec()

    def fill_at_iteration_2(info: dict[str, Any]) -> None:
        disk.full = disk.full or info["k"] == 2

    with pytest.raises(StoreWriteError) as caught:
        execute(spec, store, progress=fill_at_iteration_2)
    assert str(caught.value).startswith(f"cannot write {store.run(spec).path}/")
    assert "No space left on device (the disk is full: free space on it, or choose another folder); everything " \
           "written before is kept: run the same command again to go on" in str(caught.value)
    assert [r.k for r in store.run(spec).records()] == [0, 1]  # the write that failed left the old file whole
    assert snapshot(finished).items() >= before.items()  # the finished runs are untouched
    assert store.run(spec).problem() is None and store.run(spec).status()["status"] == "running"
    disk.full = False
    assert execute(spec, store) == "done"
    reference = ResultsStore(tmp_path / "reference")
    execute(spec, reference)
    assert _strip(store.run(spec).records()) == _strip(reference.run(spec).records())


def test_a_full_disk_stops_the_command_and_loses_nothing(tmp_path, finished, disk, capsys):
    before = snapshot(finished)
    disk.full = True
    preset = tmp_path / "more.toml"
    preset.write_text(TINY_PRESET.replace("iterations = 3", "iterations = 5"))
    assert main(["run", str(preset), "--results", str(finished), "--quiet"]) == 1
    assert "No space left on device (the disk is full: free space on it" in capsys.readouterr().err
    assert snapshot(finished) == before
    disk.full = False
    assert main(["run", str(preset), "--results", str(finished), "--quiet"]) == 0


# record files truncated, edited by hand, or of another schema


def _truncate(run: RunDir) -> None:
    path = run.path / "iterations.jsonl"
    path.write_bytes(path.read_bytes()[:-40])


def _garble_second_line(run: RunDir) -> None:
    path = run.path / "iterations.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text(lines[0] + lines[1][:30] + "\n" + "".join(lines[2:]))


def _edit_record(line: int, **changes: Any) -> Callable[[RunDir], None]:
    def edit(run: RunDir) -> None:
        path = run.path / "iterations.jsonl"
        rows = [json.loads(x) for x in path.read_text().splitlines()]
        rows[line] = {k: v for k, v in {**rows[line], **changes}.items() if v is not ...}
        path.write_text("".join(json.dumps(r) + "\n" for r in rows))

    return edit


def _edit_json(name: str, **changes: Any) -> Callable[[RunDir], None]:
    def edit(run: RunDir) -> None:
        path = run.path / name
        path.write_text(json.dumps({**json.loads(path.read_text()), **changes}))

    return edit


def _swap_lines(run: RunDir) -> None:
    path = run.path / "iterations.jsonl"
    lines = path.read_text().splitlines(keepends=True)
    path.write_text(lines[1] + lines[0] + "".join(lines[2:]))


def _drop_last_line(run: RunDir) -> None:
    path = run.path / "iterations.jsonl"
    path.write_text("".join(path.read_text().splitlines(keepends=True)[:-1]))


DAMAGE = [
    (_truncate, r"iterations.jsonl line 3: torn \(the file ends inside it\) but status.json says `done`: truncated or "
                r"edited by hand"),
    (_garble_second_line, r"iterations.jsonl line 2: not valid JSON \(.+\): truncated or edited by hand"),
    (_edit_record(1, eval_violation=math.nan), r"iterations.jsonl line 2: fields eval_violation are not finite"),
    (_edit_record(1, eval_return=None), r"iterations.jsonl line 2: field `eval_return` = None is not a number"),
    (_edit_record(0, dual=math.inf), r"iterations.jsonl line 1: fields dual are infinite \(an undefined value is null\)"),
    (lambda run: (run.path / "spec.json").unlink(),
     r"spec.json is missing \(deleted or moved\?\) but the folder holds status.json, iterations.jsonl, curve.jsonl, "
     r"checkpoint: without its spec"),
    (_edit_record(0, eval_return="oops"), r"iterations.jsonl line 1: field `eval_return` = 'oops' is not a number"),
    (_edit_record(1, note="good run"), r"iterations.jsonl line 2: unknown fields note \(a newer record schema, or edited"),
    (_edit_record(2, k=2.5), r"iterations.jsonl line 3: field `k` = 2.5 is not an integer"),
    (_swap_lines, r"iterations.jsonl line 1: k = 1, expected 0 \(iterations 0, 1, ... in order\)"),
    (_drop_last_line, r"iterations.jsonl: holds 2 of the run's 3 iterations, but status.json says `done`"),
    (_edit_json("spec.json", seed=7), r"spec.json: its spec hashes to [0-9a-f]{16}, not to its folder name [0-9a-f]{16} "
                                      r"\(edited by hand, or moved\)"),
    (_edit_json("spec.json", algorithm="x"), r"spec.json: not a run spec \(TypeError: .*unexpected keyword argument "
                                             r"'algorithm'\)"),
    (_edit_json("spec.json", seed=-1), r"spec.json: not a run spec \(ValueError: seed must be an integer >= 0, got -1\)"),
    (_edit_json("status.json", status="finished"), r"status.json: `status` must be one of done, failed, interrupted, new, "
                                                   r"running, not 'finished'"),
    (lambda run: (run.path / "curve.jsonl").write_text("{\"k\": 0, \"env_st"), r"curve.jsonl line 1: torn"),
    (lambda run: (run.path / "curve.jsonl").write_text("{\"k\": 0, \"env_st\n"), r"curve.jsonl line 1: not valid JSON"),
    (lambda run: (run.path / "status.json").write_text(""), r"status.json: not valid JSON at line 1, column 1"),
    # from an older schema: the store's schema number, or a record layout that lacks today's fields
    (_edit_json("status.json", schema=0), r"status.json: written with an older store schema \(0\); this icrl-bench reads "
                                          r"schema 1: report it with the icrl-bench that wrote it, or recompute it"),
    (_edit_record(0, eval_discounted_violation=...), r"iterations.jsonl line 1: fields eval_discounted_violation missing "
                                                     r"\(an older record schema, or edited by hand\)"),
    (_edit_json("status.json", schema=2), r"status.json: written with a newer \(or unknown\) store schema \(2\)"),
]


@pytest.mark.parametrize(("damage", "message"), DAMAGE, ids=[m[:36] for _, m in DAMAGE])
def test_a_damaged_run_is_reported_never_mixed_in_and_the_rest_still_reports(tmp_path, finished, capsys, damage, message):
    runs = _runs(finished)
    damage(runs["lagrangian"])
    store = ResultsStore(finished)
    [(run, problem)] = store.unreadable()
    assert run.path == runs["lagrangian"].path and re.match(message, problem), problem
    assert list(runs_frame(store).algo) == ["al-rl"]  # the damaged run is left out, the other one reports

    assert main(["report", str(finished), "--out", str(tmp_path / "site")]) == 0
    err = capsys.readouterr().err
    assert f"icrl-bench: warning: unreadable run {run.path}, left out: {problem}; move the folder away to recompute it" in err
    board = (tmp_path / "site" / "leaderboard.md").read_text()
    assert "| 1 | al-rl |" in board and "lagrangian" not in board
    assert f"- **left out**: unreadable run tiny/{run.path.name}: " in board

    assert main(["export", str(finished), "--table", "runs", "--out", str(tmp_path / "runs.csv")]) == 0
    assert f"warning: unreadable run {run.path}, left out" in capsys.readouterr().err
    assert len((tmp_path / "runs.csv").read_text().splitlines()) == 2  # the header and the readable run

    damaged = snapshot(run.path)
    assert main(["run", str(tmp_path / "tiny.toml"), "--results", str(finished), "--quiet"]) == 1
    err = capsys.readouterr().err
    label = "lagrangian lam0=0 lr=0.01 icrl/Grid-v0 seed=0"
    assert f"UNREADABLE {label} ({run.path}): {problem}; not run, nothing overwritten" in err
    assert "skipped (already done) 1" in err
    assert snapshot(run.path) == damaged  # the evidence is kept as it was


def test_a_finished_run_whose_spec_was_deleted_is_unreadable_everywhere_never_done(tmp_path, finished, capsys):
    run = _runs(finished)["lagrangian"]
    (run.path / "spec.json").unlink()
    assert main(["status", str(finished)]) == 0
    out = capsys.readouterr().out
    assert "tiny: 2 runs: done 1, unreadable 1" in out and f"  UNREADABLE {run.path}: spec.json is missing" in out
    assert main(["plan", str(tmp_path / "tiny.toml"), "--results", str(finished)]) == 0
    assert "unreadable" in capsys.readouterr().out
    assert main(["run", str(tmp_path / "tiny.toml"), "--results", str(finished), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "done 0, skipped (already done) 1," in err and "unreadable 1" in err and "UNREADABLE lagrangian" in err
    assert not (run.path / "spec.json").exists()  # left as it was, never rewritten


def test_a_store_with_nothing_readable_says_so(tmp_path, finished):
    for run in _runs(finished).values():
        _truncate(run)
    with pytest.raises(ValueError, match=r"no readable runs in .* \(2 unreadable: iterations.jsonl line 3: torn"):
        build_report(ResultsStore(finished), tmp_path / "site")


# names with HTML and shell metacharacters: text in the reports, never run


def test_metacharacters_in_names_are_shown_as_text_and_never_run(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    name = "<img src=x onerror=alert(1)> $(touch PWNED) `touch PWNED2`; rm -rf x & <script>"
    preset = tmp_path / f"{name}.toml"
    preset.write_text(TINY_PRESET)
    results, out = tmp_path / "r $(touch PWNED3)", tmp_path / "site'; touch PWNED4; '"
    assert main(["run", str(preset), "--results", str(results), "--quiet"]) == 0
    assert main(["report", str(results), "--out", str(out)]) == 0
    page, board = (out / "index.html").read_text(), (out / "leaderboard.md").read_text()
    assert "<img src=x" not in page and "<script>" not in page and "<img" not in board and "<script>" not in board
    assert html.escape(name, quote=False) in page
    assert "## Benchmark &lt;img src=x onerror=alert(1)> $(touch PWNED) \\`touch PWNED2\\`; rm -rf x &amp; &lt;script>" \
        in board
    command = re.search(r"by: (.*?) \(icrl-bench \d", html.unescape(page)).group(1)
    assert shlex.split(command) == ["icrl-bench", "report", str(results), "--out", str(out)]
    echoed = subprocess.run(["bash", "-c", "printf '%s\\n' " + command.removeprefix("icrl-bench ")], cwd=tmp_path,
                            capture_output=True, text=True, check=True).stdout.splitlines()
    assert echoed == ["report", str(results), "--out", str(out)]  # pasted into a shell, it runs nothing else
    assert not [p for p in tmp_path.rglob("PWNED*")]


# presets are data: loading (or running) one never imports or runs code


@pytest.fixture
def trap(tmp_path, monkeypatch) -> Path:
    """A module that, if anything imported it, would leave a marker file."""
    marker = tmp_path / "IMPORTED"
    (tmp_path / "trap_module.py").write_text(f"open({str(marker)!r}, 'w').close()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield marker
    sys.modules.pop("trap_module", None)


GRID = 'env = "icrl/Grid-v0"'
TRAPS = [
    ('env = "trap_module:Evil-v0"', "al-rl", "env `trap_module:Evil-v0` names a module to import (`trap_module`); a preset "
                                             "is data and imports no code: register the env in a module given to "
                                             "`icrl-bench --import trap_module` and use its plain id"),
    (f'{GRID}\nlearner = "trap_module:Learner"', "al-rl", "no learner `trap_module:Learner`."),
    (f'{GRID}\nlearner = "PPO"\nlearner_kwargs = {{ policy = "trap_module.Policy" }}', "al-rl",
     "Policy trap_module.Policy unknown"),
    (GRID, "__import__('trap_module')", "no algorithm `__import__('trap_module')`."),
]


@pytest.mark.parametrize(("experiment", "algo", "message"), TRAPS, ids=["env", "learner", "policy", "algorithm"])
def test_a_preset_never_imports_what_it_names(tmp_path, trap, finished, capsys, experiment, algo, message):
    preset = tmp_path / "trap.toml"
    preset.write_text(f'description = "__import__(\'trap_module\')"\nseeds = 1\n[[experiment]]\n{experiment}\n'
                      f'budget = {{ iterations = 2, steps_per_iter = 10 }}\n[[experiment.algo]]\nname = "{algo}"\n')
    before = snapshot(finished)
    assert main(["run", str(preset), "--results", str(finished), "--quiet"]) == 2
    assert message in capsys.readouterr().err
    assert not trap.exists() and "trap_module" not in sys.modules
    assert snapshot(finished) == before


def test_include_names_a_preset_never_a_module(tmp_path, trap):
    preset = tmp_path / "inc.toml"
    preset.write_text('include = ["trap_module"]\n')
    with pytest.raises(SpecError, match=re.escape("include `trap_module`: no preset `trap_module`.")):
        load_preset(str(preset))
    assert not trap.exists() and "trap_module" not in sys.modules
