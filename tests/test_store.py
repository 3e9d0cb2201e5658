"""The results store and runner: atomic records, no recomputation, failures isolated, resume from checkpoints."""

import json
import math

import pytest

from icrl_bench.baselines.multipliers import Multipliers
from icrl_bench.baselines.outer_loop import MultiplierMethod
from icrl_bench.suite.execution import execute
from icrl_bench.suite.records import IterationRecord
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.runner import run_benchmark
from icrl_bench.suite.spec import Budget, RunSpec, load_preset
from icrl_bench.suite.store import ResultsStore, atomic_write


def _spec(algo="al-rl", params=None, iterations=6, seed=0, benchmark="t"):
    resolved = ALGORITHMS.resolve(algo, {"rho0": 0.2} if params is None else params)
    return RunSpec(benchmark, algo, resolved, "icrl/Grid-v0", seed, Budget(iterations), learner="policy-iteration")


@pytest.fixture
def broken_algorithm():
    """A registered algorithm that raises in its second iteration."""

    class Broken(MultiplierMethod):
        def run(self, ctx):
            for record in super().run(ctx):
                if record.k == 1:
                    raise RuntimeError("boom at k=1")
                yield record

    ALGORITHMS.register("test-broken")(lambda: Broken(Multipliers()))
    yield "test-broken"
    ALGORITHMS._specs.pop("test-broken")


def test_atomic_write_replaces_whole_files(tmp_path):
    p = tmp_path / "a" / "f.json"
    atomic_write(p, "one")
    atomic_write(p, "two")
    assert p.read_text() == "two" and [x.name for x in p.parent.iterdir()] == ["f.json"]


def test_run_id_is_a_hash_of_the_resolved_spec():
    assert _spec().run_id == _spec().run_id
    assert _spec().run_id != _spec(seed=1).run_id != _spec(params={"rho0": 0.5}).run_id
    assert RunSpec.from_dict(json.loads(json.dumps(_spec().to_dict()))) == _spec()


def test_finished_runs_are_never_recomputed(tmp_path):
    store = ResultsStore(tmp_path)
    specs = load_preset("tabular").expand(seeds=2, resolve=ALGORITHMS.resolve)
    first = run_benchmark(specs, store, quiet=True)
    assert first.done == len(specs) and first.ok
    mtimes = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("iterations.jsonl")}
    second = run_benchmark(specs, store, quiet=True)
    assert second.done == 0 and second.skipped == len(specs)
    assert {p: p.stat().st_mtime_ns for p in tmp_path.rglob("iterations.jsonl")} == mtimes


def test_a_failed_run_is_recorded_and_the_others_go_on(tmp_path, broken_algorithm):
    store = ResultsStore(tmp_path)
    specs = [_spec(broken_algorithm, params={}), _spec()]
    summary = run_benchmark(specs, store, quiet=True)
    assert summary.done == 1 and len(summary.failed) == 1
    status = store.run(specs[0]).status()
    assert status["status"] == "failed" and "boom at k=1" in status["error"] and "Traceback" in status["traceback"]
    assert status["provenance"]["libraries"]["numpy"]
    assert len(store.run(specs[0]).records()) == 1  # what finished before the failure is kept
    assert store.run(specs[1]).status()["status"] == "done"


def test_resume_from_checkpoint_gives_the_uninterrupted_records(tmp_path, broken_algorithm):
    store = ResultsStore(tmp_path)
    full = _spec(iterations=8)
    execute(full, store)
    reference = [r.to_dict() for r in store.run(full).records()]

    interrupted = _spec(iterations=8, benchmark="t2")
    run = store.run(interrupted)
    algorithm = ALGORITHMS.make("al-rl", **interrupted.params)
    from icrl_bench.suite.context import RunContext

    gen = algorithm.run(RunContext(interrupted, run.checkpoint_dir))
    records = [next(gen) for _ in range(4)]
    next(gen, None)  # lets the loop checkpoint iteration 3 and compute iteration 4, which is then lost
    gen.close()
    run.write_spec(interrupted)
    run.write_records(records)
    assert execute(interrupted, store) == "done"
    resumed = [{**r.to_dict(), "wall_s": 0} for r in run.records()]
    assert resumed == [{**r, "wall_s": 0} for r in reference]
    assert json.loads((run.checkpoint_dir / "outer.json").read_text())["k"] == 7


def test_a_held_lock_skips_the_run(tmp_path):
    store = ResultsStore(tmp_path)
    spec = _spec()
    with store.run(spec).lock() as got:
        assert got
        assert execute(spec, store) == "locked"
    assert execute(spec, store) == "done"


def test_a_stopped_run_keeps_its_last_checkpoint_and_resumes_exactly(tmp_path):
    store = ResultsStore(tmp_path)
    reference, stopped = _spec(iterations=5), _spec(iterations=5, benchmark="t2")
    execute(reference, store)
    assert execute(stopped, store, should_stop=lambda: True) == "interrupted"
    run = store.run(stopped)
    assert [r.k for r in run.records()] == [0]
    assert json.loads((run.checkpoint_dir / "outer.json").read_text())["k"] == 0  # checkpointed before stopping
    assert execute(stopped, store) == "done"
    strip = [{**r.to_dict(), "wall_s": 0} for r in store.run(reference).records()]
    assert [{**r.to_dict(), "wall_s": 0} for r in run.records()] == strip


def test_an_artifact_is_a_plain_file_beside_the_records_never_one_of_the_stores_own(tmp_path):
    run = ResultsStore(tmp_path).run(_spec(iterations=2))
    run.path.mkdir(parents=True)
    run.write_artifact("rollout.jsonl", "{}\n")
    assert (run.path / "rollout.jsonl").read_text() == "{}\n"
    for bad in ("status.json", "../escape.txt", "checkpoint", ".lock"):
        with pytest.raises(ValueError, match="a plain file name"):
            run.write_artifact(bad, "x")


def test_each_iteration_appends_one_record_to_the_log_instead_of_rewriting_it(tmp_path):
    """The cost of a run stays linear in K: after the attempt's first record the log is only appended to (the same
    file, growing by one line), never replaced as a whole."""
    store, spec = ResultsStore(tmp_path), _spec(iterations=6)
    log = store.run(spec).path / "iterations.jsonl"
    seen: list[tuple[int, int]] = []

    def look() -> bool:  # asked after each record is written
        seen.append((log.stat().st_ino, len(log.read_text().splitlines())))
        return False

    assert execute(spec, store, should_stop=look) == "done"
    assert [n for _, n in seen] == [1, 2, 3, 4, 5, 6]
    assert len({inode for inode, _ in seen}) == 1  # one file throughout: appended, not replaced


def test_a_torn_last_line_from_a_kill_is_dropped_and_the_rerun_gives_the_uninterrupted_records(tmp_path):
    store = ResultsStore(tmp_path)
    reference, cut = _spec(iterations=6), _spec(iterations=6, benchmark="t2")
    execute(reference, store)
    run = store.run(cut)
    assert execute(cut, store, should_stop=lambda: len(run.records()) == 3) == "interrupted"
    full = (store.run(reference).path / "iterations.jsonl").read_text().splitlines(keepends=True)
    with open(run.path / "iterations.jsonl", "a") as f:  # what a kill -9 in the middle of the next append leaves
        f.write(full[3][:25])
    with open(run.path / "curve.jsonl", "a") as f:
        f.write('{"k": 3, "env_st')
    assert [r.k for r in run.records()] == [0, 1, 2] and run.problem() is None
    assert execute(cut, store) == "done"
    strip = [{**r.to_dict(), "wall_s": 0} for r in store.run(reference).records()]
    assert [{**r.to_dict(), "wall_s": 0} for r in run.records()] == strip
    assert (run.path / "iterations.jsonl").read_text().endswith("}\n") and run.problem() is None


def test_records_are_strict_json_with_null_for_what_is_undefined(tmp_path):
    """jq and JavaScript read the logs: no NaN literal; an undefined optional value is null, read back as NaN."""
    store, spec = ResultsStore(tmp_path), _spec(iterations=2)
    execute(spec, store)

    def refuse(constant: str) -> None:
        raise ValueError(f"{constant} is not JSON")

    text = (store.run(spec).path / "iterations.jsonl").read_text()
    rows = [json.loads(line, parse_constant=refuse) for line in text.splitlines()]
    assert all(isinstance(row["eval_return"], float) for row in rows)
    assert math.isnan(IterationRecord.from_dict({**rows[0], "dual": None}).dual)  # null is read as undefined


def test_records_of_the_schema_before_diagnostics_still_load(tmp_path):
    """Stores written when lam, rho, lams and projected_steps were record fields read them as diagnostics."""
    store, spec = ResultsStore(tmp_path), _spec(iterations=1)
    execute(spec, store)
    row = json.loads((store.run(spec).path / "iterations.jsonl").read_text().splitlines()[0])
    old = {k: v for k, v in row.items() if k != "diagnostics"} | {"lam": -0.5, "rho": 2.0, "lams": [-0.2, -0.3],
                                                                     "projected_steps": None}
    assert IterationRecord.from_dict(old).diagnostics == {"lam": -0.5, "rho": 2.0, "lam_g1": -0.2, "lam_g2": -0.3}
    assert IterationRecord.from_dict(old).flat()["lam_g2"] == -0.3
    with pytest.raises(ValueError, match="diagnostics"):
        IterationRecord.from_dict({**row, "diagnostics": {"lam": "big"}})
