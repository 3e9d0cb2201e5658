"""`icrl-bench`: list what is registered, plan and run a preset into a results store, see where a store stands, build
reports, export tables."""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from icrl_bench.suite.errors import SpecError, SuiteError, unknown
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import EXECUTORS, Preset, load_preset, preset_names, with_overrides
from icrl_bench.suite.store import ResultsStore, StoreWriteError

if TYPE_CHECKING:
    from icrl_bench.suite.checks import Plan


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
    from icrl_bench.baselines.learners import learner_names

    print("learners (`learner = ...` in a preset; sbx: ones with the `jax` extra):\n  " + ", ".join(learner_names()))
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

    preset, planned = _planned(args)
    specs = planned.specs
    if not specs:
        print(f"nothing to run: preset `{preset.name}` has no runs for --algo {args.algo} --env {args.env}", file=sys.stderr)
        return 2
    store = ResultsStore(args.results)
    executor = args.executor or preset.executor
    if len(specs) >= PLAN_LINE_RUNS:
        from icrl_bench.suite.forecast import forecast, summary_line

        slots = _slots(executor, args.workers)
        print(summary_line(preset.name, specs, forecast(specs, store, slots), slots), file=sys.stderr)
    print(f"{preset.name}: {len(specs)} runs -> {store.root}/{preset.name}", file=sys.stderr)
    imports = [m for m in args.imports if m not in ALGORITHMS.import_errors]
    summary = run_benchmark(specs, store, quiet=args.quiet, executor=executor, workers=args.workers,
                            ray_address=args.ray_address, run_timeout=args.run_timeout, imports=imports,
                            learner_logs=args.learner_logs)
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
    return 0 if summary.ok and not planned.left_out else 1


PLAN_LINE_RUNS = 20  # `run` of at least this many runs first prints the plan's one-line summary


def _slots(executor: str, workers: int | None) -> int:
    """How many runs the executor runs at once (serial: one; process and a local Ray: --workers, else the cores)."""
    return 1 if executor == "serial" else workers or os.cpu_count() or 1


def _planned(args: argparse.Namespace) -> tuple[Preset, Plan]:
    """The preset of `run` / `plan` with its --set overrides, checked and expanded; its warnings said."""
    from icrl_bench.suite.checks import plan

    preset = with_overrides(load_preset(args.preset), args.set)
    planned = plan(preset, algos=args.algo, envs=args.env, seeds=args.seeds)
    for message in planned.left_out + planned.duplicates:
        _warn(message)
    return preset, planned


def _cmd_plan(args: argparse.Namespace) -> int:
    from icrl_bench.suite.forecast import forecast, render

    preset, planned = _planned(args)
    slots = _slots(args.executor or preset.executor, args.workers)
    print(render(preset.name, planned.specs, forecast(planned.specs, ResultsStore(args.results), slots), slots))
    return 0


def _cmd_status(args: argparse.Namespace) -> int:
    from icrl_bench.suite.status import render, store_status

    root = Path(args.results_dir)
    if not root.is_dir():
        raise SpecError(f"results store `{root}` does not exist ({root.resolve()} is no folder)")
    print(render(store_status(ResultsStore(root)), str(root)))
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from icrl_bench.reports.build import build_report
    from icrl_bench.reports.selection import preset_selection

    store = ResultsStore(args.results_dir)
    selection = preset_selection(args.benchmark) if args.benchmark else None  # a preset path names its benchmark
    _warn_unreadable(store, selection.benchmark if selection else args.benchmark)
    written = build_report(store, Path(args.out), benchmark=args.benchmark, all_runs=args.all_runs, imports=args.imports)
    for path in written:
        print(path)
    return 0


def _cmd_export(args: argparse.Namespace) -> int:
    from icrl_bench.suite.tables import iterations_frame, runs_frame

    store = ResultsStore(args.results_dir)
    if args.benchmark and args.benchmark not in store.benchmarks():
        raise unknown("benchmark", args.benchmark, store.benchmarks(), f"In {store.root}")
    _warn_unreadable(store, args.benchmark)
    frame = iterations_frame(store, args.benchmark) if args.table == "iterations" else runs_frame(store, args.benchmark)
    frame.drop(columns=["params", "learner_kwargs", "env_kwargs"], errors="ignore").to_csv(args.out, index=False)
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
                        help="import MODULE first (registers out-of-tree algorithms or envs); repeatable")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("list", help="algorithms with their defaults, envs, presets").set_defaults(func=_cmd_list)

    run = sub.add_parser("run", help="run a preset (a shipped name or a .toml path) into the results store")
    plan = sub.add_parser("plan", help="what `run` would do: the preset's runs by env and configuration, which the store "
                          "has, and an estimate of the time from the store's measured rates of similar runs")
    for command in (run, plan):
        command.add_argument("preset")
        command.add_argument("--algo", action="append", help="only this algorithm (repeatable)")
        command.add_argument("--env", action="append", help="only this env id (repeatable)")
        command.add_argument("--seeds", type=_positive_int,
                             help="only the first N of the preset's seeds (at most as many as it has)")
        command.add_argument("--results", default="results", help="results store folder (default: results)")
        command.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                             help="override a budget field, learner kwarg or env kwarg of every experiment (a TOML "
                             "value: --set budget.steps_per_iter=5000 --set learner_kwargs.learning_rate=1e-3), or "
                             "learner=NAME; checked like the preset; repeatable")
        command.add_argument("--executor", type=_executor,
                             help="serial (in this process), process (one process per run) or ray (one Ray task per "
                             "run); default: the preset's `executor` (serial where it names none)")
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
    own `python -m` would; remember the env ids they register, for `list`."""
    import gymnasium as gym

    args.imports = [*args.imports, *getattr(args, "imports_after", [])]
    if os.getcwd() not in sys.path and "" not in sys.path:
        sys.path.insert(0, os.getcwd())
    before = set(gym.registry)
    for module in args.imports:
        failure = ALGORITHMS.import_module(module)
        if failure:
            _warn(f"--import `{module}` failed: {failure}; what it registers is unavailable, everything else goes on")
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
