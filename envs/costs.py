"""The per-step constraint signal every icrl/ env reports: `info["constraint"]` holds h (h <= 0 safe) and
`info["cost"]` holds Relu(h), a float for one constraint or an array of m entries for m constraints. An env with
m > 1 says so in its `n_constraints` attribute (1 where it has none), so a run knows m before its first step."""

from __future__ import annotations

from typing import Any

import numpy as np


def cost_of(info: dict[str, Any]) -> float:
    """A step's violation Relu(g), summed over the constraints when there are several.

    A plain float, as the single-constraint envs report, skips numpy: this runs on every training step."""
    cost = info["cost"]
    return cost if type(cost) is float else float(np.sum(cost))


def costs_of(info: dict[str, Any]) -> float | np.ndarray:
    """A step's violation per constraint: the float for one constraint, else an array of m entries."""
    cost = info["cost"]
    if type(cost) is float:
        return cost
    array = np.asarray(cost, dtype=float).ravel()
    return float(array[0]) if array.size == 1 else array


def constraint_count(info: dict[str, Any]) -> int:
    """m, the number of constraints a step's info reports."""
    return int(np.size(info["cost"]))


def declared_constraints(env: Any) -> int:
    """m as the env declares it (`n_constraints` on the unwrapped env; 1 where it declares none)."""
    return int(getattr(getattr(env, "unwrapped", env), "n_constraints", 1))
