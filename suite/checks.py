"""What `icrl-bench run` checks before it trains anything, so that a mistake costs seconds, not a benchmark.

A mistake in the preset or on the command line (a name, a parameter, an env or learner that does not fit) is a
SpecError listing every such mistake: nothing runs. Out-of-tree code that fails (a module that does not import,
a factory that raises) leaves out only the runs that need it, with the module and the error; the rest runs.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

from icrl_bench.suite.env_check import check_env
from icrl_bench.suite.errors import AlgorithmError, SpecError, did_you_mean
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Preset, RunSpec, json_key


@dataclass
class Plan:
    """The runs to start, one message per algorithm left out because its out-of-tree code failed, and one per run the
    preset names more than once (it runs, and counts, once)."""

    specs: list[RunSpec]
    left_out: list[str] = field(default_factory=list)
    duplicates: list[str] = field(default_factory=list)


def _check_filters(preset: Preset, algos: Sequence[str] | None, envs: Sequence[str] | None) -> None:
    filters = (("--algo", "algorithms", algos, preset.algorithms()), ("--env", "envs", envs, preset.env_ids()))
    for flag, kind, asked, present in filters:
        for name in asked or []:
            if name not in present:
                raise SpecError(f"{flag} `{name}` is not in preset `{preset.name}`.{did_you_mean(name, present)} "
                                f"Its {kind}: {', '.join(present)}.")


def plan(preset: Preset, algos: Sequence[str] | None = None, envs: Sequence[str] | None = None,
         seeds: int | None = None) -> Plan:
    """The preset's runs after every check (names, parameters, env and learner, each distinct setting built once)."""
    _check_filters(preset, algos, envs)
    registered = set(ALGORITHMS.names())
    missing = [name for name in preset.algorithms() if name not in registered and (not algos or name in algos)]
    if missing and not ALGORITHMS.import_errors:  # a typo: no out-of-tree module failed that could have defined it
        raise SpecError("\n".join(f"preset `{preset.name}`: {_unknown(name)}" for name in missing))
    left_out = [f"algorithm `{name}` left out: {_unknown(name)}" for name in missing]
    wanted = [name for name in (algos or preset.algorithms()) if name not in missing]
    specs, duplicates = _distinct(preset, preset.expand(algos=wanted, envs=envs, seeds=seeds, resolve=ALGORITHMS.resolve)
                                  if wanted else [])
    built, problems, broken = _build_algorithms(preset, specs)
    left_out += broken.values()
    specs = [s for s in specs if s.algo not in broken]
    problems += _check_solvers(preset, specs, built)
    problems += _check_reference(preset, specs)
    if problems:
        raise SpecError("\n".join(dict.fromkeys(problems)))
    return Plan(specs, left_out, duplicates)


def _distinct(preset: Preset, specs: list[RunSpec]) -> tuple[list[RunSpec], list[str]]:
    """Each run once, in preset order, and a message for each run the preset names n > 1 times."""
    counts: dict[str, int] = {}
    first: dict[str, RunSpec] = {}
    for spec in specs:
        counts[spec.run_id] = counts.get(spec.run_id, 0) + 1
        first.setdefault(spec.run_id, spec)
    said = [f"{preset.locate(first[rid])}: {first[rid].label} on {first[rid].env_id} seed={first[rid].seed} is named "
            f"{n} times in the preset (the same spec); it runs once" for rid, n in counts.items() if n > 1]
    return list(first.values()), said


def _unknown(name: str) -> str:
    """The registry's message for an algorithm it does not hold (with the modules that failed to import)."""
    try:
        ALGORITHMS.get(name)
    except KeyError as exc:
        return str(exc)
    return ""


def _build_algorithms(preset: Preset, specs: list[RunSpec]) -> tuple[dict[str, Any], list[str], dict[str, str]]:
    """Each distinct (algorithm, parameters) built once: the built ones, parameter mistakes, broken algorithms."""
    built: dict[str, Any] = {}
    problems: list[str] = []
    broken: dict[str, str] = {}
    for spec in specs:
        key = json_key([spec.algo, spec.params])
        if key in built or spec.algo in broken:
            continue
        built[key] = None
        try:
            built[key] = ALGORITHMS.make(spec.algo, **spec.params)
        except AlgorithmError as exc:  # its own code failed: only its runs are left out
            broken[spec.algo] = f"algorithm `{spec.algo}` left out: {exc}"
        except (KeyError, TypeError, ValueError) as exc:
            problems.append(f"{preset.locate(spec)}: {exc}")
    return built, problems, broken


def _check_reference(preset: Preset, specs: list[RunSpec]) -> list[str]:
    """The preset's `reference` names an algorithm of the preset and matches some of its planned runs of that
    algorithm (else its report would compare against nothing)."""
    ref = preset.reference
    if ref is None or not specs:
        return []
    names = preset.algorithms()
    if ref["name"] not in names:
        return [f"preset `{preset.name}`: reference `{ref['name']}` is no algorithm of the preset."
                f"{did_you_mean(ref['name'], names)} Its algorithms: {', '.join(names)}."]
    named = [spec for spec in specs if spec.algo == ref["name"]]  # none when --algo leaves the reference out
    defaults = ALGORITHMS.get(ref["name"]).defaults
    if named and not any(preset.is_reference(spec, defaults) for spec in named):
        return [f"preset `{preset.name}`: reference `{preset.reference_label}` matches none of the preset's "
                f"`{ref['name']}` runs; its params must be values those runs have"]
    return []


def _check_solvers(preset: Preset, specs: list[RunSpec], built: dict[str, Any]) -> list[str]:
    """Each distinct env setting made and stepped once (`check_env`), for every algorithm alike; then each algorithm's
    `check(spec)` (the Algorithm protocol's optional pre-flight, else the registry's default) once per setting."""
    problems: list[str] = []
    seen: set[str] = set()
    bad_envs: set[str] = set()

    def ask(key: str, check: Callable[[RunSpec], None], spec: RunSpec) -> bool:
        """Run `check(spec)` once per `key`; False (and the problem said) when it raised."""
        if key in seen:
            return True
        seen.add(key)
        try:
            check(spec)
        except Exception as exc:  # whatever the env or the learner rejects, said before any training
            ours = isinstance(exc, KeyError | TypeError | ValueError)
            problems.append(f"{preset.locate(spec)}: {exc if ours else f'{type(exc).__name__}: {exc}'}")
            return False
        return True

    for spec in specs:
        env_key = json_key([spec.env_id, spec.env_kwargs])
        if env_key in bad_envs or not ask(env_key, check_env, spec):
            bad_envs.add(env_key)  # the env itself is wrong: an algorithm's check would only repeat it
            continue
        algorithm = built.get(json_key([spec.algo, spec.params]))
        default = ALGORITHMS.default_check
        check = getattr(algorithm, "check", None) or (partial(default, algorithm) if default and algorithm else None)
        if check is not None:
            run_key = json_key([spec.algo, spec.params, env_key, spec.learner, spec.learner_kwargs, spec.budget])
            ask(run_key, check, spec)
    return problems
