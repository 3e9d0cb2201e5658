"""icrl-bench: a benchmark suite for instantaneously constrained RL (AL-RL against the Lagrangian, PID-Lagrangian,
reward shaping and safety layers). One import name; the folders `suite/`, `baselines/`, `envs/` and `reports/` of the
source tree install as `icrl_bench.suite`, `icrl_bench.baselines`, `icrl_bench.envs` and `icrl_bench.reports`.

The public API for plugins is here, each name imported on first use (so `import icrl_bench` stays cheap):
`register` and `ALGORITHMS` (the registry), the multiplier-rule interfaces `MultiplierRule`, `InLearnerRule`,
`ConstraintAware` (one multiplier per constraint) and `TrainingCosts`, the built-in rule `Multipliers` and loop
`MultiplierMethod`, what an algorithm sees and yields (`RunContext`, `RunSpec`, `Budget`, `Evaluation`,
`IterationRecord`), and the error types (`SuiteError`, `ParameterError`, with `check_range`).
"""

from __future__ import annotations

import importlib
from importlib import metadata
from typing import Any

_API = {
    "register": "icrl_bench.suite.registry",
    "ALGORITHMS": "icrl_bench.suite.registry",
    "MultiplierRule": "icrl_bench.baselines.multipliers",
    "InLearnerRule": "icrl_bench.baselines.multipliers",
    "TrainingCosts": "icrl_bench.baselines.multipliers",
    "ConstraintAware": "icrl_bench.baselines.multipliers",
    "Multipliers": "icrl_bench.baselines.multipliers",
    "MultiplierMethod": "icrl_bench.baselines.outer_loop",
    "Evaluation": "icrl_bench.baselines.solver",
    "RunContext": "icrl_bench.suite.context",
    "RunSpec": "icrl_bench.suite.spec",
    "Budget": "icrl_bench.suite.spec",
    "IterationRecord": "icrl_bench.suite.records",
    "SuiteError": "icrl_bench.suite.errors",
    "ParameterError": "icrl_bench.suite.errors",
    "check_range": "icrl_bench.suite.errors",
}
__all__ = sorted(_API)

try:
    __version__ = metadata.version("icrl-bench")
except metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"


def __getattr__(name: str) -> Any:
    if name in _API:
        value = getattr(importlib.import_module(_API[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'icrl_bench' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *_API])
