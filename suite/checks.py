"""What `icrl-bench run` checks before it trains anything, so that a mistake costs seconds, not a benchmark.

A mistake in the preset or on the command line (a name, a parameter, an env or learner that does not fit) is a
SpecError listing every such mistake: nothing runs. Out-of-tree code that fails (a module that does not import,
a factory that raises) leaves out only the runs that need it, with the module and the error; the rest runs.
"""

from __future__ import annotations

import reprlib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

from icrl_bench.suite.env_check import check_env, check_env_name
from icrl_bench.suite.errors import AlgorithmError, RegistryError, SpecError, did_you_mean
from icrl_bench.suite.origin import RunOrigin, origins
from icrl_bench.suite.registry import ALGORITHMS
from icrl_bench.suite.spec import Preset, PresetError, RunSpec, json_key, load_preset, with_overrides

_SHORT = reprlib.Repr()
"""Plugin objects in messages: their repr, cut at 160 characters."""
_SHORT.maxother = 160


@dataclass
class Plan:
    """The runs to start, one message per algorithm left out because its out-of-tree code failed, and one per run the
    preset names more than once (it runs, and counts, once)."""

    specs: list[RunSpec]
    left_out: list[str] = field(default_factory=list)
    duplicates: list[str] = field(default_factory=list)
    origins: dict[str, RunOrigin] = field(default_factory=dict)
    """Each run id's origin, which `run` records when it creates the run."""


Entry = tuple[str, Mapping[str, Any]]
"""(where, experiment): an `[[experiment]]` of a preset and where it was written."""


def _entries(preset: Preset, unchecked: Sequence[Entry]) -> list[Entry]:
    """The preset's experiments, then those its file got wrong (`unchecked`), each with where it was written."""
    return [(preset.where(i), exp) for i, exp in enumerate(preset.experiments)] + list(unchecked)


def _algo_names(exp: Mapping[str, Any]) -> list[tuple[int, str]]:
    """(index, name) of each `[[experiment.algo]]` entry of `exp` that has a name (a file's mistakes may leave some out)."""
    algos = exp.get("algo")
    return [(j, algo["name"]) for j, algo in enumerate(algos if isinstance(algos, list) else [])
            if isinstance(algo, dict) and isinstance(algo.get("name"), str)]


def _check_filters(preset: Preset, algos: Sequence[str] | None, envs: Sequence[str] | None,
                   unchecked: Sequence[Entry]) -> None:
    entries = _entries(preset, unchecked)
    algo_names = sorted({name for _, exp in entries for _, name in _algo_names(exp)})
    env_ids = sorted({exp["env"] for _, exp in entries if isinstance(exp.get("env"), str)})
    filters = (("--algo", "algorithms", algos, algo_names), ("--env", "envs", envs, env_ids))
    for flag, kind, asked, present in filters:
        for name in asked or []:
            if name not in present:
                raise SpecError(f"{flag} `{name}` is not in preset `{preset.name}`.{did_you_mean(name, present)} "
                                f"Its {kind}: {', '.join(present)}.")


def _on_learners(preset: Preset, specs: list[RunSpec], learners: Sequence[str] | None) -> list[RunSpec]:
    """The runs on the `--learner`s asked for; one the (filtered) preset does not use is a mistake, said with its
    learners, as `--algo` and `--env` are."""
    if not learners:
        return specs
    present = sorted({spec.learner for spec in specs})
    for name in learners:
        if name not in present:
            raise SpecError(f"--learner `{name}` is not used by preset `{preset.name}` (after --algo / --env)."
                            f"{did_you_mean(name, present)} Its learners: {', '.join(present) or 'none'}.")
    return [spec for spec in specs if spec.learner in learners]


def _unknown_envs(entries: Sequence[Entry], envs: Sequence[str] | None) -> tuple[list[str], set[str]]:
    """Each experiment's env id registered and its env_kwargs options the env takes, whatever its algorithms (an
    unknown algorithm must not hide a mistyped env): a message per distinct bad setting, and the settings' keys."""
    problems: list[str] = []
    bad: set[str] = set()
    for where, exp in entries:
        env_id, env_kwargs = exp.get("env"), exp.get("env_kwargs", {})
        if not isinstance(env_id, str) or ":" in env_id or (envs and env_id not in envs):
            continue  # no id, or one the preset file already refused
        kwargs = env_kwargs if isinstance(env_kwargs, dict) else {}
        key = json_key([env_id, kwargs])
        if key in bad:
            continue
        try:
            check_env_name(env_id, kwargs)
        except RegistryError as exc:
            problems.append(f"{where}: {exc}")
            bad.add(key)
    return problems, bad


def _unknown_algorithms(entries: Sequence[Entry], algos: Sequence[str] | None) -> dict[str, str]:
    """Each algorithm name that is not registered (and --algo asks for), with where it is first named."""
    registered = set(ALGORITHMS.names())
    missing: dict[str, str] = {}
    for where, exp in entries:
        for j, name in _algo_names(exp):
            if name not in registered and (not algos or name in algos):
                missing.setdefault(name, f"{where}, [[experiment.algo]] {j + 1} (`{name}`)")
    return missing


IMPORT_HINT = "If it is defined in a module of yours, pass --import MODULE (or install it with an entry point)."


def plan(preset: Preset, algos: Sequence[str] | None = None, envs: Sequence[str] | None = None,
         seeds: int | None = None, unchecked: Sequence[Entry] = (), overrides: Sequence[str] = (),
         learners: Sequence[str] | None = None) -> Plan:
    """The preset's runs after every check (names, parameters, env and learner, each distinct setting built once);
    every mistake found is raised at once. `unchecked`: the experiments the preset file got wrong (a PresetError's),
    whose env ids and algorithm names are checked too; `overrides`: the `--set`s applied, for the runs' origins;
    `learners`: only the runs on these inner learners (as `--algo` and `--env` keep only theirs)."""
    _check_filters(preset, algos, envs, unchecked)
    entries = _entries(preset, unchecked)
    problems, bad_envs = _unknown_envs(entries, envs)
    missing = _unknown_algorithms(entries, algos)
    left_out = []
    if ALGORITHMS.import_errors:  # an out-of-tree module failed that could have defined them: leave out their runs
        left_out = [f"algorithm `{name}` left out: {_unknown(name)}" for name in missing]
    else:  # a typo, or a module not imported
        problems += [f"{where}: {_unknown(name)} {IMPORT_HINT}" for name, where in missing.items()]
    wanted = [name for name in (algos or preset.algorithms()) if name not in missing]
    located: list[tuple[RunSpec, int, int]] = []
    try:
        located = preset.expand_located(algos=wanted, envs=envs, seeds=seeds, resolve=ALGORITHMS.resolve) if wanted else []
    except SpecError as exc:  # parameter mistakes, in every entry at once
        problems += str(exc).splitlines()
    specs, duplicates = _distinct(preset, [spec for spec, _, _ in located])
    specs = _on_learners(preset, specs, learners)
    built, built_problems, broken = _build_algorithms(preset, specs)
    problems += built_problems
    left_out += broken.values()
    specs = [s for s in specs if s.algo not in broken]
    problems += _check_solvers(preset, specs, built, bad_envs)
    problems += _check_reference(preset, specs)
    if problems:
        raise SpecError("\n".join(dict.fromkeys(problems)))
    defaults = {name: ALGORITHMS.get(name).defaults for name in {spec.algo for spec in specs}}
    kept = {spec.run_id for spec in specs}
    return Plan(specs, left_out, duplicates,
                origins(preset, [entry for entry in located if entry[0].run_id in kept], defaults, overrides))


def plan_preset(name_or_path: str, sets: Sequence[str] = (), algos: Sequence[str] | None = None,
                envs: Sequence[str] | None = None, seeds: int | None = None,
                learners: Sequence[str] | None = None) -> tuple[Preset, Plan]:
    """What `icrl-bench run` / `plan` check: the preset loaded, its `--set` overrides applied, its runs planned; every
    mistake of the three said at once (the file's own, then the names and settings of the rest of it)."""
    mistakes: list[str] = []
    unchecked: tuple[Entry, ...] = ()
    try:
        preset = load_preset(name_or_path)
    except PresetError as exc:  # the file's mistakes: the pre-flight goes on with what of it is valid
        mistakes, preset, unchecked = str(exc).splitlines(), exc.partial, exc.unchecked
    try:
        preset = with_overrides(preset, sets)
        planned = plan(preset, algos=algos, envs=envs, seeds=seeds, unchecked=unchecked, overrides=sets,
                       learners=learners)
    except SpecError as exc:
        mistakes += str(exc).splitlines()
    if mistakes:
        raise SpecError("\n".join(dict.fromkeys(mistakes)))
    return preset, planned


def _where(preset: Preset, spec: RunSpec) -> str:
    """Where in `preset` the entry that produced `spec` was written (for messages about the run)."""
    return preset.locate(spec, ALGORITHMS.defaults_of(spec.algo))


def _distinct(preset: Preset, specs: list[RunSpec]) -> tuple[list[RunSpec], list[str]]:
    """Each run once, in preset order, and a message for each run the preset names n > 1 times."""
    counts: dict[str, int] = {}
    first: dict[str, RunSpec] = {}
    for spec in specs:
        counts[spec.run_id] = counts.get(spec.run_id, 0) + 1
        first.setdefault(spec.run_id, spec)
    said = [f"{_where(preset, first[rid])}: {first[rid].label} on {first[rid].env_id} seed={first[rid].seed} is named "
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
            algorithm = ALGORITHMS.make(spec.algo, **spec.params)
        except AlgorithmError as exc:  # its own code failed: only its runs are left out
            broken[spec.algo] = f"algorithm `{spec.algo}` left out: {exc}"
            continue
        except (KeyError, TypeError, ValueError) as exc:
            problems.append(f"{_where(preset, spec)}: {exc}")
            continue
        if callable(getattr(algorithm, "run", None)):
            built[key] = algorithm
        else:  # e.g. a bare multiplier rule, not wrapped in MultiplierMethod: it would fail as the first run starts
            problems.append(f"{_where(preset, spec)}: algorithm `{spec.algo}` ({ALGORITHMS.get(spec.algo).where}) "
                            f"returned {_SHORT.repr(algorithm)} (a {type(algorithm).__qualname__}), which has no "
                            f"`run(ctx)` method: a factory returns an Algorithm (see suite/registry.py), e.g. "
                            f"MultiplierMethod(rule) for a multiplier rule")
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


def _check_solvers(preset: Preset, specs: list[RunSpec], built: dict[str, Any], bad_envs: set[str]) -> list[str]:
    """Each distinct env setting made and stepped once (`check_env`), for every algorithm alike; then each algorithm's
    `check(spec)` (the Algorithm protocol's optional pre-flight, else the registry's default) once per setting.
    `bad_envs`: the env settings already found wrong (their runs are not checked further)."""
    found: dict[str, list[str]] = {}  # each problem -> where in the preset it was found
    seen: set[str] = set()
    bad_envs = set(bad_envs)

    def ask(key: str, check: Callable[[RunSpec], None], spec: RunSpec) -> bool:
        """Run `check(spec)` once per `key`; False (and the problem said) when it raised."""
        if key in seen:
            return True
        seen.add(key)
        try:
            check(spec)
        except Exception as exc:  # whatever the env or the learner rejects, said before any training
            said = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc  # a KeyError's str() is its repr
            ours = isinstance(exc, KeyError | TypeError | ValueError)
            found.setdefault(str(said) if ours else f"{type(exc).__name__}: {exc}", []).append(_where(preset, spec))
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
    return [f"{wheres[0]}{f' and {len(wheres) - 1} more entries' if len(wheres) > 1 else ''}: {problem}"
            for problem, wheres in found.items()]  # a learner option every algorithm of an experiment shares: once
