"""Time `icrl-bench status` on a store of a thousand runs (issue target: a second or two), beside one full read of
the same store (`runs_frame`, which parses every run's records) as the ratio's yardstick, timed in interleaved rounds
(tests/bench/_ratio.py)."""

import shutil
import time

from _ratio import interleaved

from icrl_bench.suite.execution import execute
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import RunSpec, load_preset
from icrl_bench.suite.status import store_status
from icrl_bench.suite.store import ResultsStore
from icrl_bench.suite.tables import runs_frame

RUNS = 1000


def _store(root) -> ResultsStore:
    """A thousand done runs: one tabular run computed, its folder copied under the run ids of other seeds."""
    store = ResultsStore(root)
    spec = load_preset("tabular").expand(resolve=ALGORITHMS.resolve)[0]
    assert execute(spec, store) == "done"
    for seed in range(1, RUNS):
        other = RunSpec.from_dict({**spec.to_dict(), "seed": seed})
        shutil.copytree(store.run(spec).path, store.run(other).path)
        store.run(other).write_spec(other)
    return store


def _timed(call, check) -> float:
    """Seconds of `call()`, whose result `check` asserts on."""
    t0 = time.perf_counter()
    result = call()
    seconds = time.perf_counter() - t0
    check(result)
    return seconds


def test_status_of_a_thousand_runs(benchmark, tmp_path):
    store = _store(tmp_path)

    def done(status) -> None:
        assert sum(status["tabular"].states.values()) == RUNS and status["tabular"].states["done"] == RUNS

    def read(frame) -> None:
        assert len(frame) == RUNS

    rounds = interleaved(benchmark, lambda: _timed(lambda: runs_frame(store, "tabular"), read),
                         lambda: _timed(lambda: store_status(store), done), rounds=3, warmup=0)
    benchmark.extra_info.update(status_s=rounds.median_b, full_read_s=rounds.median_a, **rounds.info("ratio"))
    print(f"\nstatus of {RUNS} runs: {rounds.median_b:.2f} s; a full read of the store (runs_frame): "
          f"{rounds.median_a:.2f} s (medians; full read / status {rounds.summary()})")
