"""Where a run came from, recorded when it is created: the preset, experiment and entry that made it, whether it is a
smoke run, whether it is of the preset's reference, and the `--set` overrides, so a report of any store reads what
made each run instead of guessing it from today's preset."""

from __future__ import annotations

import datetime as dt
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, fields
from typing import Any

from icrl_bench.suite.spec import Preset, RunSpec


@dataclass(frozen=True)
class RunOrigin:
    """One run's origin (kept as the run folder's `origin.json`; it enters no run id)."""

    preset: str
    """The preset's name, which is also the run's benchmark."""
    where: str
    """`preset file x.toml, [[experiment]] 2 (env ...), [[experiment.algo]] 1 (`name`)`: the entry that made the run."""
    experiment: int
    entry: int
    """1-based positions of the experiment among the preset's (its includes' first) and of the algorithm entry in it."""
    smoke: bool
    """The experiment says `smoke = true`: a budget-limited run to show, not to judge."""
    reference: bool
    """The run is of the configuration the preset names as its `reference`."""
    reference_label: str
    """The preset's reference as the report names it ("" when it names none)."""
    overrides: tuple[str, ...] = ()
    """The `--set` overrides of the command that created the run."""
    source: str = ""
    """The preset file's absolute path, or a shipped preset's name, so a report can read the preset's hypotheses."""
    created: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "overrides": list(self.overrides)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RunOrigin:
        """An origin from its JSON; a missing or unknown field, or a value of the wrong type, is a ValueError."""
        known = {f.name: f.type for f in fields(cls)}
        kinds = {"str": str, "int": int, "bool": bool, "tuple[str, ...]": list}
        if missing := [name for name in ("preset", "where", "experiment", "entry", "smoke", "reference",
                                         "reference_label") if name not in data]:
            raise ValueError(f"fields {', '.join(missing)} missing")
        if extra := sorted(set(data) - set(known)):
            raise ValueError(f"unknown fields {', '.join(extra)}")
        for name, value in data.items():
            kind = kinds[known[name]]
            if not isinstance(value, kind) or isinstance(value, bool) != (kind is bool):
                raise ValueError(f"field `{name}` = {value!r:.60} has the wrong type")
        return cls(**{**data, "overrides": tuple(data.get("overrides", ()))})


def origins(preset: Preset, located: Sequence[tuple[RunSpec, int, int]], defaults: Mapping[str, Mapping[str, Any]],
            overrides: Sequence[str] = ()) -> dict[str, RunOrigin]:
    """Each run id of `located` (from `Preset.expand_located`) with its origin; the first entry naming a run made it.
    `defaults`: each algorithm's parameter defaults (for matching the reference)."""
    now = dt.datetime.now(dt.UTC).isoformat(timespec="seconds")
    out: dict[str, RunOrigin] = {}
    for spec, i, j in located:
        if spec.run_id not in out:
            out[spec.run_id] = RunOrigin(
                preset=preset.name, where=preset.where(i, j), experiment=i + 1, entry=j + 1,
                smoke=bool(preset.experiments[i].get("smoke", False)),
                reference=preset.is_reference(spec, defaults.get(spec.algo, {})),
                reference_label=preset.reference_label, overrides=tuple(overrides), source=preset.source, created=now)
    return out
