"""Speedup of the process executor over serial on a sweep of equal runs (run with --benchmark-enable -s).

Both sides run as the real command (`icrl-bench run`, imports included). The serial side gets one BLAS
thread, as every process worker does, so the ratio measures the parallelism alone: with the default
two OpenBLAS threads, serial runs on this 2-core machine were about 3x slower still (43 s vs 14 s).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

RUNS, WORKERS = 8, 2
ONE_THREAD = {var: "1" for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMEXPR_NUM_THREADS")}
SWEEP = f"""description = "equal runs for the executor speedup: al-rl on an 8x40 grid, about 4 s each"
seeds = {RUNS}
[[experiment]]
env = "icrl/Grid-v0"
env_kwargs = {{ rows = 8, cols = 40 }}
budget = {{ iterations = 60 }}
  [[experiment.algo]]
  name = "al-rl"
  params = {{ rho0 = 0.5 }}
"""


def _run(preset: Path, results: Path, *extra: str, env: dict[str, str] | None = None) -> float:
    start = time.perf_counter()
    command = [sys.executable, "-c", "import sys; from icrl_bench.suite.cli import main; sys.exit(main())",
               "run", str(preset), "--results", str(results), "--quiet", *extra]
    done = subprocess.run(command, env={**os.environ, **(env or {})}, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0 and f"done {RUNS}," in done.stderr, done.stderr
    return time.perf_counter() - start


def test_process_speedup_over_serial(benchmark: pytest.FixtureRequest, tmp_path: Path) -> None:
    preset = tmp_path / "sweep.toml"
    preset.write_text(SWEEP)
    load = os.getloadavg()[0]
    serial_s = _run(preset, tmp_path / "serial", "--executor", "serial", env=ONE_THREAD)
    process_s = benchmark.pedantic(_run, args=(preset, tmp_path / "process", "--executor", "process",
                                               "--workers", str(WORKERS)), rounds=1, iterations=1)
    ratio = serial_s / process_s
    benchmark.extra_info.update(serial_s=serial_s, process_s=process_s, speedup=ratio, runs=RUNS, workers=WORKERS,
                                cores=os.cpu_count(), load_before=load)
    print(f"\n{RUNS} equal runs: serial {serial_s:.2f} s, process x{WORKERS} {process_s:.2f} s, speedup {ratio:.2f} "
          f"(target >= 1.9 on 2 idle cores, issue 13; load average before {load:.2f}, after {os.getloadavg()[0]:.2f})")
