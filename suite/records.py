"""The typed rows a run produces: one IterationRecord per outer iteration, curve rows in between."""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import MISSING, asdict, dataclass, field, fields
from typing import Any

_KINDS: dict[str, type | tuple[type, ...]] = {"int": int, "float": (int, float), "bool": bool, "tuple[float, ...]": list}
_KIND_NAMES = {int: "an integer", (int, float): "a number", bool: "true or false", list: "a list of numbers"}
PER_CONSTRAINT = ("eval_violations", "eval_discounted_violations", "train_violations")
"""The per-constraint fields: empty (and left out of the JSON row) for an env with one constraint."""
OPTIONAL = ("optimum", "dual", "dual_gap", "target_return", "target_tolerance")
"""The fields that may be undefined (NaN in memory, null in the store's JSON): an oracle's, a target's."""
DIAGNOSTIC_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
"""What an algorithm may call a diagnostic: it becomes a column of the iterations table and the name of a figure."""
_PER_COLUMN = re.compile(r"(eval_violation|eval_discounted_violation|train_violation)_g\d+")
"""The columns `flat` makes of the per-constraint fields (which a diagnostic must not shadow)."""
_SCHEMA_2 = ("lam", "rho", "lams", "projected_steps")
"""The algorithm-specific fields records had before diagnostics (read into `diagnostics`, so older stores still load)."""


@dataclass(frozen=True)
class IterationRecord:
    """What outer iteration k measured: what every algorithm has (steps, evaluation of pi_k, training violation, the
    target) and, in `diagnostics`, the numbers only its algorithm knows (a multiplier rule's lam and rho, a safety
    layer's projected steps), by names the algorithm chooses and the core never reads.

    With m > 1 constraints the violations are sums over the constraints, and the per-constraint fields hold each
    constraint's (the evaluation's sum_t Relu(g_i) and sum_t gamma^t Relu(g_i), the training violation so far); with
    one constraint those are empty and left out of the JSON row."""

    k: int
    env_steps: int
    wall_s: float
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
    eval_violations: tuple[float, ...] = ()
    eval_discounted_violations: tuple[float, ...] = ()
    train_violations: tuple[float, ...] = ()
    diagnostics: Mapping[str, float] = field(default_factory=dict)
    """The algorithm's own numbers for this iteration, name -> finite number (e.g. `lam`, `rho`, `lam_g1`)."""

    def __post_init__(self) -> None:
        if bad := [name for name in self.diagnostics if not DIAGNOSTIC_NAME.fullmatch(name)]:
            raise ValueError(f"diagnostic names {bad} are not identifiers (a letter, then letters, digits, _)")
        if taken := sorted(filter(is_record_column, self.diagnostics)):
            raise ValueError(f"diagnostic names {taken} are the record's own fields; name them otherwise")

    def to_dict(self) -> dict[str, Any]:
        row = asdict(self) | {"diagnostics": dict(self.diagnostics)}
        row |= {name: list(row[name]) for name in PER_CONSTRAINT}
        return {k: v for k, v in row.items() if k not in (*PER_CONSTRAINT, "diagnostics") or v}

    def flat(self) -> dict[str, Any]:
        """The record as one table row: each per-constraint field becomes one column per constraint,
        `eval_violation_g1`, ... (constraint i's name is g_i, as in the paper), and each diagnostic a column of its
        own name; nothing extra for one constraint."""
        row = self.to_dict()
        for name in PER_CONSTRAINT:
            base = name[:-1]  # eval_violations -> eval_violation
            for i, value in enumerate(row.pop(name, ()), start=1):
                row[f"{base}_g{i}"] = value
        return row | row.pop("diagnostics", {})

    @classmethod
    def from_dict(cls, row: dict[str, Any]) -> IterationRecord:
        """A record from its JSON row; a missing or unknown field, a value of the wrong type, or a measured value that is
        not finite, is a ValueError. An optional field may be null (or NaN, as records before strict JSON wrote it)."""
        if not isinstance(row, dict):
            raise ValueError(f"a record must be a JSON object, got {row!r}")
        row = _from_schema_2(row)
        known = {f.name: f for f in fields(cls)}
        required = [name for name, f in known.items() if f.default is MISSING and f.default_factory is MISSING]
        missing, extra = [n for n in required if n not in row], sorted(set(row) - set(known))
        if missing:
            raise ValueError(f"fields {', '.join(missing)} missing (an older record schema, or edited by hand)")
        if extra:
            raise ValueError(f"unknown fields {', '.join(extra)} (a newer record schema, or edited by hand)")
        row = {k: math.nan if v is None and k in OPTIONAL else v for k, v in row.items()}
        diagnostics = row.pop("diagnostics", {})
        if not isinstance(diagnostics, dict) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in diagnostics.values()):
            raise ValueError(f"field `diagnostics` = {diagnostics!r} is not an object of numbers")
        for name, value in row.items():
            kind = _KINDS[known[name].type]
            if isinstance(value, bool) != (kind is bool) or not isinstance(value, kind) or (
                    kind is list and not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
                raise ValueError(f"field `{name}` = {value!r} is not {_KIND_NAMES[kind]}")
        record = cls(**{k: float(v) if known[k].type == "float" else tuple(map(float, v)) if isinstance(v, list) else v
                        for k, v in row.items()}, diagnostics={k: float(v) for k, v in diagnostics.items()})
        if bad := record.non_finite():
            raise ValueError(f"fields {', '.join(bad)} are not finite (a measured value must be a number)")
        if inf := [name for name in OPTIONAL if math.isinf(getattr(record, name))]:
            raise ValueError(f"fields {', '.join(inf)} are infinite (an undefined value is null)")
        return record

    def non_finite(self) -> list[str]:
        """Names of the measured fields that are NaN or infinite (the optional oracle and target fields excepted)."""
        values = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in (*OPTIONAL, "diagnostics")}
        values |= {f"diagnostics.{k}": v for k, v in self.diagnostics.items()}
        return [name for name, v in values.items()
                if not all(map(math.isfinite, v if isinstance(v, tuple) else [v] if isinstance(v, float) else []))]


def is_record_column(name: str) -> bool:
    """Whether `name` is a column `IterationRecord.flat` makes of the record's own fields (not of a diagnostic)."""
    return name in {f.name for f in fields(IterationRecord)} or bool(_PER_COLUMN.fullmatch(name))


def _from_schema_2(row: dict[str, Any]) -> dict[str, Any]:
    """A record row of the schema before diagnostics (lam, rho, lams, projected_steps as fields) in today's: those
    fields become the diagnostics `lam`, `rho`, `lam_g<i>` and `projected_steps` (a null one is left out)."""
    if not any(name in row for name in _SCHEMA_2) or "diagnostics" in row:
        return row
    row = dict(row)
    old = {name: row.pop(name) for name in _SCHEMA_2 if name in row}
    diagnostics = {name: old[name] for name in ("lam", "rho", "projected_steps") if old.get(name) is not None}
    lams = old.get("lams", [])
    diagnostics |= {f"lam_g{i}": v for i, v in enumerate(lams if isinstance(lams, list) else [], start=1)}
    return row | {"diagnostics": diagnostics}
