"""The algorithm registry: a decorator, defaults read from the factory's signature, clear errors.

Built-in algorithms live in `baselines/`; out-of-tree ones register through the entry-point group
`icrl_bench.algorithms` (loaded on first lookup) or by being imported (`icrl-bench --import MODULE`).
"""

from __future__ import annotations

import importlib
import inspect
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any, Protocol

from icrl_bench.suite.context import RunContext
from icrl_bench.suite.errors import AlgorithmError, ParameterError, RegistryError, did_you_mean, unknown
from icrl_bench.suite.records import IterationRecord
from icrl_bench.suite.spec import RunSpec

ENTRY_POINT_GROUP = "icrl_bench.algorithms"
__all__ = ["ALGORITHMS", "AlgorithmError", "ParameterError", "Registry", "RegistryError", "register"]


class Algorithm(Protocol):
    """What a registered factory returns: runs outer iterations and yields one record per iteration.

    It may also have `check(spec)`, the pre-flight `icrl-bench run` asks of it before anything trains (raise a
    SuiteError, KeyError, TypeError or ValueError saying what does not fit); without one it gets the registry's
    `default_check` (the built-in learners' check). The env itself is checked for every algorithm alike."""

    def run(self, ctx: RunContext) -> Iterator[IterationRecord]: ...


@dataclass(frozen=True)
class AlgorithmSpec:
    """A registered algorithm: its factory, the defaults of the factory's keyword arguments and its summary.

    `added` names parameters added after runs of the algorithm were stored, whose default keeps its old behaviour:
    at that default they stay out of a run's spec, so the stored runs keep their ids (a run id hashes the spec).
    `per_constraint` names the number parameters that also take a list, one value per constraint (their annotation
    admits a list, e.g. `c: float | list[float]`)."""

    name: str
    factory: Callable[..., Algorithm]
    defaults: Mapping[str, Any]
    summary: str
    added: frozenset[str] = frozenset()
    per_constraint: frozenset[str] = frozenset()
    renamed: Mapping[str, str] = field(default_factory=dict)
    """Old parameter name -> its new name: a preset that gives the old one is told the new one."""

    @property
    def where(self) -> str:
        """`module.qualname` of the factory: where a message sends the reader of a plugin's mistake."""
        return f"{self.factory.__module__}.{self.factory.__qualname__}"


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _finite(value: Any) -> bool:
    """False for an infinite or NaN number, or a list holding one: no parameter range admits them."""
    if isinstance(value, list):
        return all(map(_finite, value))
    return not isinstance(value, float) or math.isfinite(value)


def _as_param(value: Any, default: Any) -> Any:
    """An int where the default is a float becomes a float (so `c = 1` and `c = 1.0` are one run), in lists too."""
    if isinstance(default, float) and isinstance(value, list):
        return [float(v) for v in value]
    return float(value) if isinstance(default, float) and isinstance(value, int) and not isinstance(value, bool) else value


class Registry:
    """Name -> AlgorithmSpec. Entry points are loaded lazily, on the first lookup."""

    def __init__(self, group: str, builtin: str | None = None) -> None:
        self._specs: dict[str, AlgorithmSpec] = {}
        self._group, self._builtin, self._loaded = group, builtin, False
        self.import_errors: dict[str, str] = {}  # module -> "Type: message" of each entry point that failed to load
        self.default_check: Callable[[Algorithm, RunSpec], None] | None = None
        """The pre-flight of an algorithm that has no `check(spec)` of its own: set by the built-in package (the inner
        solver's build, with a safety layer where the algorithm's `safety_layer` is true), so the core names none."""

    def register(self, name: str, added: tuple[str, ...] = (),
                 renamed: Mapping[str, str] | None = None) -> Callable[[Callable[..., Algorithm]], Callable[..., Algorithm]]:
        """Decorator: `@register("my-algo")` above a factory whose keyword arguments are its parameters.

        `added`: parameters new to an algorithm that has stored runs, whose default is the old behaviour (left out of
        a spec at that default, so old runs keep their ids and nothing reruns). `renamed`: old name -> new name of a
        parameter, so that a preset giving the old name is told the new one."""

        def deco(factory: Callable[..., Algorithm]) -> Callable[..., Algorithm]:
            if name in self._specs and self._specs[name].factory is not factory:
                raise ValueError(f"algorithm `{name}` is already registered by {self._specs[name].factory.__module__}")
            sig = inspect.signature(factory)
            missing = [p.name for p in sig.parameters.values() if p.default is inspect.Parameter.empty]
            if missing:
                raise TypeError(f"`{name}`: every factory parameter needs a default, these have none: {missing}")
            defaults = {p.name: p.default for p in sig.parameters.values()}
            if unknown_added := sorted(set(added) - set(defaults)):
                raise TypeError(f"`{name}`: `added` names {unknown_added}, which are not parameters of the factory")
            summary = (inspect.getdoc(factory) or "").split("\n")[0]
            lists = frozenset(p.name for p in sig.parameters.values() if "list[" in str(p.annotation))
            if unknown_new := sorted(set((renamed or {}).values()) - set(defaults)):
                raise TypeError(f"`{name}`: `renamed` names {unknown_new}, which are not parameters of the factory")
            self._specs[name] = AlgorithmSpec(name, factory, defaults, summary, frozenset(added), lists, dict(renamed or {}))
            return factory

        return deco

    def _load(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        if self._builtin:
            importlib.import_module(self._builtin)
        for ep in metadata.entry_points(group=self._group):
            try:
                ep.load()
            except Exception as exc:  # a broken plugin must not take the built-in algorithms down with it
                self.import_errors[ep.value] = f"{type(exc).__name__}: {exc}"

    def import_module(self, module: str) -> None:
        """Import a module the user named (`--import`); when it raises, unregister the algorithms it registered before
        failing and re-raise, so that nothing of a half-imported module stays usable."""
        self._load()  # the built-ins and entry points first: a user module that imports them must not roll them back
        before = set(self._specs)
        try:
            importlib.import_module(module)
        except Exception:
            for name in set(self._specs) - before:
                del self._specs[name]
            raise

    def failed_imports(self) -> str:
        """` Not loaded: module `m` failed to import: Error: ....` when some module failed, else ""."""
        if not self.import_errors:
            return ""
        return " Not loaded: " + "; ".join(f"module `{m}` failed to import: {e}" for m, e in self.import_errors.items()) + "."

    def names(self) -> list[str]:
        self._load()
        return sorted(self._specs)

    def get(self, name: str) -> AlgorithmSpec:
        self._load()
        if name not in self._specs:
            error = unknown("algorithm", name, self._specs, "Registered")
            raise RegistryError(str(error) + self.failed_imports())
        return self._specs[name]

    def defaults_of(self, name: str) -> Mapping[str, Any]:
        """The parameter defaults of algorithm `name`; none for a name not registered (a plugin not imported)."""
        self._load()
        return self._specs[name].defaults if name in self._specs else {}

    def resolve(self, name: str, params: Mapping[str, Any]) -> dict[str, Any]:
        """The factory's defaults overridden by `params` (an `added` parameter at its default left out); unknown names
        mistyped and non-finite values are rejected."""
        spec = self.get(name)
        valid = sorted(spec.defaults)
        if moved := [key for key in params if key in spec.renamed]:
            raise RegistryError("; ".join(f"`{name}`: parameter `{key}` is now `{spec.renamed[key]}`" for key in moved))
        wrong = [key for key in params if key not in spec.defaults]
        if len(wrong) == 1:
            hint = did_you_mean(wrong[0], valid)
            raise RegistryError(f"`{name}` has no parameter `{wrong[0]}`.{hint} Valid: {', '.join(valid) or '(none)'}.")
        if wrong:  # every unknown name at once, each with its closest valid one
            said = ", ".join(f"`{key}`" + (f" ({hint.strip().lower()})" if (hint := did_you_mean(key, valid)) else "")
                             for key in wrong)
            raise RegistryError(f"`{name}` has no parameters {said}. Valid: {', '.join(valid) or '(none)'}.")
        for key, value in params.items():
            default = spec.defaults[key]
            if not _finite(value):
                raise ParameterError(f"`{name}`: parameter `{key}` = {value!r} is not a finite number (inf and nan are "
                                     f"in no parameter's range)")
            if key in spec.per_constraint and isinstance(value, list) and value and all(map(_is_number, value)):
                continue
            ok = default is None or isinstance(value, type(default)) or (isinstance(default, float) and isinstance(value, int))
            if not ok or (isinstance(value, bool) and not isinstance(default, bool)):
                kind = type(default).__name__ + (" or a list of numbers, one per constraint" if key in spec.per_constraint
                                                 else "")
                raise TypeError(f"`{name}`: parameter `{key}` takes {kind} (default {default!r}), got {value!r}")
        return {k: _as_param(v, spec.defaults[k]) for k, v in {**spec.defaults, **params}.items()
                if not (k in spec.added and v == spec.defaults[k])}

    def make(self, name: str, **params: Any) -> Algorithm:
        """Build the algorithm `name` with `params` over its defaults.

        A value out of range raises ParameterError (`al-rl`: parameter ...); any other failure of the factory
        raises AlgorithmError naming the factory's module, so that a broken plugin is told apart from a bad preset.
        """
        spec, resolved = self.get(name), self.resolve(name, params)
        try:
            return spec.factory(**resolved)
        except ParameterError as exc:
            raise ParameterError(f"`{name}`: {exc}") from exc
        except Exception as exc:
            raise AlgorithmError(f"algorithm `{name}` ({spec.where}) failed to build: {type(exc).__name__}: {exc}") from exc

    def __iter__(self) -> Iterator[AlgorithmSpec]:
        return iter(self.get(n) for n in self.names())


ALGORITHMS = Registry(ENTRY_POINT_GROUP, builtin="icrl_bench.baselines")
register = ALGORITHMS.register
