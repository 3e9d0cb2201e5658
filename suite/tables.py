"""The store as pandas frames: one row per run and iteration, and one row per run with its metrics.

A *configuration* is everything in a run's spec except its seed: `config_id` hashes it, and `config` labels it
with the algorithm and every spec field that varies within its (benchmark, env) (no parameter is shown for its own
sake, whichever the algorithm), so that nothing that differs is pooled and labels stay unique. Spec fields are
flattened into columns for a pandas user: `params.<name>` (e.g. `params.c_rho`), `learner_kwargs.<name>`,
`env_kwargs.<name>` and `budget_<field>`, NaN where a field does not apply. An algorithm's diagnostics (its records'
`diagnostics`) are columns of their own names in the iterations frame, and `diagnostic: <name>` (the last iteration's
value) in the runs frame, whatever the algorithm calls them.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable
from typing import Any

import pandas as pd

from icrl_bench.suite.metrics import run_metrics
from icrl_bench.suite.origin import RunOrigin
from icrl_bench.suite.records import is_record_column
from icrl_bench.suite.spec import RunSpec, digest, format_param, json_key
from icrl_bench.suite.store import ResultsStore

SPEC_COLUMNS = ["run_id", "benchmark", "algo", "config_id", "config", "env_id", "seed", "learner"]
BUDGET_FIELDS = {"iterations": "K", "steps_per_iter": "steps_per_iter", "eval_episodes": "eval_episodes",
                 "eval_every": "eval_every"}
"""Budget field -> its name in a config label (K, as the report writes the number of outer iterations)."""


def config_id(spec: RunSpec) -> str:
    """A hash of the spec without its seed: runs with equal ids differ only in the seed."""
    d = spec.to_dict()
    d.pop("seed")
    return digest(d, 12)


def _varying_keys(dicts: Iterable[dict]) -> set[str]:
    """Keys whose value differs between the dicts (a key absent from some counts as differing)."""
    dicts = list(dicts)
    keys = set().union(*dicts) if dicts else set()
    return {k for k in keys if len({json_key(d.get(k, "\0absent")) for d in dicts}) > 1}


def _dict_parts(spec: RunSpec, field: str, prefix: str, shown: set[str], in_algo: set[str]) -> list[str]:
    """`prefix+key=value` for each shown key of the spec's `field` dict; `key=default` where the spec lacks a key that
    another configuration of the same algorithm sets (so that labels within one algorithm stay unique)."""
    d = getattr(spec, field)
    return [format_param(prefix + k, d[k]) if k in d else f"{prefix}{k}=default"
            for k in sorted(shown) if k in d or k in in_algo]


def _labels(specs: list[RunSpec]) -> dict[str, str]:
    """config_id -> label, for the distinct configurations of one (benchmark, env)."""
    configs = {config_id(s): s for s in specs}
    learner_varies = len({s.learner for s in configs.values()}) > 1
    labels = {}
    for cid, spec in configs.items():
        # budget and options are shown where they vary among the runs of one learner: a second learner's own options
        # (and the budget it was given) are said by `learner=`, not repeated in every label
        peers = [s for s in configs.values() if s.learner == spec.learner]
        budget_shown = [f for f in BUDGET_FIELDS if len({getattr(s.budget, f) for s in peers}) > 1]
        kwargs_shown = {f: _varying_keys(dict(getattr(s, f)) for s in peers) for f in ("learner_kwargs", "env_kwargs")}
        same_algo = [s for s in peers if s.algo == spec.algo]
        params_shown = _varying_keys(dict(s.params) for s in same_algo)
        parts = [format_param(k, spec.params[k]) for k in sorted(params_shown) if k in spec.params]
        parts += [f"learner={spec.learner}"] if learner_varies else []
        for field, prefix in (("learner_kwargs", ""), ("env_kwargs", "env.")):
            in_algo = set().union(*(getattr(s, field) for s in same_algo))
            parts += _dict_parts(spec, field, prefix, kwargs_shown[field], in_algo)
        parts += [format_param(BUDGET_FIELDS[f], getattr(spec.budget, f)) for f in budget_shown]
        labels[cid] = " ".join([spec.algo, *parts])
    counts = pd.Series(list(labels.values())).value_counts()
    return {cid: f"{label} #{cid[:6]}" if counts[label] > 1 else label for cid, label in labels.items()}


def config_labels(specs: Iterable[RunSpec]) -> dict[str, tuple[str, str]]:
    """run_id -> (config_id, config label), labels computed within each (benchmark, env)."""
    groups: dict[tuple[str, str], list[RunSpec]] = {}
    for spec in specs:
        groups.setdefault((spec.benchmark, spec.env_id), []).append(spec)
    out = {}
    for group in groups.values():
        labels = _labels(group)
        out.update({s.run_id: (config_id(s), labels[config_id(s)]) for s in group})
    return out


def _flat(prefix: str, d: dict[str, Any]) -> dict[str, Any]:
    return {f"{prefix}.{k}": v for k, v in d.items()}


def _spec_row(spec: RunSpec, labels: dict[str, tuple[str, str]]) -> dict:
    """The spec's columns: ids, label, flattened params / kwargs / budget."""
    cid, label = labels[spec.run_id]
    return {
        "run_id": spec.run_id, "benchmark": spec.benchmark, "algo": spec.algo, "config_id": cid, "config": label,
        "env_id": spec.env_id, "seed": spec.seed, "learner": spec.learner, "params": dict(spec.params),
        "learner_kwargs": dict(spec.learner_kwargs), "env_kwargs": dict(spec.env_kwargs),
        **{f"budget_{f}": getattr(spec.budget, f) for f in BUDGET_FIELDS},
        **_flat("params", dict(spec.params)), **_flat("learner_kwargs", dict(spec.learner_kwargs)),
        **_flat("env_kwargs", dict(spec.env_kwargs)),
    }


def _selected(store: ResultsStore, benchmark: str | None, run_ids: Collection[str] | None) -> list:
    """The store's readable runs of `benchmark`, only those in `run_ids` when it is given."""
    return [run for run in store.runs(benchmark) if run_ids is None or run.path.name in run_ids]


def _ordered(frame: pd.DataFrame) -> pd.DataFrame:
    """Spec columns first, then the flattened spec fields (budget, params, kwargs, sorted), then the rest."""
    flat = sorted(c for c in frame.columns if c.startswith(("budget_", "params.", "learner_kwargs.", "env_kwargs.")))
    return frame[SPEC_COLUMNS + flat + [c for c in frame.columns if c not in SPEC_COLUMNS and c not in flat]]


def iterations_frame(store: ResultsStore, benchmark: str | None = None,
                     run_ids: Collection[str] | None = None) -> pd.DataFrame:
    """One row per run and outer iteration: the spec columns followed by the IterationRecord fields.

    :param run_ids: only these runs (e.g. a preset's current expansion); labels are computed over the same runs
    """
    runs = _selected(store, benchmark, run_ids)
    labels = config_labels(run.spec() for run in runs)
    parts = []
    for run in runs:
        records = run.records()
        if records:
            meta = _spec_row(run.spec(), labels)
            parts.append(pd.DataFrame([{**meta, **r.flat()} for r in records]))
    if not parts:
        return pd.DataFrame(columns=SPEC_COLUMNS + ["k"])
    frame = pd.concat(parts, ignore_index=True)
    return _ordered(frame)


def diagnostic_columns(iterations: pd.DataFrame) -> list[str]:
    """The columns of an iterations frame that hold algorithms' diagnostics: neither spec nor record columns."""
    spec = {*SPEC_COLUMNS, "params", "learner_kwargs", "env_kwargs"}
    return sorted(c for c in iterations.columns if c not in spec and not is_record_column(c)
                  and not c.startswith(("budget_", "params.", "learner_kwargs.", "env_kwargs.")))


def _origin_columns(origin: RunOrigin | None) -> dict[str, Any]:
    """`origin` (the preset entry that created the run), `origin_smoke`, `origin_reference`; None for a run created
    before runs recorded their origin (a report then reads the marks from the preset)."""
    if origin is None:
        return {"origin": "", "origin_smoke": None, "origin_reference": None, "origin_reference_label": None,
                "origin_source": None}
    return {"origin": origin.where, "origin_smoke": origin.smoke, "origin_reference": origin.reference,
            "origin_reference_label": origin.reference_label, "origin_source": origin.source}


def runs_frame(store: ResultsStore, benchmark: str | None = None, run_ids: Collection[str] | None = None) -> pd.DataFrame:
    """One row per run: spec columns, status, error, wall time, and the metrics of `suite.metrics.run_metrics`."""
    runs = _selected(store, benchmark, run_ids)
    labels = config_labels(run.spec() for run in runs)
    rows = []
    for run in runs:
        spec, status, records, origin = run.spec(), run.status(), run.records(), run.origin()
        rows.append({**_spec_row(spec, labels), "status": run.state(), "error": status.get("error", ""),
                     "wall_s": status.get("wall_s", math.nan), **_origin_columns(origin),
                     **run_metrics(pd.DataFrame([r.flat() for r in records])),
                     **{f"diagnostic: {name}": value for name, value in (records[-1].diagnostics if records else {}).items()}})
    if not rows:
        return pd.DataFrame(columns=SPEC_COLUMNS + ["status"])
    return _ordered(pd.DataFrame(rows))
