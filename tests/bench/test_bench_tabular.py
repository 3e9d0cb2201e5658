"""Time the whole tabular sweep's computation (150 runs x 40 exact outer iterations), without the store."""

from pathlib import Path

from icrl_bench.suite.context import RunContext
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import load_preset


def _sweep(tmp: Path) -> tuple[int, int]:
    specs = load_preset("tabular").expand(resolve=ALGORITHMS.resolve)
    n = 0
    for i, spec in enumerate(specs):
        n += sum(1 for _ in ALGORITHMS.make(spec.algo, **spec.params).run(RunContext(spec, tmp / str(i))))
    return len(specs), n


def test_tabular_sweep(benchmark, tmp_path_factory):
    runs, n = benchmark.pedantic(lambda: _sweep(tmp_path_factory.mktemp("sweep")), rounds=3, iterations=1)
    assert n == runs * 40  # every run does its K = 40 exact outer iterations
    print(f"\ntabular sweep: {runs} runs, {n} outer iterations, mean {benchmark.stats.stats.mean:.2f} s per sweep")
