"""Time `icrl-bench status` on a store of a thousand runs (issue target: a second or two), beside one full read of
the same store (`runs_frame`, which parses every run's records) as the ratio's yardstick."""

import shutil
import time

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


def test_status_of_a_thousand_runs(benchmark, tmp_path):
    store = _store(tmp_path)
    status = benchmark.pedantic(lambda: store_status(store), rounds=3, iterations=1)
    assert sum(status["tabular"].states.values()) == RUNS and status["tabular"].states["done"] == RUNS
    seconds = benchmark.stats.stats.mean
    t0 = time.perf_counter()
    assert len(runs_frame(store, "tabular")) == RUNS
    frame = time.perf_counter() - t0
    benchmark.extra_info.update(status_s=seconds, full_read_s=frame, ratio=frame / seconds)
    print(f"\nstatus of {RUNS} runs: {seconds:.2f} s; a full read of the store (runs_frame): {frame:.2f} s "
          f"({frame / seconds:.1f}x the status)")
