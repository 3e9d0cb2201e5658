"""Run specs and benchmark presets: a preset (TOML) expands into frozen RunSpecs, each keyed by a hash."""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from icrl_bench.suite.errors import SpecError, did_you_mean, unknown
from icrl_bench.suite.hypotheses import DIRECTIONS, KINDS, METRICS, PICKS, Hypothesis, is_number, parse_expression


def check_seed(seed: object) -> None:
    """A seed is an integer >= 0 (numpy and SB3 reject negative ones)."""
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")


def _check_count(name: str, value: object, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"budget.{name} must be an integer >= {minimum}, got {value!r}")


def divisor_below(n: int, limit: int) -> int:
    """The largest divisor of `n` that is <= `limit` (a suggested eval_every, or an on-policy rollout length)."""
    return next(d for d in range(min(limit, n), 0, -1) if n % d == 0)


@dataclass(frozen=True)
class Budget:
    """How much one run may compute: K outer iterations of `steps_per_iter` learner steps each.

    `eval_every` (0: no learning curve) must divide `steps_per_iter`, so that a curve point falls on each iteration's end.
    """

    iterations: int
    steps_per_iter: int = 0
    eval_episodes: int = 5
    eval_every: int = 0

    def __post_init__(self) -> None:
        _check_count("iterations", self.iterations, 1)
        _check_count("steps_per_iter", self.steps_per_iter, 0)
        _check_count("eval_episodes", self.eval_episodes, 1)
        _check_count("eval_every", self.eval_every, 0)
        steps, every = self.steps_per_iter, self.eval_every
        if every and steps % every:
            hint = divisor_below(steps, every)
            raise ValueError(f"budget.eval_every = {every} does not divide budget.steps_per_iter = {steps}: curve points "
                             f"must fall on every iteration's end; use a divisor of {steps} (e.g. {hint}) or 0 for no curve")


@dataclass(frozen=True)
class RunSpec:
    """Everything that determines one run; its hash is the run's id in the results store."""

    benchmark: str
    algo: str
    params: Mapping[str, Any]
    env_id: str
    seed: int
    budget: Budget
    env_kwargs: Mapping[str, Any] = field(default_factory=dict)
    learner: str = field(kw_only=True)
    """The inner solver by name (`icrl-bench list`): an experiment names it, or its env declares one."""
    learner_kwargs: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_seed(self.seed)
        if not isinstance(self.budget, Budget):
            raise TypeError(f"budget must be a Budget, got {self.budget!r}")

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["params"], d["env_kwargs"], d["learner_kwargs"] = dict(self.params), dict(self.env_kwargs), dict(self.learner_kwargs)
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RunSpec:
        return cls(**{**d, "budget": Budget(**d["budget"])})

    @property
    def run_id(self) -> str:
        return digest(self.to_dict(), 16)

    @property
    def label(self) -> str:
        """A short human name: algo and its parameters."""
        return " ".join([self.algo, *(format_param(k, v) for k, v in sorted(self.params.items()))])


@dataclass(frozen=True)
class Preset:
    """A named benchmark: experiments (an env x algorithm grid x budget each) run over seeds.

    `origins[i]` says where experiment i was written (file and position), for messages about it.
    """

    name: str
    description: str
    seeds: tuple[int, ...]
    experiments: tuple[Mapping[str, Any], ...]
    origins: tuple[str, ...] = ()
    executor: str = "serial"
    """How `icrl-bench run` runs it unless --executor says otherwise: the long presets ask for `process`."""
    reference: Mapping[str, Any] | None = None
    """What the report's probability-of-improvement table compares every configuration against: an algorithm `name`
    and the `params` its configurations must have (a parameter a run's spec leaves out counts as its default);
    the matching configurations are pooled per env. None: no such table."""
    hypotheses: tuple[Hypothesis, ...] = ()
    """What the report judges (`[[hypothesis]]` tables, its includes' first): none, no claims."""
    source: str = ""
    """The preset file's absolute path, or a shipped preset's name: what `load_preset` loads it from again."""

    def is_reference(self, spec: RunSpec, defaults: Mapping[str, Any]) -> bool:
        """Whether `spec` is one of the reference's runs (`defaults`: the algorithm's parameter defaults)."""
        ref = self.reference
        return ref is not None and spec.algo == ref["name"] and all(
            spec.params.get(key, defaults.get(key)) == value for key, value in ref.get("params", {}).items())

    @property
    def reference_label(self) -> str:
        """`lagrangian lam0=0 update_every=0`: the reference as the report names it ("" when there is none)."""
        ref = self.reference
        return " ".join([ref["name"], *(format_param(k, v) for k, v in sorted(ref.get("params", {}).items()))]) if ref else ""

    def algorithms(self) -> list[str]:
        """The algorithm names the preset uses."""
        return sorted({algo["name"] for exp in self.experiments for algo in exp.get("algo", [])})

    def env_ids(self) -> list[str]:
        return sorted({exp["env"] for exp in self.experiments})

    def where(self, i: int, j: int | None = None) -> str:
        """`preset file x.toml, [[experiment]] 2 (env ...)`, and `, [[experiment.algo]] 1 (`name`)` for algorithm j."""
        text = self.origins[i] if i < len(self.origins) else f"preset `{self.name}`, [[experiment]] {i + 1}"
        if j is not None:
            text += f", [[experiment.algo]] {j + 1} (`{self.experiments[i]['algo'][j]['name']}`)"
        return text

    def _produced(self, spec: RunSpec, defaults: Mapping[str, Any]) -> tuple[int, int] | None:
        """(experiment, algorithm entry) that produced `spec`: same env, env_kwargs, learner, budget and algorithm
        name; of the entries with a parameter point `spec` has, one with `spec`'s learner options (absent after a
        `--set learner_kwargs...`), then the one naming the most (`{lr = 1}` beside `{lr = 1, lam0 = -1}`: the run
        with lam0 = -1 is the second's; the first's has its default)."""
        best, named = None, (False, -1)
        for i, exp in enumerate(self.experiments):
            same = exp["env"] == spec.env_id and _learner(exp) == spec.learner \
                and dict(exp.get("env_kwargs", {})) == dict(spec.env_kwargs) \
                and Budget(**exp.get("budget", {})) == spec.budget
            for j, algo in enumerate(exp.get("algo", [])):
                n = _named(exp, algo, spec, defaults) if same and algo["name"] == spec.algo else (False, -1)
                if n > named:
                    best, named = (i, j), n
        return best

    def locate(self, spec: RunSpec, defaults: Mapping[str, Any] | None = None) -> str:
        """Where in the preset the algorithm entry that produced `spec` was written, as far as the spec tells (a run
        records its exact origin when created: suite/origin.py); `defaults`: the algorithm's parameter defaults."""
        found = self._produced(spec, defaults or {})
        return self.where(*found) if found else f"preset `{self.name}`"

    def is_smoke(self, spec: RunSpec, defaults: Mapping[str, Any] | None = None) -> bool:
        """Whether the experiment that produced `spec` says `smoke = true`: a budget-limited run to show, not to judge.

        It is read from the preset, not carried in the RunSpec, so marking an experiment changes no run id.
        """
        found = self._produced(spec, defaults or {})
        return bool(found and self.experiments[found[0]].get("smoke", False))

    def expand(
        self,
        algos: Sequence[str] | None = None,
        envs: Sequence[str] | None = None,
        seeds: int | None = None,
        resolve: Any = None,
    ) -> list[RunSpec]:
        """All RunSpecs, filtered by algorithm names and env ids; `seeds` keeps the first N of the preset's seeds.

        `resolve(name, params)` fills an algorithm's defaults and rejects unknown parameters (the registry's);
        what it rejects, in every entry at once, is raised as one SpecError that says where each was written.
        """
        return [spec for spec, _, _ in self.expand_located(algos, envs, seeds, resolve)]

    def expand_located(
        self,
        algos: Sequence[str] | None = None,
        envs: Sequence[str] | None = None,
        seeds: int | None = None,
        resolve: Any = None,
    ) -> list[tuple[RunSpec, int, int]]:
        """`expand`, each RunSpec with the (experiment, algorithm entry) that produced it: a run's origin, known here
        for certain, where reading it back from a spec (`locate`) can only guess."""
        if seeds is not None and seeds > len(self.seeds):
            raise SpecError(f"--seeds {seeds}: preset `{self.name}` has {len(self.seeds)} seeds ({_listed(self.seeds)}); "
                            f"ask for at most {len(self.seeds)}, or list more seeds in the preset")
        chosen_seeds = self.seeds if seeds is None else self.seeds[:seeds]
        specs: list[tuple[RunSpec, int, int]] = []
        problems: list[str] = []
        for i, exp in enumerate(self.experiments):
            env_id = exp["env"]
            if envs and env_id not in envs:
                continue
            budget = Budget(**exp.get("budget", {}))
            for j, algo in enumerate(exp.get("algo", [])):
                name = algo["name"]
                if algos and name not in algos:
                    continue
                for params in _grid(algo.get("params", {}), algo.get("grid", {})):
                    try:
                        resolved = resolve(name, params) if resolve else params
                    except (KeyError, TypeError, ValueError) as exc:
                        problems.append(f"{self.where(i, j)}: {exc}")
                        continue
                    for seed in chosen_seeds:
                        specs.append((RunSpec(
                            benchmark=self.name, algo=name, params=resolved, env_id=env_id, seed=seed, budget=budget,
                            env_kwargs=exp.get("env_kwargs", {}), learner=_learner(exp),
                            learner_kwargs={**exp.get("learner_kwargs", {}), **algo.get("learner_kwargs", {})},
                        ), i, j))
        if problems:
            raise SpecError("\n".join(dict.fromkeys(problems)))
        return specs


def _named(exp: Mapping[str, Any], algo: Mapping[str, Any], spec: RunSpec, defaults: Mapping[str, Any]) -> tuple[bool, int]:
    """Whether `algo` (an entry of `exp`) gives `spec`'s learner options, and how many of `spec`'s params the largest
    of its parameter points that `spec` has names (-1: none); a parameter the spec leaves out has its default there."""
    kwargs = {**exp.get("learner_kwargs", {}), **algo.get("learner_kwargs", {})} == dict(spec.learner_kwargs)
    points = _grid(algo.get("params", {}), algo.get("grid", {}))
    n = max((len(p) for p in points if all(spec.params.get(k, defaults.get(k, ...)) == v for k, v in p.items())),
            default=-1)
    return (kwargs, n) if n >= 0 else (False, -1)


def _listed(seeds: Sequence[int]) -> str:
    """`0..9` for a range from 0, else the seeds themselves."""
    return f"0..{len(seeds) - 1}" if tuple(seeds) == tuple(range(len(seeds))) else ", ".join(map(str, seeds))


def json_key(value: Any) -> str:
    """Canonical JSON text of `value` (sorted keys, other objects as str): equal values give equal keys."""
    return json.dumps(value, sort_keys=True, default=str)


def digest(value: Any, length: int) -> str:
    """The first `length` hex digits of the SHA-256 of `value`'s compact canonical JSON (run and configuration ids)."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, separators=(",", ":"), default=str).encode()).hexdigest()[:length]


def format_param(name: str, value: Any) -> str:
    """`name=value`, floats in their shortest form (rho0=0.5, not rho0=0.500000)."""
    return f"{name}={value:g}" if isinstance(value, float) else f"{name}={value}"


def _grid(params: Mapping[str, Any], grid: Mapping[str, Sequence[Any]]) -> list[dict[str, Any]]:
    """The cartesian product of `grid`, each point merged over the fixed `params`."""
    keys = sorted(grid)
    return [{**params, **dict(zip(keys, values, strict=True))} for values in itertools.product(*(grid[k] for k in keys))]


def preset_names() -> list[str]:
    """The presets shipped with the suite (a file named `_x.toml` is a fragment to include, not a preset)."""
    return [name for name in _shipped() if not name.startswith("_")]


def _shipped() -> list[str]:
    """Every shipped preset file's name, the `_` fragments (shared `[[hypothesis]]` tables) too."""
    folder = resources.files("icrl_bench.suite.presets")
    return sorted(p.name.removesuffix(".toml") for p in folder.iterdir() if p.name.endswith(".toml"))


EXECUTORS = ("serial", "process", "ray")
"""The names of the executors (suite/executors.py builds them): a preset's `executor` and `run --executor` take these."""

_KINDS = {str: "a string", int: "an integer", float: "a number", list: "an array", dict: "a table", bool: "true or false"}
_TOP = {"description": str, "seeds": (int, list), "experiment": list, "include": list, "executor": str, "reference": dict,
        "hypothesis": list}
_REFERENCE = {"name": str, "params": dict}
_EXPERIMENT = {"env": str, "learner": str, "budget": dict, "env_kwargs": dict, "learner_kwargs": dict, "algo": list,
               "smoke": bool}
_BUDGET = {"iterations": int, "steps_per_iter": int, "eval_episodes": int, "eval_every": int}
_ALGO = {"name": str, "params": dict, "grid": dict, "learner_kwargs": dict}
_HYPOTHESIS = {"id": str, "says": str, "kind": str, "metric": str, "metrics": list, "direction": str, "family": dict,
               "a": dict, "b": dict, "defaults": dict, "missing": str}
_FAMILY = {"algo": str, "vary": str, "symbol": str, "params": dict, "join": dict}
_JOIN = {"algo": str, "level": (int, float), "without": list}
_SIDE = {"algo": str, "params": dict, "match": dict, "without": list, "pick": str, "by": (str, list)}
_READS = {"trend": ("metric", "direction", "family"), "too-large": ("metric", "family"), "pairwise": ("metrics", "a", "b")}
"""What each kind of hypothesis reads besides id, says, kind, defaults and missing (all of it required)."""


class PresetError(SpecError):
    """Every mistake of a preset file, one per line, with what of it was valid: `partial`, the preset of its valid
    experiments, and `unchecked`, (where, experiment) of each experiment with a mistake, so that the pre-flight can still
    check the env ids and algorithm names of all of them and say every mistake at once (`suite.checks.plan_preset`)."""

    def __init__(self, mistakes: Sequence[str], partial: Preset, unchecked: Sequence[tuple[str, Mapping[str, Any]]]) -> None:
        super().__init__("\n".join(dict.fromkeys(mistakes)))
        self.partial, self.unchecked = partial, tuple(unchecked)


def _table_mistakes(table: object, schema: Mapping[str, type | tuple[type, ...]], required: Sequence[str],
                    where: str) -> list[str]:
    """Every key known, of its type (a bool is no integer), the required ones present: one message per key that is not."""
    if not isinstance(table, dict):
        return [f"{where}: must be a table, got {table!r}"]
    mistakes = []
    for key, value in table.items():
        if key not in schema:
            valid = ", ".join(sorted(schema))
            mistakes.append(f"{where}: unknown key `{key}`.{did_you_mean(key, schema)} Valid: {valid}.")
            continue
        kinds = schema[key] if isinstance(schema[key], tuple) else (schema[key],)
        if not isinstance(value, kinds) or (isinstance(value, bool) and bool not in kinds):
            wanted = " or ".join(_KINDS[k] for k in kinds)
            mistakes.append(f"{where}: `{key}` must be {wanted}, got {value!r}")
    return mistakes + [f"{where}: missing `{key}` (required)" for key in required if key not in table]


def _typed(table: Mapping[str, Any], key: str, schema: Mapping[str, type | tuple[type, ...]]) -> bool:
    """Whether `table[key]` is there and of its schema type (so that it can be read further)."""
    kinds = schema[key] if isinstance(schema[key], tuple) else (schema[key],)
    value = table.get(key)
    return isinstance(value, kinds) and (bool in kinds or not isinstance(value, bool))


def _env_id_mistakes(env_id: str, where: str) -> list[str]:
    """A preset is data: `module:Env-v0` would make Gymnasium import `module`, so it is refused."""
    if ":" not in env_id:
        return []
    module = env_id.split(":")[0]
    return [f"{where}: env `{env_id}` names a module to import (`{module}`); a preset is data and imports no code: "
            f"register the env in a module given to `icrl-bench --import {module}` and use its plain id"]


def _non_finite(value: Any, path: str) -> list[tuple[str, float]]:
    """(path, number) of every number in `value` (in its lists and tables too) that is infinite or NaN."""
    if isinstance(value, float) and not math.isfinite(value):
        return [(path, value)]
    if isinstance(value, list):
        return [found for i, v in enumerate(value) for found in _non_finite(v, f"{path}[{i}]")]
    if isinstance(value, dict):
        return [found for k, v in value.items() for found in _non_finite(v, f"{path}.{k}")]
    return []


def _options_mistakes(options: Mapping[str, Any], where: str) -> list[str]:
    """Learner options are finite numbers where they are numbers (TOML's inf and nan would only fail in training)."""
    return [f"{where}: learner_kwargs `{path}` = {number!r} is not a finite number"
            for key, value in options.items() for path, number in _non_finite(value, key)]


def _algo_mistakes(algo: object, where: str) -> list[str]:
    mistakes = _table_mistakes(algo, _ALGO, ["name"], where)
    if not isinstance(algo, dict):
        return mistakes
    where = f"{where} (`{algo['name']}`)" if _typed(algo, "name", _ALGO) else where
    params = algo["params"] if _typed(algo, "params", _ALGO) else {}
    for key, values in (algo["grid"] if _typed(algo, "grid", _ALGO) else {}).items():
        if not isinstance(values, list) or not values:
            mistakes.append(f"{where}: grid `{key}` must be a non-empty array of values, got {values!r}")
        elif key in params:
            mistakes.append(f"{where}: `{key}` is in both params and grid; keep it in one")
    if _typed(algo, "learner_kwargs", _ALGO):
        mistakes += _options_mistakes(algo["learner_kwargs"], where)
    return mistakes


def _learner(exp: Mapping[str, Any]) -> str | None:
    """The experiment's learner: its own, else the one its env declares (the grid's exact solver), else None."""
    if "learner" in exp:
        return exp["learner"]
    from icrl_bench.envs import default_learner  # the envs (and Gymnasium) only when an experiment names none

    return default_learner(exp["env"])


def _registered(env_id: str) -> bool:
    from gymnasium.envs.registration import registry

    return env_id in registry


def _experiment_mistakes(exp: object, where: str) -> list[str]:
    """Every mistake of one `[[experiment]]` (its keys, env id, budget, learner options and algorithm entries)."""
    mistakes = _table_mistakes(exp, _EXPERIMENT, ["env", "algo"], where)
    if not isinstance(exp, dict):
        return mistakes
    if _typed(exp, "env", _EXPERIMENT):
        where = f"{where} (env {exp['env']})"
        mistakes += _env_id_mistakes(exp["env"], where)
        if not mistakes and _learner(exp) is None and _registered(exp["env"]):  # an unknown id is said elsewhere
            mistakes.append(f"{where}: no `learner`, and the env declares no default one: name one, e.g. "
                            f"learner = \"PPO\" (`icrl-bench list` lists them)")
    if _typed(exp, "budget", _EXPERIMENT) or "budget" not in exp:
        budget = exp.get("budget", {})
        said = _table_mistakes(budget, _BUDGET, ["iterations"], f"{where}, budget")
        mistakes += said
        if not said:
            try:
                Budget(**budget)
            except ValueError as exc:
                mistakes.append(f"{where}: {exc}")
    if _typed(exp, "learner_kwargs", _EXPERIMENT):
        mistakes += _options_mistakes(exp["learner_kwargs"], where)
    if _typed(exp, "algo", _EXPERIMENT):
        if not exp["algo"]:
            mistakes.append(f"{where}: no [[experiment.algo]] entries; add at least one (name = \"al-rl\", say)")
        for j, algo in enumerate(exp["algo"]):
            mistakes += _algo_mistakes(algo, f"{where}, [[experiment.algo]] {j + 1}")
    return mistakes


def _names_mistakes(value: object, key: str, where: str) -> list[str]:
    """`key` (already an array) holds parameter names only."""
    return [] if all(isinstance(v, str) for v in value) else [f"{where}: `{key}` must be an array of parameter names, "
                                                               f"got {value!r}"]


def _join_mistakes(join: object, where: str) -> list[str]:
    mistakes = _table_mistakes(join, _JOIN, ["algo"], where)
    if isinstance(join, dict) and _typed(join, "without", _JOIN):
        mistakes += _names_mistakes(join["without"], "without", where)
    if isinstance(join, dict) and _typed(join, "level", _JOIN) and not is_number(join["level"]):
        mistakes.append(f"{where}: `level` = {join['level']!r} is not a finite number")
    return mistakes


def _family_mistakes(family: object, where: str) -> list[str]:
    mistakes = _table_mistakes(family, _FAMILY, ["algo", "vary"], where)
    if isinstance(family, dict) and _typed(family, "join", _FAMILY):
        mistakes += _join_mistakes(family["join"], f"{where}.join")
    return mistakes


def _side_mistakes(side: object, name: str, where: str) -> list[str]:
    """Side `a` names configurations (algorithm, parameters); side `b` may also be matched to each a or picked."""
    where = f"{where}, `{name}`"
    mistakes = _table_mistakes(side, _SIDE, ["algo"], where)
    if not isinstance(side, dict):
        return mistakes
    rules = [key for key in ("match", "without", "pick", "by") if key in side]
    if name == "a" and rules:
        mistakes.append(f"{where}: {', '.join(f'`{k}`' for k in rules)} only for side `b` (matched to each a, or picked)")
    if "pick" in side and ("match" in side or "without" in side):
        mistakes.append(f"{where}: `pick` and `match`/`without` exclude each other: b is either picked among its "
                        f"configurations or matched to each a")
    if "by" in side and "pick" not in side:
        mistakes.append(f"{where}: `by` names the picked configuration's parameters; it needs `pick`")
    if _typed(side, "pick", _SIDE) and side["pick"] not in PICKS:
        mistakes.append(f"{where}: `pick` = {side['pick']!r}: the one pick is {', '.join(map(repr, PICKS))} (the best "
                        f"mean final return among those meeting the constraint in every seed, else the least violation)")
    if _typed(side, "by", _SIDE) and isinstance(side["by"], list):
        mistakes += _names_mistakes(side["by"], "by", where)
    if _typed(side, "without", _SIDE):
        mistakes += _names_mistakes(side["without"], "without", where)
    for key, text in (side["match"] if _typed(side, "match", _SIDE) else {}).items():
        if not isinstance(text, str):
            mistakes.append(f"{where}: match `{key}` must be an expression over a's parameters in a string "
                            f"(\"lam0 - rho0 / 2\"), got {text!r}")
            continue
        try:
            parse_expression(text)
        except ValueError as exc:
            mistakes.append(f"{where}: match `{key}`: {exc}")
    return mistakes


def _hypothesis_mistakes(table: object, where: str) -> list[str]:
    """Every mistake of one `[[hypothesis]]`: its keys and their types, its kind and what that kind reads (metric names,
    direction, family, sides, match expressions)."""
    mistakes = _table_mistakes(table, _HYPOTHESIS, ["id", "says", "kind"], where)
    if not isinstance(table, dict):
        return mistakes
    if _typed(table, "says", _HYPOTHESIS) and "\n" in table["says"].strip():
        mistakes.append(f"{where}: `says` must be one line (the claims table shows it)")
    kind = table["kind"] if _typed(table, "kind", _HYPOTHESIS) else None
    if kind is not None and kind not in KINDS:
        mistakes.append(f"{where}: `kind` = {kind!r}:{did_you_mean(kind, KINDS)} Valid: {', '.join(KINDS)}.")
    if kind in _READS:
        reads = _READS[kind]
        mistakes += [f"{where}: missing `{key}` (a {kind} hypothesis reads {', '.join(reads)})" for key in reads
                     if key not in table]
        mistakes += [f"{where}: `{key}` is not read by a {kind} hypothesis (it reads {', '.join(reads)})"
                     for key in ("metric", "metrics", "direction", "family", "a", "b") if key in table and key not in reads]
    named = [table["metric"]] if _typed(table, "metric", _HYPOTHESIS) else []
    if _typed(table, "metrics", _HYPOTHESIS):
        named += table["metrics"]
        if not table["metrics"] or len(set(map(str, table["metrics"]))) != len(table["metrics"]):
            mistakes.append(f"{where}: `metrics` must be a non-empty array of distinct metric names")
    mistakes += [f"{where}: metric {m!r} is not one of {', '.join(METRICS)}.{did_you_mean(str(m), METRICS)}"
                 for m in named if m not in METRICS]
    if _typed(table, "direction", _HYPOTHESIS) and table["direction"] not in DIRECTIONS:
        mistakes.append(f"{where}: `direction` = {table['direction']!r} must be one of {', '.join(DIRECTIONS)}")
    if _typed(table, "family", _HYPOTHESIS):
        mistakes += _family_mistakes(table["family"], f"{where}, `family`")
    for side in ("a", "b"):
        if _typed(table, side, _HYPOTHESIS):
            mistakes += _side_mistakes(table[side], side, where)
    return mistakes


def _hypotheses(tables: list[Any], source: str) -> tuple[list[Hypothesis], list[str]]:
    """The hypotheses of a preset's own `[[hypothesis]]` tables and the mistakes of the others (an id twice, too)."""
    found: list[Hypothesis] = []
    mistakes: list[str] = []
    for i, table in enumerate(tables):
        where = f"{source}, [[hypothesis]] {i + 1}"
        where += f" (`{table['id']}`)" if isinstance(table, dict) and _typed(table, "id", _HYPOTHESIS) else ""
        if said := _hypothesis_mistakes(table, where):
            mistakes += said
        elif any(h.id == table["id"] for h in found):
            mistakes.append(f"{where}: id `{table['id']}` is declared twice; give each hypothesis its own id")
        else:
            found.append(Hypothesis.from_table(table))
    return found, mistakes


def _merged(hypotheses: list[Hypothesis], more: Sequence[Hypothesis], source: str) -> tuple[list[Hypothesis], list[str]]:
    """`hypotheses` and then `more` (an include's, or the preset's own), one of each id: the same declaration twice (two
    includes sharing a fragment) is kept once, two different ones under one id are a mistake."""
    out, mistakes = list(hypotheses), []
    for h in more:
        same = next((g for g in out if g.id == h.id), None)
        if same is None:
            out.append(h)
        elif same != h:
            mistakes.append(f"{source}: hypothesis `{h.id}` is declared twice, differently (the preset and an include, "
                            f"or two includes); give one another id")
    return out, mistakes


def _seeds(value: int | list[Any], where: str) -> tuple[int, ...]:
    """`seeds = N` (0..N-1) or an explicit list of distinct seeds."""
    if isinstance(value, int):
        if value < 1:
            raise SpecError(f"{where}: `seeds` = {value} must be >= 1 (the number of seeds) or a list of seeds")
        return tuple(range(value))
    try:
        for seed in value:
            check_seed(seed)
    except ValueError as exc:
        raise SpecError(f"{where}: `seeds`: every {exc}") from exc
    if not value or len(set(value)) != len(value):
        raise SpecError(f"{where}: `seeds` = {value!r} must be a non-empty list of distinct seeds")
    return tuple(value)


def _read(name_or_path: str) -> tuple[str, str, Path | None]:
    """(text, name, path) of a preset file, or of a shipped preset (path None)."""
    path = Path(name_or_path)
    if path.suffix == ".toml" or len(path.parts) > 1:
        if not path.is_file():
            raise SpecError(f"preset file `{name_or_path}` does not exist ({path.resolve()} is no file); "
                            f"shipped presets: {', '.join(preset_names())}")
        try:
            return path.read_text(encoding="utf-8"), path.stem, path
        except (OSError, UnicodeDecodeError) as exc:
            raise SpecError(f"preset file {path}: cannot be read: {exc}") from exc
    if name_or_path not in _shipped():  # a `_` fragment is found by name too (to be included), not listed
        raise unknown("preset", name_or_path, preset_names(), "Shipped presets (or give a .toml path)")
    return (resources.files("icrl_bench.suite.presets") / f"{name_or_path}.toml").read_text(), name_or_path, None


def load_preset(name_or_path: str, _including: tuple[str, ...] = ()) -> Preset:
    """A shipped preset by name, or a TOML file by path; `include = [...]` pulls in other presets' experiments.

    A preset is data: it is parsed with tomllib and checked against the schema (unknown keys are errors at every
    level), and nothing in it is imported or run. Included paths are relative to the including file. Every mistake is
    found before any is said: they are raised together, one per line, as a PresetError (which keeps the valid part).
    """
    text, name, path = _read(name_or_path)
    source = f"preset file {path}" if path else f"preset `{name}`"
    key = str(path.resolve()) if path else name
    if key in _including:
        raise SpecError(f"{source} includes itself: {' -> '.join([*_including, key])}; remove one `include`")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{source}: not valid TOML: {exc}") from exc
    mistakes = _table_mistakes(data, _TOP, [], source)
    reference = data.get("reference") if _typed(data, "reference", _TOP) else None
    if reference is not None and (said := _table_mistakes(reference, _REFERENCE, ["name"], f"{source}, reference")):
        mistakes, reference = mistakes + said, None
    experiments, origins, unchecked, hypotheses = [], [], [], []
    for inc in data["include"] if _typed(data, "include", _TOP) else []:
        if not isinstance(inc, str):
            mistakes.append(f"{source}: `include` entries must be preset names or .toml paths, got {inc!r}")
            continue
        target = str(path.parent / inc) if path and inc.endswith(".toml") else inc
        try:
            included = load_preset(target, (*_including, key))
        except PresetError as exc:
            mistakes += [f"{source}: include `{inc}`: {line}" for line in str(exc).splitlines()]
            included, unchecked = exc.partial, [*unchecked, *exc.unchecked]
        except (KeyError, ValueError) as exc:
            mistakes.append(f"{source}: include `{inc}`: {exc}")
            continue
        experiments += included.experiments
        origins += included.origins
        hypotheses, said = _merged(hypotheses, included.hypotheses, f"{source}: include `{inc}`")
        mistakes += said
    own, said = _hypotheses(data["hypothesis"] if _typed(data, "hypothesis", _TOP) else [], source)
    hypotheses, merged = _merged(hypotheses, own, source)
    mistakes += said + merged
    for i, exp in enumerate(data["experiment"] if _typed(data, "experiment", _TOP) else []):
        where = f"{source}, [[experiment]] {i + 1}"
        if said := _experiment_mistakes(exp, where):
            mistakes += said
            if isinstance(exp, dict):
                unchecked.append((f"{where} (env {exp['env']})" if isinstance(exp.get("env"), str) else where, exp))
            continue
        experiments.append(exp)
        origins.append(f"{where} (env {exp['env']})")
    seeds: tuple[int, ...] = (0,)  # for the checks of the rest, where the preset's own are wrong
    try:
        seeds = _seeds(data["seeds"] if _typed(data, "seeds", _TOP) else 3, source)
    except SpecError as exc:
        mistakes.append(str(exc))
    executor = data["executor"] if _typed(data, "executor", _TOP) else "serial"
    if executor not in EXECUTORS:
        mistakes.append(f"{source}: `executor`: {unknown('executor', executor, EXECUTORS)}")
        executor = "serial"
    preset = Preset(name=name, description=data["description"] if _typed(data, "description", _TOP) else "",
                    seeds=seeds, experiments=tuple(experiments), origins=tuple(origins), executor=executor,
                    reference=reference, hypotheses=tuple(hypotheses), source=str(path.resolve()) if path else name)
    if mistakes:
        raise PresetError(mistakes, preset, unchecked)
    return preset


_OVERRIDABLE = ("budget", "learner_kwargs", "env_kwargs")


def _override_value(text: str) -> Any:
    """A TOML value (`5000`, `1e-3`, `[64, 64]`, `"MlpPolicy"`, `true`); anything else is taken as a plain string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _given(texts: Sequence[str]) -> str:
    """`twice: 3 and 5`, `3 times: 3, 5 and 7`: how often a --set key was given, and its values."""
    times = "twice" if len(texts) == 2 else f"{len(texts)} times"
    return f"{times}: {', '.join(texts[:-1])} and {texts[-1]}"


def with_overrides(preset: Preset, sets: Sequence[str]) -> Preset:
    """The preset with `--set section.key=value` applied to every experiment (sections: budget, learner_kwargs,
    env_kwargs; `learner=NAME` too), checked again like the preset itself; a changed spec is a new run, as always.
    A key given twice is a mistake (which value was meant is not for the suite to guess)."""
    changes: dict[tuple[str, str | None], Any] = {}
    texts: dict[str, list[str]] = {}
    problems = []
    for item in sets:
        name, sep, text = item.partition("=")
        section, dot, key = name.strip().partition(".")
        if not sep or (section != "learner" and (section not in _OVERRIDABLE or not dot or not key)):
            hint = did_you_mean(section, [*_OVERRIDABLE, "learner"])
            problems.append(f"--set `{item}`: expected SECTION.KEY=VALUE with SECTION one of {', '.join(_OVERRIDABLE)} "
                            f"(or learner=NAME).{hint}")
            continue
        changes[section, key or None] = _override_value(text.strip())
        texts.setdefault(name.strip(), []).append(text.strip())
    problems += [f"--set `{name}` given {_given(given)}; give it once" for name, given in texts.items() if len(given) > 1]
    if problems:
        raise SpecError("\n".join(problems))
    experiments = []
    for i, exp in enumerate(preset.experiments):
        exp = {**exp}
        for (section, key), value in changes.items():
            if key is None:
                exp[section] = value
            else:
                exp[section] = {**exp.get(section, {}), key: value}
        problems += _experiment_mistakes(exp, f"preset `{preset.name}` with --set {' '.join(sets)}, [[experiment]] {i + 1}")
        experiments.append(exp)
    if problems:
        raise SpecError("\n".join(dict.fromkeys(problems)))
    return replace(preset, experiments=tuple(experiments))
