"""Speedup of the process executor over serial on a sweep of equal runs (run with --benchmark-enable -s).

Both sides run as the real command (`icrl-bench run`, imports included). The serial side gets one BLAS
thread, as every process worker does, so the ratio measures the parallelism alone: with the default
two OpenBLAS threads, serial runs on this 2-core machine were about 3x slower still (43 s vs 14 s). The sides run in
interleaved rounds after a warm-up round (tests/bench/_ratio.py: each round's serial and process sweeps back to back,
in alternating order), and the speedup is the median of the per-round ratios, printed with its spread; one pass of
one round each gave 1.66 and 1.69 here (issue 28 row 16).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _ratio import interleaved

RUNS, WORKERS, ROUNDS, WARMUP = 8, 2, 5, 1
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
    sweeps = iter(range(10**6))  # each sweep into a new store, so that every run is computed

    def serial() -> float:
        return _run(preset, tmp_path / f"serial{next(sweeps)}", "--executor", "serial", env=ONE_THREAD)

    def process() -> float:
        return _run(preset, tmp_path / f"process{next(sweeps)}", "--executor", "process", "--workers", str(WORKERS))

    rounds = interleaved(benchmark, serial, process, ROUNDS, WARMUP)
    benchmark.extra_info.update(**rounds.info("speedup"), runs=RUNS, workers=WORKERS, cores=os.cpu_count(),
                                load_before=load)
    print(f"\n{RUNS} equal runs: serial {rounds.median_a:.2f} s, process x{WORKERS} "
          f"{rounds.median_b:.2f} s (medians), speedup {rounds.summary()} (target >= 1.9 on 2 idle cores, "
          f"issue 13; load average before {load:.2f}, after {os.getloadavg()[0]:.2f})")
