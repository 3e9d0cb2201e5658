"""Time `build_report` on the tabular preset at one seed (15 runs), and say where the seconds go (--benchmark-enable -s).

Cold builds write into a fresh folder (every figure drawn); warm builds rebuild into the same folder, where every
figure is fresh beside its data digest and is kept. The command as a user runs it (`icrl-bench report`, imports
included) is timed too, cold and warm, and one more cold build runs under cProfile to split it by phase (profiled
seconds run slower than plain ones; read them as shares). The machine is shared: take the fastest of the rounds.
"""

from __future__ import annotations

import cProfile
import os
import pstats
import subprocess
import sys
import time
from pathlib import Path

import pytest

from icrl_bench.reports.build import build_report
from icrl_bench.suite.cli import main
from icrl_bench.suite.store import ResultsStore

ROUNDS = 3
PHASES = {
    "read the store (runs, iterations, diagnostics, curves)": ("runs_frame", "iterations_frame", "diagnostics_columns",
                                                               "curves_frame", "rollouts_frame", "unreadable"),
    "claims": ("claims_frame",),
    "leaderboard intervals": ("leaderboard",),
    "aggregates (family IQM, probability of improvement)": ("family_frame", "improvement_frame"),
    "figures": ("_env_figures", "linear_system_from_envs"),
    "markdown and HTML": ("markdown", "html_page"),
}
"""Phase -> the functions `build_report` calls for it (their cumulative profiled time)."""


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> ResultsStore:
    """The tabular preset at one seed: 15 finished runs, as `icrl-bench run tabular --seeds 1` makes them."""
    root = tmp_path_factory.mktemp("report") / "results"
    assert main(["run", "tabular", "--seeds", "1", "--results", str(root), "--quiet"]) == 0
    return ResultsStore(root)


def _command(store: ResultsStore, out: Path) -> float:
    """Wall seconds of `icrl-bench report STORE --benchmark tabular --out OUT` in a new interpreter."""
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-c", "import sys; from icrl_bench.suite.cli import main; sys.exit(main())",
                           "report", str(store.root), "--benchmark", "tabular", "--out", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    return time.perf_counter() - t0


def _import_seconds() -> float:
    """Seconds to import `icrl_bench.reports.build` in a new interpreter (what every `report` command pays first)."""
    code = "import time; t = time.perf_counter(); import icrl_bench.reports.build; print(time.perf_counter() - t)"
    return float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)


def _phases(store: ResultsStore, out: Path) -> tuple[float, dict[str, float]]:
    """One cold build under cProfile: its profiled seconds and each phase's cumulative seconds."""
    profile = cProfile.Profile()
    t0 = time.perf_counter()
    profile.runcall(build_report, store, out, benchmark="tabular")
    total = time.perf_counter() - t0
    by_name: dict[str, float] = {}
    for (_, _, name), (_, _, _, cumulative, _) in pstats.Stats(profile).stats.items():  # type: ignore[attr-defined]
        by_name[name] = max(by_name.get(name, 0.0), cumulative)
    return total, {phase: sum(by_name.get(f, 0.0) for f in names) for phase, names in PHASES.items()}


def test_report_of_fifteen_one_seed_runs(benchmark: pytest.FixtureRequest, store: ResultsStore, tmp_path: Path) -> None:
    load = os.getloadavg()[0]
    rounds = 1 if benchmark.disabled else ROUNDS
    cold: list[float] = []
    warm: list[float] = []

    def both() -> None:
        """One cold build into a new folder, then one warm rebuild into it (alternating, so drift hits both)."""
        out = tmp_path / f"cold{len(cold)}"
        for times in (cold, warm):
            t0 = time.perf_counter()
            build_report(store, out, benchmark="tabular")
            times.append(time.perf_counter() - t0)

    benchmark.pedantic(both, rounds=rounds, iterations=1)
    command_cold = min(_command(store, tmp_path / f"cli{i}") for i in range(rounds))
    command_warm = min(_command(store, tmp_path / "cli0") for _ in range(rounds))
    imports = min(_import_seconds() for _ in range(rounds))
    profiled, phases = _phases(store, tmp_path / "profiled")
    benchmark.extra_info.update(cold_s=min(cold), warm_s=min(warm), command_cold_s=command_cold,
                                command_warm_s=command_warm, import_s=imports, load_before=load,
                                **{f"profiled {k}": v for k, v in phases.items()})
    print(f"\nreport of {len(list(store.runs('tabular')))} runs, fastest of {rounds} (load average before {load:.2f}, "
          f"after {os.getloadavg()[0]:.2f}):")
    print(f"  build_report cold (every figure drawn) {min(cold):.2f} s, warm (figures kept) {min(warm):.2f} s")
    print(f"  `icrl-bench report` cold {command_cold:.2f} s, warm {command_warm:.2f} s; of it importing "
          f"icrl_bench.reports.build {imports:.2f} s")
    print(f"  one cold build under cProfile, {profiled:.2f} s:")
    for phase, seconds in phases.items():
        print(f"    {phase:55} {seconds:6.2f} s  {seconds / profiled:5.1%}")
