"""The typed rows a run produces: one IterationRecord per outer iteration, curve rows in between."""

from __future__ import annotations

import math
from dataclasses import MISSING, asdict, dataclass, fields
from typing import Any

_KINDS: dict[str, type | tuple[type, ...]] = {"int": int, "float": (int, float), "bool": bool, "tuple[float, ...]": list}
_KIND_NAMES = {int: "an integer", (int, float): "a number", bool: "true or false", list: "a list of numbers"}
PER_CONSTRAINT = ("lams", "eval_violations", "eval_discounted_violations", "train_violations")
"""The per-constraint fields: empty (and left out of the JSON row) for an env with one constraint."""
OPTIONAL = ("optimum", "dual", "dual_gap", "target_return", "target_tolerance", "projected_steps")
"""The fields that may be undefined (NaN in memory, null in the store's JSON): an oracle's, a target's, a layer's."""


@dataclass(frozen=True)
class IterationRecord:
    """What outer iteration k of Algorithm 1 measured (lam and rho are the values pi_k was trained with).

    With m > 1 constraints lam and the violations are sums over the constraints, and the per-constraint fields hold
    each constraint's (lam_i, the evaluation's sum_t Relu(g_i) and sum_t gamma^t Relu(g_i), the training violation so
    far); with one constraint those are empty and the JSON row is what it always was."""

    k: int
    env_steps: int
    wall_s: float
    lam: float
    rho: float
    eval_return: float
    eval_violation: float
    eval_discounted_violation: float
    train_violation: float
    train_violation_steps: int
    solved: bool
    optimum: float = math.nan
    dual: float = math.nan
    dual_gap: float = math.nan
    target_return: float = math.nan
    """The run's solved target as the env declared it at run time: return threshold and violation tolerance (NaN where
    the env declares no target), so a report judges the run by the target it ran against."""
    target_tolerance: float = math.nan
    projected_steps: float = math.nan
    """Training steps so far whose action a safety layer changed (NaN without one): the layer's effect, not its presence."""
    lams: tuple[float, ...] = ()
    eval_violations: tuple[float, ...] = ()
    eval_discounted_violations: tuple[float, ...] = ()
    train_violations: tuple[float, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        row = asdict(self)
        for name in PER_CONSTRAINT:
            row[name] = list(row[name])
            if not row[name]:
                del row[name]
        return row

    def flat(self) -> dict[str, Any]:
        """The record as one table row: each per-constraint field becomes one column per constraint, `lam_g1`,
        `eval_violation_g1`, ... (constraint i's name is g_i, as in the paper); nothing extra for one constraint."""
        row = self.to_dict()
        for name in PER_CONSTRAINT:
            base = name[:-1]  # lams -> lam, eval_violations -> eval_violation
            for i, value in enumerate(row.pop(name, ()), start=1):
                row[f"{base}_g{i}"] = value
        return row

    @classmethod
    def from_dict(cls, row: dict[str, Any]) -> IterationRecord:
        """A record from its JSON row; a missing or unknown field, a value of the wrong type, or a measured value that is
        not finite, is a ValueError. An optional field may be null (or NaN, as records before strict JSON wrote it)."""
        if not isinstance(row, dict):
            raise ValueError(f"a record must be a JSON object, got {row!r}")
        known = {f.name: f for f in fields(cls)}
        required = [name for name, f in known.items() if f.default is MISSING]
        missing, extra = [n for n in required if n not in row], sorted(set(row) - set(known))
        if missing:
            raise ValueError(f"fields {', '.join(missing)} missing (an older record schema, or edited by hand)")
        if extra:
            raise ValueError(f"unknown fields {', '.join(extra)} (a newer record schema, or edited by hand)")
        row = {k: math.nan if v is None and k in OPTIONAL else v for k, v in row.items()}
        for name, value in row.items():
            kind = _KINDS[known[name].type]
            if isinstance(value, bool) != (kind is bool) or not isinstance(value, kind) or (
                    kind is list and not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
                raise ValueError(f"field `{name}` = {value!r} is not {_KIND_NAMES[kind]}")
        record = cls(**{k: float(v) if known[k].type == "float" else tuple(map(float, v)) if isinstance(v, list) else v
                        for k, v in row.items()})
        if bad := record.non_finite():
            raise ValueError(f"fields {', '.join(bad)} are not finite (a measured value must be a number)")
        if inf := [name for name in OPTIONAL if math.isinf(getattr(record, name))]:
            raise ValueError(f"fields {', '.join(inf)} are infinite (an undefined value is null)")
        return record

    def non_finite(self) -> list[str]:
        """Names of the measured fields that are NaN or infinite (the optional oracle and target fields excepted)."""
        values = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in OPTIONAL}
        return [name for name, v in values.items()
                if not all(map(math.isfinite, v if isinstance(v, tuple) else [v] if isinstance(v, float) else []))]
