"""Helpers of the JAX-learner tests (test_jax_solver, test_statewise_jax): a solver built as a run builds it, a run
executed to its end or stop, and its records without wall time. Imported after `jax_environment()` has set XLA's
flags, as those files do."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym

from icrl_bench.baselines import jax_solver as js
from icrl_bench.baselines.solver import make_solver
from icrl_bench.suite.context import RunContext
from icrl_bench.suite.execution import execute
from icrl_bench.suite.spec import RunSpec
from icrl_bench.suite.store import ResultsStore


def solver_of(spec: RunSpec, tmp_path: Path) -> js.JaxSolver:
    """The JAX solver of `spec`, checkpointing under `tmp_path`."""
    env = gym.make(spec.env_id, **spec.env_kwargs)
    solver = make_solver(RunContext(spec, tmp_path / "checkpoint"), env)
    env.close()
    assert isinstance(solver, js.JaxSolver)
    return solver


def records_of(store: ResultsStore, spec: RunSpec) -> list[dict[str, Any]]:
    """The stored records of `spec`'s run, wall time left out (the one field that differs between equal runs)."""
    return [{k: v for k, v in r.to_dict().items() if k != "wall_s"} for r in store.run(spec).records()]


def run_of(store: ResultsStore, spec: RunSpec, **kwargs: Any) -> str:
    """Execute `spec` into `store`; it must end done or interrupted (else its traceback is the failure)."""
    status = execute(spec, store, **kwargs)
    assert status in ("done", "interrupted"), store.run(spec).status().get("traceback")
    return status
