"""Which stored runs are smoke runs: their preset experiment says `smoke = true` (budget-limited, shown, not judged).

The mark lives in the preset, not in the run spec (so marking an experiment changes no run id): it is read at report
time from the preset of the benchmark's name, the experiment matched as `Preset.is_smoke` does.
"""

from __future__ import annotations

import logging

from icrl_bench.suite.errors import SpecError
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import load_preset
from icrl_bench.suite.store import ResultsStore

log = logging.getLogger(__name__)


def smoke_run_ids(store: ResultsStore, benchmark: str, preset: str | None = None) -> set[str]:
    """Run ids of `benchmark` whose experiment in `preset` (a name or .toml path; default the benchmark's name) says
    `smoke = true`; none when no such preset can be loaded."""
    try:
        loaded = load_preset(preset or benchmark)
    except (KeyError, SpecError) as exc:
        log.info("no preset for benchmark %s, so no smoke marks: %s", benchmark, exc)
        return set()
    if loaded.name != benchmark:
        return set()
    specs = {run.path.name: run.spec() for run in store.runs(benchmark)}
    return {run_id for run_id, spec in specs.items() if loaded.is_smoke(spec, ALGORITHMS.defaults_of(spec.algo))}
