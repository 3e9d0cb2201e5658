"""`icrl-bench`: list what is registered, plan and run a preset into a results store, see where a store stands, build
reports, export tables."""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import traceback
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from icrl_bench.suite.errors import OutputError, SpecError, SuiteError, unknown
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import EXECUTORS, Preset, RunSpec, load_preset, preset_names
from icrl_bench.suite.store import ResultsStore, StoreWriteError

if TYPE_CHECKING:
    from icrl_bench.suite.checks import Plan

EXIT_LOCKED = 3
"""`run`'s exit status when every run it could run ended well but some were left to another process that holds them
(another `run` on the same store): the benchmark is not finished yet, so `run && report` reports no partial store."""


def _cmd_list(args: argparse.Namespace) -> int:
    import gymnasium as gym

    from icrl_bench import envs

    print("algorithms:")
    for spec in ALGORITHMS:
        defaults = ", ".join(f"{k}={v!r}" for k, v in spec.defaults.items()) or "no parameters"
        print(f"  {spec.name:<16} {defaults}\n  {'':<16} {spec.summary}")
    print("envs:")
    for env_id in [*envs.ICRL_IDS, *args.imported_envs]:
        spec = gym.spec(env_id)
        print(f"  {env_id:<32} {spec.entry_point}  (max_episode_steps={spec.max_episode_steps})")
    from icrl_bench.baselines.learner_catalog import listed_learner_names  # from source: no torch or JAX to import

    print("learners (`learner = ...` in a preset; sbx: ones with the `jax` extra):\n  " + ", ".join(listed_learner_names()))
    print("presets:")
    for name in preset_names():
        preset = load_preset(name)
        print(f"  {name:<16} {len(preset.expand(resolve=ALGORITHMS.resolve))} runs  {preset.description}")
    return 0


def _warn(message: str) -> None:
    print(f"icrl-bench: warning: {message}", file=sys.stderr)


def _warn_unreadable(store: ResultsStore, benchmark: str | None) -> None:
    for run, problem in store.unreadable(benchmark):
        _warn(f"unreadable run {run.path}, left out: {problem}; move the folder away to recompute it")


def _cmd_run(args: argparse.Namespace) -> int:
    from icrl_bench.suite.runner import run_benchmark

    _no_file_in_the_way("--results", Path(args.results))
    preset, planned = _planned(args)
    specs = planned.specs
    if not specs:
        raise SpecError(_nothing_to_run(preset, args, planned))
    _check_learner_logs(args.learner_logs, specs)
    store = ResultsStore(args.results)
    executor = args.executor or preset.executor
    if len(specs) >= PLAN_LINE_RUNS:
        from icrl_bench.suite.forecast import forecast, summary_line

        slots = _slots(executor, args.workers)
        print(summary_line(preset.name, specs, forecast(specs, store, slots), slots), file=sys.stderr)
    print(f"{preset.name}: {len(specs)} runs -> {store.root}/{preset.name}", file=sys.stderr)
    summary = run_benchmark(specs, store, quiet=args.quiet, executor=executor, workers=args.workers,
                            ray_address=args.ray_address, run_timeout=args.run_timeout, imports=args.imports,
                            learner_logs=args.learner_logs, origins=planned.origins)
    print(f"done {summary.done}, skipped (already done) {summary.skipped}, locked by another process {summary.locked}, "
          f"interrupted {summary.interrupted}, not started {summary.not_started}, failed {len(summary.failed)}, "
          f"unreadable {len(summary.unreadable)}", file=sys.stderr)
    if summary.failed:
        print(f"{len(summary.failed)} failed runs (traceback in each run's status.json):", file=sys.stderr)
    for spec, error in summary.failed:
        print(f"  FAILED {spec.label} {spec.env_id} seed={spec.seed} ({store.run(spec).path}): {error}", file=sys.stderr)
    for spec, problem in summary.unreadable:
        print(f"  UNREADABLE {spec.label} {spec.env_id} seed={spec.seed} ({store.run(spec).path}): {problem}; "
              f"not run, nothing overwritten: move the folder away to recompute it", file=sys.stderr)
    if summary.store_error:
        print(f"icrl-bench: error: {summary.store_error}", file=sys.stderr)
        return 1
    if summary.aborted or summary.interrupted or summary.not_started:
        cause = f" by {summary.aborted}" if summary.aborted else ""
        print(f"interrupted{cause}: {summary.interrupted} runs stopped (each resumes from its last finished iteration), "
              f"{summary.not_started} not started: run the same command again to resume", file=sys.stderr)
        return 143 if summary.aborted == "SIGTERM" else 130
    if not summary.ok or planned.left_out:
        return 1
    if summary.locked:
        print(f"{summary.locked} runs are being computed by another process on this store, so the benchmark is not "
              f"finished (exit status {EXIT_LOCKED}): run the same command again once that process is done",
              file=sys.stderr)
        return EXIT_LOCKED
    return 0


def _nothing_to_run(preset: Preset, args: argparse.Namespace, planned: Plan) -> str:
    """Why `run` has nothing to run: its algorithms were left out, the filters match no run, or the preset names none."""
    if planned.left_out:
        return f"nothing to run: every run of preset `{preset.name}` needs an algorithm left out (the warnings above)"
    filters = [f"{flag} {' '.join(names)}" for flag, names in (("--algo", args.algo), ("--env", args.env),
                                                              ("--learner", args.learner)) if names]
    if filters:
        return (f"nothing to run: no run of preset `{preset.name}` matches {' and '.join(filters)} "
                f"(`icrl-bench plan {args.preset}` lists its runs)")
    return f"nothing to run: preset `{preset.name}` names no runs"


def _check_learner_logs(formats: Sequence[str], specs: Sequence[RunSpec]) -> None:
    """Refuse --learner-logs where no run's learner writes a log (the suite's own solvers have none), rather than
    ignore it; where only some runs' learners do, say which write nothing."""
    from icrl_bench.baselines.solver import writes_learner_logs

    silent = [spec for spec in specs if not writes_learner_logs(spec.learner)] if formats else []
    if not silent:
        return
    learners = ", ".join(sorted({spec.learner for spec in silent}))
    if len(silent) == len(specs):
        raise SpecError(f"--learner-logs {' '.join(formats)}: no run would write a learner log: learner {learners} has "
                        f"no log of its own (the stable-baselines3 and SBX learners log); drop --learner-logs")
    _warn(f"--learner-logs: the {len(silent)} runs with learner {learners} write no learner log (it has none of its own)")


def _no_file_in_the_way(flag: str, folder: Path) -> None:
    """Raise OutputError when a file stands at `folder`, or above it, where the command would make or use a folder."""
    for path in (folder, *folder.parents):
        if os.path.isdir(path):
            return
        if os.path.lexists(path):
            where = "" if path == folder else f": `{path}`"
            raise OutputError(f"{flag} `{folder}`{where} is a file, not a folder")


def _writable_folder(flag: str, folder: Path) -> None:
    """Raise OutputError unless `folder` is, or can be made, a folder this process may write into."""
    _no_file_in_the_way(flag, folder)
    existing = next(path for path in (folder, *folder.parents) if os.path.isdir(path))
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{flag} `{folder}`: cannot write into `{existing}`: no permission, or a read-only filesystem")


def _writable_file(flag: str, path: Path) -> None:
    """Raise OutputError unless `path` can be written as a file: its folder exists and may be written, no folder at it."""
    if os.path.isdir(path):
        raise OutputError(f"{flag} `{path}` is a folder, not a file")
    folder = path.parent
    if not os.path.isdir(folder):
        _no_file_in_the_way(flag, folder)
        raise OutputError(f"{flag} `{path}`: its folder `{folder}` does not exist (create it first)")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputError(f"{flag} `{path}`: cannot write into `{folder}`: no permission, or a read-only filesystem")


def _existing_store(folder: str) -> ResultsStore:
    """The results store in `folder`, which must exist: a mistyped store path is a mistake, not an empty store."""
    root = Path(folder)
    if not root.is_dir():
        raise SpecError(f"results store `{root}` does not exist ({root.resolve()} is no folder)")
    return ResultsStore(root)


PLAN_LINE_RUNS = 20  # `run` of at least this many runs first prints the plan's one-line summary


def _slots(executor: str, workers: int | None) -> int:
    """How many runs the executor runs at once (serial: one; process and a local Ray: --workers, else the cores)."""
    return 1 if executor == "serial" else workers or os.cpu_count() or 1


def _planned(args: argparse.Namespace) -> tuple[Preset, Plan]:
    """The preset of `run` / `plan` with its --set overrides, checked and expanded; its warnings said."""
    from icrl_bench.suite.checks import plan_preset

    preset, planned = plan_preset(args.preset, args.set, algos=args.algo, envs=args.env, seeds=args.seeds,
                                   learners=args.learner)
    for message in planned.left_out + planned.duplicates:
        _warn(message)
    return preset, planned


def _cmd_plan(args: argparse.Namespace) -> int:
    from icrl_bench.suite.forecast import forecast, render

    _no_file_in_the_way("--results", Path(args.results))
    preset, planned = _planned(args)
    slots = _slots(args.executor or preset.executor, args.workers)
    print(render(preset.name, planned.specs, forecast(planned.specs, ResultsStore(args.results), slots), slots))
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    from icrl_bench.suite.status import render, store_status

    print(render(store_status(_existing_store(args.results_dir)), args.results_dir))
    return 0


@contextmanager
def _writing_into(out: Path) -> Iterator[None]:
    """A failed write into `out` (its checks passed) as one line with the path and the reason, not a traceback."""
    try:
        yield
    except OSError as exc:
        if exc.filename is None or not Path(exc.filename).is_relative_to(out):
            raise
        raise OutputError(f"--out `{out}`: cannot write {exc.filename}: {exc.strerror or exc}") from exc


def _cmd_report(args: argparse.Namespace) -> int:
    from icrl_bench.reports.build import build_report
    from icrl_bench.reports.selection import preset_selection

    store, out = _existing_store(args.results_dir), Path(args.out)
    _writable_folder("--out", out)
    selection = preset_selection(args.benchmark) if args.benchmark else None  # a preset path names its benchmark
    _warn_unreadable(store, selection.benchmark if selection else args.benchmark)
    with _writing_into(out):
        written = build_report(store, out, benchmark=args.benchmark, all_runs=args.all_runs, imports=args.imports)
    for path in written:
        print(path)
    return 0


def _cmd_summary(args: argparse.Namespace) -> int:
    from icrl_bench.reports.selection import preset_selection
    from icrl_bench.reports.summary import build_all

    store, out = _existing_store(args.results_dir), Path(args.out)
    _writable_folder("--out", out)
    for name in args.benchmark or [None]:
        selection = preset_selection(name) if name else None  # a preset path names its benchmark
        _warn_unreadable(store, selection.benchmark if selection else name)
    with _writing_into(out):
        written = build_all(store, out, benchmarks=args.benchmark or (), imports=args.imports)
    for path in written:
        print(path)
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from icrl_bench.suite.tables import iterations_frame, runs_frame

    store, out = _existing_store(args.results_dir), Path(args.out)
    _writable_file("--out", out)
    if args.benchmark and args.benchmark not in store.benchmarks():
        raise unknown("benchmark", args.benchmark, store.benchmarks(), f"In {store.root}")
    _warn_unreadable(store, args.benchmark)
    frame = iterations_frame(store, args.benchmark) if args.table == "iterations" else runs_frame(store, args.benchmark)
    try:
        frame.drop(columns=["params", "learner_kwargs", "env_kwargs"], errors="ignore").to_csv(out, index=False)
    except OSError as exc:  # the checks above passed, the write did not (a full disk, a race)
        raise OutputError(f"--out `{out}`: cannot write it: {exc.strerror or exc}") from exc
    print(f"{len(frame)} rows -> {args.out}", file=sys.stderr)
    return 0


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value}")
    return value


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds > 0, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a number of seconds > 0, got {text}")
    return value


LEARNER_LOGS = ("csv", "tensorboard", "json", "log")


def _learner_log(name: str) -> str:
    if name not in LEARNER_LOGS:
        raise argparse.ArgumentTypeError(str(unknown("learner log format", name, LEARNER_LOGS)))
    if name == "tensorboard" and importlib.util.find_spec("tensorboard") is None:
        raise argparse.ArgumentTypeError("tensorboard is not installed: pip install tensorboard, or log as csv")
    return name


def _executor(name: str) -> str:
    if name not in EXECUTORS:
        raise argparse.ArgumentTypeError(str(unknown("executor", name, EXECUTORS)))
    return name


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="icrl-bench", description=__doc__)
    parser.add_argument("--import", dest="imports", action="append", default=[], metavar="MODULE",
                        help="import MODULE first (registers out-of-tree algorithms or envs); one that fails to import "
                        "stops the command (exit status 2); repeatable")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="algorithms with their defaults, envs, presets").set_defaults(func=_cmd_list)

    run = sub.add_parser("run", help="run a preset (a shipped name or a .toml path) into the results store",
                         epilog=f"exit status: 0 every run is done; 1 some run failed, was unreadable or was left out, or "
                         f"the store could not be written; 2 a mistake in the preset or on the command line (nothing "
                         f"ran); {EXIT_LOCKED} the other runs ended well but some are being computed by another process "
                         f"on the same store (not finished yet: `run && report` stops); 130 Ctrl-C; 143 SIGTERM")
    plan = sub.add_parser("plan", help="what `run` would do: the preset's runs by env and configuration, which the store "
                          "has, and an estimate of the time from the store's measured rates of similar runs")
    for command in (run, plan):
        command.add_argument("preset")
        command.add_argument("--algo", action="append", help="only this algorithm (repeatable)")
        command.add_argument("--env", action="append", help="only this env id (repeatable)")
        command.add_argument("--learner", action="append",
                             help="only the runs on this inner learner, e.g. rejax:PPO (repeatable)")
        command.add_argument("--seeds", type=_positive_int,
                             help="only the first N of the preset's seeds (at most as many as it has)")
        command.add_argument("--results", default="results", help="results store folder (default: results)")
        command.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                             help="override a budget field, learner kwarg or env kwarg of every experiment (a TOML "
                             "value: --set budget.steps_per_iter=5000 --set learner_kwargs.learning_rate=1e-3), or "
                             "learner=NAME; checked like the preset; repeatable")
        command.add_argument("--executor", type=_executor,
                             help="serial (in this process), process (worker processes, one run at a time each) or "
                             "ray (one Ray task per run); default: the preset's `executor` (serial where it names none)")
        command.add_argument("--workers", type=_positive_int, help="runs at once (process: default the number of cores; "
                             "ray: CPUs of the local Ray started when no --ray-address)")
    plan.set_defaults(func=_cmd_plan)
    run.add_argument("--ray-address", help="join this Ray cluster (e.g. auto, or ray://head:10001) instead of a local Ray; "
                     "the results folder must be on a filesystem every node mounts")
    run.add_argument("--run-timeout", type=_positive_seconds, metavar="SECONDS",
                     help="a run that takes longer (in one attempt) is recorded as failed")
    run.add_argument("--learner-logs", type=_learner_log, action="append", default=[], metavar="FORMAT",
                     help="have each deep learner log into its run's folder (learner-logs/attempt-N): csv, "
                     "tensorboard (needs tensorboard), json or log, with lambda, rho, the training violation and the "
                     "surrogate under icrl/; changes no run id; repeatable")
    run.add_argument("--quiet", action="store_true",
                     help="no progress display (it is off anyway when stderr is not a terminal)")
    run.set_defaults(func=_cmd_run)

    status = sub.add_parser("status", help="per benchmark of a results store: runs done, running, stale, failed, "
                            "interrupted, with each failure's reason")
    status.add_argument("results_dir", nargs="?", default="results", help="results store folder (default: results)")
    status.set_defaults(func=_cmd_status)

    report = sub.add_parser("report", help="build the leaderboard report from a results store")
    report.add_argument("results_dir")
    report.add_argument("--out", default="reports/latest", help="output folder (default: reports/latest)")
    report.add_argument("--benchmark", help="only this benchmark (default: every benchmark in the store); when it names a "
                        "preset (a shipped name or a .toml path), only the runs of its current configurations")
    report.add_argument("--all-runs", action="store_true",
                        help="with a preset's --benchmark: also the store's runs the preset no longer names, labelled")
    report.set_defaults(func=_cmd_report)

    summary = sub.add_parser("summary", help="one report per benchmark of a results store, each in OUT/<benchmark>/ as "
                             "`report --benchmark` writes it, and OUT/index.md and OUT/index.html over them: each task's "
                             "ranked configurations, every claim's verdict on every task, the commits they were built at")
    summary.add_argument("results_dir")
    summary.add_argument("--out", default="reports", help="output folder (default: reports)")
    summary.add_argument("--benchmark", action="append", help="only this benchmark (a name, or a preset as for report; "
                         "repeat it for several; default: every benchmark in the store)")
    summary.set_defaults(func=_cmd_summary)

    export = sub.add_parser("export", help="write a table of the store as CSV (spec fields flattened: config_id, "
                            "params.*, learner, learner_kwargs.*, env_kwargs.*, budget_*; NaN where a field does not apply)")
    export.add_argument("results_dir")
    export.add_argument("--table", choices=["iterations", "runs"], required=True)
    export.add_argument("--out", required=True)
    export.add_argument("--benchmark")
    export.set_defaults(func=_cmd_export)
    for command in sub.choices.values():  # --import anywhere on the command line, also after the command's name
        command.add_argument("--import", dest="imports_after", action="append", default=[], metavar="MODULE",
                             help="import MODULE first (as before the command); repeatable")
    return parser


def _error(exc: Exception) -> None:
    """One line per mistake (a SpecError may hold several), each prefixed like argparse's own errors."""
    lines = str(exc).splitlines() or [type(exc).__name__]
    if len(lines) > 1:
        print(f"icrl-bench: error: {len(lines)} mistakes, nothing was run:", file=sys.stderr)
    for line in lines:
        print(f"icrl-bench: error: {line}", file=sys.stderr)


def _import_modules(args: argparse.Namespace) -> None:
    """Import every --import module (given before or after the command) from the current folder first, as Python's
    own `python -m` would; remember the env ids they register, for `list`. One that fails is a SpecError (exit 2):
    its algorithms and envs are unregistered first, and nothing runs."""
    import gymnasium as gym

    args.imports = [*args.imports, *getattr(args, "imports_after", [])]
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.insert(0, os.getcwd())
    before = set(gym.registry)
    for module in args.imports:
        envs = set(gym.registry)
        try:
            ALGORITHMS.import_module(module)  # what it registered before it failed is unregistered
        except Exception as exc:  # a module the user named that does not import is a mistake of the command line
            for env_id in set(gym.registry) - envs:
                del gym.registry[env_id]
            problem = " ".join(str(exc).split())
            raise SpecError(f"--import `{module}` failed: {type(exc).__name__}: {problem}; nothing was done (fix the module, "
                            f"or leave out --import {module})") from exc
    args.imported_envs = sorted(set(gym.registry) - before)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    args.imported_envs = []
    try:
        if args.imports or getattr(args, "imports_after", []):
            _import_modules(args)
        code = args.func(args)
        sys.stdout.flush()  # a reader that has gone shows here, inside this handler, not in the flush at exit
        return code
    except BrokenPipeError:  # `icrl-bench list | head`: the reader has gone, which is no error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except StoreWriteError as exc:
        _error(exc)
        return 1
    except KeyboardInterrupt:  # outside a benchmark's own handling (loading, reporting): no traceback
        print("icrl-bench: interrupted", file=sys.stderr)
        return 130
    except SuiteError as exc:  # a mistake in a preset, the command line or a store: one line per mistake
        _error(exc)
        return 2
    except Exception as exc:  # a bug, in the suite or in a plugin: keep the traceback, and say it is no user mistake
        traceback.print_exc()
        print(f"icrl-bench: internal error: {type(exc).__name__}: {exc}\nicrl-bench: this is a bug (of icrl-bench, or of "
              f"a module given to --import), not a mistake in the preset or command; the traceback is above",
              file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
