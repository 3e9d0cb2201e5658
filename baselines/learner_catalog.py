"""The learner names a preset may give, read from the learner libraries' source without importing them: `icrl-bench
list` shows them in a fraction of a second, where importing torch and JAX takes seconds. `learners.learner_names`
is the imported truth (tests/test_cli_mistakes.py checks that the two agree)."""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

from icrl_bench.baselines.solver import own_learners, prefixed_learners

_PACKAGES = (("stable_baselines3", ""), ("sb3_contrib", ""), ("sbx", "sbx:"))
"""The learner libraries, each with the prefix of its names in a preset."""


def _exported_algorithms(package: str) -> list[str]:
    """The algorithm classes `package` exports: the names of its `__all__` that its `__init__` imports from a
    subpackage of its own (`from stable_baselines3.ppo import PPO`; helpers come from deeper modules); [] when it is
    not installed."""
    spec = importlib.util.find_spec(package)
    if spec is None or spec.origin is None:
        return []
    tree = ast.parse(Path(spec.origin).read_text(encoding="utf-8"))
    exported: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "__all__" for t in node.targets):
            exported = set(ast.literal_eval(node.value))
    return [alias.asname or alias.name for node in tree.body if isinstance(node, ast.ImportFrom)
            and (node.module or "").count(".") == 1 and (node.module or "").startswith(package + ".")
            for alias in node.names if (alias.asname or alias.name) in exported]


def listed_learner_names() -> list[str]:
    """Every learner name a preset may give, as `learners.learner_names()` says it (SBX's only where installed)."""
    found: dict[str, str] = {}
    for package, prefix in _PACKAGES:
        for name in _exported_algorithms(package):
            found.setdefault((prefix + name).lower(), prefix + name)
    return [*own_learners(), *sorted([*found.values(), *prefixed_learners()])]
