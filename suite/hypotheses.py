"""Hypotheses as data: what a preset's report judges, declared in its `[[hypothesis]]` tables (checked in
`suite.spec`, judged in `reports.claims`). Nothing here names an algorithm: a hypothesis names the configurations it
compares by algorithm and parameters.

Three kinds:

- `trend`: a metric decreases (or increases) as one parameter (`family.vary`) grows, among the configurations of one
  algorithm that differ only in it; optionally another algorithm with the same other parameters (less
  `family.join.without`) joins the family at a level (`family.join.level`, default 0).
- `too-large`: on such a family, the best smaller level (the best by the metric's mean among those whose final policies
  meet the constraint in every seed, where some do) is better on the metric than the largest level.
- `pairwise`: side `a` is better than side `b` on each of `metrics`; `b` is each configuration of its algorithm (and
  parameters), or the one matched to each `a` (`b.match`: parameter = an arithmetic expression over `a`'s parameters,
  the other parameters `a`'s less `b.without`), or the one picked as the `best` of its configurations.
"""

from __future__ import annotations

import ast
import math
import operator
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Metric:
    """A run metric a hypothesis may name: which way is better and how the report words it."""

    higher: bool
    better: str
    """`converges sooner`: what being better on it is called (a pairwise row's comparison ends with it)."""
    mean: str
    """`mean conv. iter (censored = K)`: the heading of its per-level means in a trend's numbers."""


METRICS = {
    "convergence": Metric(False, "converges sooner", "mean conv. iter (censored = K)"),
    "train_violation": Metric(False, "less train violation", "mean train violation"),
    "final_return": Metric(True, "higher final return", "mean final return"),
}
"""Metric name -> its orientation and words: convergence counts a censored run as K; lower is better but for returns."""
KINDS = ("trend", "too-large", "pairwise")
DIRECTIONS = ("decreases", "increases")
PICKS = ("best",)
"""`best`: the best mean final return among the configurations whose final policies meet the constraint in every
seed; if none does, the least mean final violation."""

_OPERATORS: dict[type, Callable[[float, float], float]] = {ast.Add: operator.add, ast.Sub: operator.sub,
                                                          ast.Mult: operator.mul, ast.Div: operator.truediv}
_SIGNS: dict[type, Callable[[float], float]] = {ast.USub: operator.neg, ast.UAdd: operator.pos}


def parse_expression(text: str) -> ast.Expression:
    """`lam0 - rho0 / 2` as a syntax tree of parameter names, numbers, + − * / and parentheses only; anything else (a
    call, an attribute, a power, a comparison) raises ValueError saying what is not allowed. A preset is data: the tree
    is evaluated by `evaluate`, never by Python."""
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as exc:
        raise ValueError(f"`{text}` is not an arithmetic expression ({exc.msg})") from exc
    for node in ast.walk(tree):
        ok = isinstance(node, (ast.Expression, ast.Name, ast.Load, ast.BinOp, ast.UnaryOp, *_OPERATORS, *_SIGNS)) or (
            isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool))
        if not ok:
            raise ValueError(f"`{text}` may hold only parameter names, numbers, + - * / and parentheses, "
                             f"not {ast.unparse(node) if isinstance(node, ast.expr) else type(node).__name__}")
    return tree


def expression_names(text: str) -> set[str]:
    """The parameter names an expression reads."""
    return {n.id for n in ast.walk(parse_expression(text)) if isinstance(n, ast.Name)}


def evaluate(text: str, names: Mapping[str, Any]) -> float:
    """The value of a `parse_expression` expression with `names` bound; KeyError for a name `names` lacks,
    ZeroDivisionError for a division by zero."""

    def value(node: ast.expr) -> float:
        if isinstance(node, ast.Constant):
            return float(node.value)
        if isinstance(node, ast.Name):
            return float(names[node.id])
        if isinstance(node, ast.UnaryOp):
            return _SIGNS[type(node.op)](value(node.operand))
        assert isinstance(node, ast.BinOp)  # parse_expression admits nothing else
        return _OPERATORS[type(node.op)](value(node.left), value(node.right))

    return value(parse_expression(text).body)


def format_value(value: Any) -> str:
    """`1` for 1.0, `0.05`, `true`: a parameter value as the report writes it."""
    if isinstance(value, bool):
        return str(value).lower()
    return f"{float(value):g}" if isinstance(value, (int, float)) else str(value)


def _params_text(params: Mapping[str, Any]) -> str:
    return " ".join(f"{k}={format_value(v)}" for k, v in sorted(params.items()))


@dataclass(frozen=True)
class Join:
    """Another algorithm that joins a family at `level`: its configuration with the family's other parameters less
    `without` (the Lagrangian as AL-RL at ρ0 = 0, whatever c_rho)."""

    algo: str
    level: float = 0.0
    without: tuple[str, ...] = ()


@dataclass(frozen=True)
class Family:
    """The configurations of `algo` (with `params`) that differ only in `vary`, written `symbol` in the report."""

    algo: str
    vary: str
    symbol: str
    params: Mapping[str, Any] = field(default_factory=dict)
    join: Join | None = None

    def describe(self) -> str:
        own = f"{self.algo} runs" + (f" with {_params_text(self.params)}" if self.params else "")
        if self.join is None:
            return f"among {own} that differ only in {self.vary}"
        without = f" (less {', '.join(self.join.without)})" if self.join.without else ""
        return (f"among {own} that differ only in {self.vary}, {self.join.algo} with the same other parameters{without} "
                f"counting as {self.symbol} = {format_value(self.join.level)}")


@dataclass(frozen=True)
class Side:
    """One side of a pairwise hypothesis: the configurations of `algo` that have `params`; for side b, matched to each
    a (`match`, `without`), or the `pick` of them (named in the report by its parameters `by`)."""

    algo: str
    params: Mapping[str, Any] = field(default_factory=dict)
    match: Mapping[str, str] = field(default_factory=dict)
    without: tuple[str, ...] = ()
    pick: str = ""
    by: tuple[str, ...] = ()

    @property
    def matched(self) -> bool:
        """Whether b is matched to each a by a rule (rather than each of b's, or b's pick)."""
        return bool(self.match or self.without)

    def describe(self) -> str:
        text = self.algo + (f" with {_params_text(self.params)}" if self.params else "")
        if self.pick:
            return f"{text} at its {self.pick}" + (f" {', '.join(self.by)}" if self.by else " configuration")
        if self.matched:
            rule = [f"{k} = {v}" for k, v in sorted(self.match.items())]
            rest = "the same other parameters" + (f" (less {', '.join(self.without)})" if self.without else "")
            return f"{text} with {', '.join([*rule, rest])}"
        return text


@dataclass(frozen=True)
class Hypothesis:
    """One declared hypothesis (`[[hypothesis]]`), already checked by `suite.spec`."""

    id: str
    says: str
    kind: str
    metrics: tuple[str, ...]
    direction: str = "decreases"
    family: Family | None = None
    a: Side | None = None
    b: Side | None = None
    defaults: Mapping[str, Any] = field(default_factory=dict)
    """A parameter a configuration's spec leaves out counts as this (runs from before the parameter existed)."""
    missing: str = ""
    """What the report says where no configurations fit (default: a sentence made from the declaration)."""

    @classmethod
    def from_table(cls, table: Mapping[str, Any]) -> Hypothesis:
        """The hypothesis of a `[[hypothesis]]` table that `suite.spec` found no mistake in."""
        fam = table.get("family")
        family = None if fam is None else Family(
            fam["algo"], fam["vary"], fam.get("symbol", fam["vary"]), dict(fam.get("params", {})),
            None if "join" not in fam else Join(fam["join"]["algo"], float(fam["join"].get("level", 0.0)),
                                                tuple(fam["join"].get("without", ()))))
        sides = [None if s is None else Side(s["algo"], dict(s.get("params", {})), dict(s.get("match", {})),
                                             tuple(s.get("without", ())), s.get("pick", ""),
                                             (s["by"],) if isinstance(s.get("by"), str) else tuple(s.get("by", ())))
                 for s in (table.get("a"), table.get("b"))]
        metrics = tuple(table["metrics"]) if "metrics" in table else (table["metric"],)
        return cls(table["id"], table["says"], table["kind"], metrics, table.get("direction", "decreases"), family,
                   sides[0], sides[1], dict(table.get("defaults", {})), table.get("missing", ""))

    @property
    def reason_missing(self) -> str:
        """The not-applicable reason where no configurations fit."""
        if self.missing:
            return self.missing
        if self.family is not None:
            return f"no family of 2 or more {self.family.symbol} {self.family.describe()}"
        assert self.a is not None and self.b is not None
        return f"no {self.a.describe()} beside {self.b.describe()} run alike (same learner, budget and kwargs)"

    def describe(self) -> str:
        """One sentence: what is compared, on what, which way (the report's METHOD lists it)."""
        if self.kind == "trend":
            assert self.family is not None
            return (f"{self.metrics[0]} {self.direction} as {self.family.vary} grows, {self.family.describe()}: "
                    f"Kendall's τ-b over runs")
        if self.kind == "too-large":
            assert self.family is not None
            return (f"the best smaller {self.family.symbol} (among the feasible ones where some are) beats the largest "
                    f"on {self.metrics[0]}, "
                    f"{self.family.describe()}: probability of improvement")
        assert self.a is not None and self.b is not None
        return (f"{self.a.describe()} beats {self.b.describe()} on {', '.join(self.metrics)}: probability of "
                f"improvement")


def is_number(value: object) -> bool:
    """An int or float (not a bool) that is finite."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
