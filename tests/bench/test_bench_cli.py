"""Time `icrl-bench list` (issue 28 row 14: it imported torch and JAX to print names, 8-12 s; target 1.5 s) beside
`icrl-bench --help` (the interpreter and the suite's own import: the floor), the two interleaved round by round so
that both see the same load of a shared machine."""

import statistics
import subprocess
import sys
import time
from pathlib import Path

CLI = str(Path(sys.executable).with_name("icrl-bench"))
ROUNDS = 5


def _seconds(*args: str) -> float:
    """Wall seconds of one `icrl-bench ARGS` in a fresh process."""
    t0 = time.perf_counter()
    subprocess.run([CLI, *args], check=True, capture_output=True)
    return time.perf_counter() - t0


def test_list_beside_help(benchmark):
    helps: list[float] = []
    benchmark.pedantic(lambda: _seconds("list"), setup=lambda: helps.append(_seconds("--help")), rounds=ROUNDS,
                       iterations=1)
    listed, helped = benchmark.stats.stats.median, statistics.median(helps)
    benchmark.extra_info.update(list_s=listed, help_s=helped, ratio=listed / helped)
    print(f"\nicrl-bench list: {listed:.2f} s, icrl-bench --help: {helped:.2f} s (medians of {ROUNDS} interleaved "
          f"rounds; list {listed / helped:.1f}x --help)")
    assert listed <= 1.5
