"""What a planned benchmark holds and will cost: its runs by env and configuration, those the store has, and a time
estimate from the store's own measured rates (seconds per unit of `estimated_cost`) of similar runs."""

from __future__ import annotations

import statistics
from collections import Counter, defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, field

from icrl_bench.suite.executors import estimated_cost
from icrl_bench.suite.spec import RunSpec, json_key
from icrl_bench.suite.store import CorruptRun, ResultsStore
from icrl_bench.suite.tables import config_labels


def _similar(spec: RunSpec) -> tuple[str, str]:
    """Keys of runs whose cost per unit of work is alike: the same env and learner with the same options, else with any."""
    return json_key([spec.env_id, spec.env_kwargs, spec.learner, spec.learner_kwargs]), json_key([spec.env_id, spec.learner])


@dataclass
class Forecast:
    """Per configuration (label, env) the store's states of its runs; the estimated seconds of the runs left to do."""

    states: dict[tuple[str, str], Counter[str]] = field(default_factory=dict)
    to_run: int = 0
    seconds: float = 0.0
    unmeasured: list[str] = field(default_factory=list)
    """The env / learner settings of runs to do that no done run of this store measures (not in `seconds`)."""
    measured_from: int = 0


def forecast(specs: Sequence[RunSpec], store: ResultsStore, slots: int) -> Forecast:
    """The plan of `specs` against `store`: each run's state there, and the wall clock of the rest on `slots` workers."""
    rates: dict[str, dict[str, float]] = defaultdict(dict)  # similarity key -> run id -> seconds per unit of work
    for run in store.folders():
        try:
            spec, status = run.spec(), run.status()
        except CorruptRun:
            continue
        if status["status"] == "done" and status.get("wall_s"):
            for key in _similar(spec):
                rates[key][spec.run_id] = float(status["wall_s"]) / estimated_cost(spec)
    labels = config_labels(specs)
    out = Forecast()
    total, used = 0.0, set()
    for spec in specs:
        try:
            state = store.run(spec).state()
        except CorruptRun:  # `run` leaves it alone too, and lists it
            state = "unreadable"
        out.states.setdefault((spec.env_id, labels[spec.run_id][1]), Counter())[state] += 1
        if state in ("done", "unreadable"):  # run() skips both
            continue
        out.to_run += 1
        key = next((k for k in _similar(spec) if rates.get(k)), None)
        if key is not None:
            total += statistics.median(rates[key].values()) * estimated_cost(spec)
            used.add(key)
        else:
            out.unmeasured.append(f"{spec.env_id} with {spec.learner}")
    out.unmeasured = list(dict.fromkeys(out.unmeasured))
    out.seconds = total / max(1, slots)
    out.measured_from = len(set().union(*(rates[k] for k in used)))
    return out


def _duration(seconds: float) -> str:
    return f"{seconds / 60:.0f} min" if seconds >= 90 else f"{seconds:.0f} s"


def summary_line(name: str, specs: Sequence[RunSpec], fc: Forecast, slots: int) -> str:
    """`pendulum: 140 runs (14 configurations x 10 seeds), 36 in the store done, 104 to run: ~30 min on 2 workers`."""
    seeds = len({s.seed for s in specs})
    done = sum(c["done"] for c in fc.states.values())
    line = f"{name}: {len(specs)} runs ({len(fc.states)} configurations x {seeds} seeds), {done} done in the store, " \
           f"{fc.to_run} to run"
    if fc.to_run and fc.measured_from:
        line += f": ~{_duration(fc.seconds)} on {slots} worker{'s' * (slots > 1)}"
        if fc.unmeasured:
            line += f" plus the runs of {', '.join(fc.unmeasured)}, which no done run of this store measures"
    elif fc.to_run:
        line += f": no estimate (no done run of this store has the env and learner of {', '.join(fc.unmeasured)})"
    return line


def render(name: str, specs: Sequence[RunSpec], fc: Forecast, slots: int) -> str:
    """The plan as text: one block per env, one line per configuration with its runs' states in the store."""
    lines, env = [], None
    for (env_id, label), states in fc.states.items():
        if env_id != env:
            env = env_id
            lines.append(env_id)
        said = ", ".join(f"{state} {n}" for state, n in sorted(states.items()))
        lines.append(f"  {label:<60} {sum(states.values()):>3} runs  ({said})")
    lines.append(summary_line(name, specs, fc, slots))
    if fc.measured_from:
        lines.append(f"estimate: each run's work (training and evaluation env steps) times the median seconds per unit "
                     f"of work of the store's done runs with its env and learner (and its learner options where some "
                     f"have them), {fc.measured_from} runs in all, divided by the workers")
    return "\n".join(lines)
