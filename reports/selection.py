"""Which stored runs a preset's report shows: the runs of the preset's current expansion (the rest on request)."""

from __future__ import annotations

from dataclasses import dataclass

import pandas as pd

from icrl_bench.suite.checks import _check_reference
from icrl_bench.suite.errors import SpecError
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import load_preset, preset_names

STALE = " (not in preset)"
"""Appended to the config label of a run the preset no longer names, shown only with --all-runs."""


@dataclass(frozen=True)
class Selection:
    """A preset's benchmark name, the run ids of its expansion (every algorithm resolved as `icrl-bench run` does),
    and those of its `reference` (with the reference's label; empty when the preset names none)."""

    benchmark: str
    run_ids: frozenset[str]
    reference_ids: frozenset[str] = frozenset()
    reference_label: str = ""


def preset_selection(name: str) -> Selection | None:
    """The selection of preset `name` (a shipped name or a .toml path); None when `name` is a plain benchmark name that
    no shipped preset has (a benchmark from a preset file given by name). A missing or broken preset file, or a preset
    whose algorithms cannot be resolved (an `--import` missing), or whose `reference` matches none of its runs (the
    report would compare against nothing; `icrl-bench run` refuses it with the same words), is an error."""
    if not name.endswith(".toml") and "/" not in name and name not in preset_names():
        return None
    preset = load_preset(name)  # a path that is no preset file is the user's mistake: say so
    try:
        specs = preset.expand(resolve=ALGORITHMS.resolve)
    except (KeyError, TypeError, ValueError) as exc:
        raise SpecError(f"preset `{name}` cannot be expanded to tell its runs from the store's others ({exc}); pass the "
                         f"`--import MODULE` that registers its algorithms, as for `icrl-bench run`") from exc
    if problems := _check_reference(preset, specs):
        raise SpecError(" ".join(problems))
    ref = preset.reference
    defaults = ALGORITHMS.get(ref["name"]).defaults if ref and ref["name"] in ALGORITHMS.names() else {}
    return Selection(preset.name, frozenset(s.run_id for s in specs),
                     frozenset(s.run_id for s in specs if preset.is_reference(s, defaults)), preset.reference_label)


def mark_stale(frame: pd.DataFrame, current: frozenset[str]) -> pd.DataFrame:
    """`frame` with `in_preset` and, for runs outside `current`, the config label suffixed by `STALE`."""
    if frame.empty or "run_id" not in frame:
        return frame
    inside = frame.run_id.isin(current)
    return frame.assign(in_preset=inside, config=frame.config.where(inside, frame.config + STALE))
