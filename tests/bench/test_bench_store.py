"""A run's cost is linear in its outer iterations: one grid run (policy iteration, lagrangian) at K = 200 and at
K = 1600 through the store, interleaved rounds, the ratio of their wall times (linear is 8; the issue asks <= 10)."""

import time
from pathlib import Path

from icrl_bench.suite.execution import execute
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Budget, RunSpec
from icrl_bench.suite.store import ResultsStore

SHORT, LONG = 200, 1600


def _seconds(root: Path, iterations: int) -> float:
    """Wall time of one fresh grid run of `iterations` outer iterations, store writes included."""
    spec = RunSpec("k", "lagrangian", ALGORITHMS.resolve("lagrangian", {}), "icrl/Grid-v0", 0, Budget(iterations),
                   learner="policy-iteration")
    t0 = time.perf_counter()
    assert execute(spec, ResultsStore(root)) == "done"
    return time.perf_counter() - t0


def test_run_cost_is_linear_in_iterations(benchmark, tmp_path_factory):
    times: dict[int, list[float]] = {SHORT: [], LONG: []}

    def one_round() -> None:  # short and long alternate, so drift of the machine hits both alike
        for k in (SHORT, LONG):
            times[k].append(_seconds(tmp_path_factory.mktemp(f"k{k}"), k))

    benchmark.pedantic(one_round, rounds=3, iterations=1)
    short, long = min(times[SHORT]), min(times[LONG])
    ratios = sorted(b / a for a, b in zip(times[SHORT], times[LONG], strict=True))
    print(f"\none grid run: K={SHORT} {short:.2f} s, K={LONG} {long:.2f} s (fastest of 3); ratio {long / short:.2f} "
          f"(per round {', '.join(f'{r:.2f}' for r in ratios)}; linear is {LONG / SHORT:.0f}); "
          f"{1e3 * long / LONG:.2f} ms per iteration at K={LONG}")
    assert long / short <= 10
