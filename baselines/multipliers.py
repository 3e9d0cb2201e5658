"""The multiplier rules of Algorithm 1: the surrogate reward, the interface every rule meets (and the optional one for
updates inside the inner learner), and the dual / penalty rule of AL-RL and its special cases.

With m > 1 constraints the multiplier is a vector, one lam_i per constraint (a tuple; a float for m = 1, so every
single-constraint result is computed exactly as before), and the quadratic penalty rho is shared by all of them."""

from __future__ import annotations

import json
import math
import reprlib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, replace
from typing import Any, Protocol

import numpy as np

from icrl_bench.baselines.solver import Evaluation
from icrl_bench.suite.errors import ParameterError, SpecError, check_range

Lam = float | tuple[float, ...]
"""A multiplier: a float for one constraint, one float per constraint (a tuple) for several."""


def surrogate(reward: np.ndarray | float, cost: np.ndarray | float, lam: Lam, rho: float) -> np.ndarray | float:
    """Eq. 8: r + lam * Relu(g) - (rho / 2) * Relu(g)^2, with `cost` = Relu(g); floats or broadcasting arrays.
    With a vector `lam` (m constraints) the last axis of `cost` holds the constraints and both terms sum over it."""
    if isinstance(lam, tuple):
        c = np.asarray(cost, dtype=float)
        return reward + c @ np.asarray(lam) - 0.5 * rho * np.sum(c * c, axis=-1)
    return reward + lam * cost - 0.5 * rho * cost * cost


def as_lam(value: float | Sequence[float] | np.ndarray) -> Lam:
    """A multiplier in its canonical form: a float, or a tuple of floats for several constraints."""
    if np.ndim(value) == 0:
        return float(value)  # type: ignore[arg-type]
    return tuple(float(v) for v in np.asarray(value, dtype=float).ravel())


def broadcast_lam(lam: Lam, constraints: int, name: str = "lam") -> Lam:
    """`lam` for an env with `constraints` constraints: a float stands for the same value on each; a vector must have
    one entry per constraint."""
    if isinstance(lam, tuple):
        if constraints == 1 and len(lam) == 1:
            return lam[0]
        if len(lam) != constraints:
            raise ParameterError(f"`{name}` has {len(lam)} entries, one per constraint, but the env has {constraints} "
                                 f"constraint{'s' if constraints > 1 else ''}: give {constraints} entries, or one number")
        return lam
    return lam if constraints == 1 else (lam,) * constraints


def dual_step(lam: Lam, lr: float, violation: float | Sequence[float]) -> Lam:
    """lam_i <- min(0, lam_i - lr * violation_i), for each constraint (Algorithm 1's dual ascent)."""
    if isinstance(lam, tuple):
        return tuple(min(0.0, l_i - lr * v) for l_i, v in zip(lam, violation, strict=True))  # type: ignore[arg-type]
    return min(0.0, lam - lr * float(violation))  # type: ignore[arg-type]


def total(lam: Lam) -> float:
    """The multiplier summed over the constraints (itself for one constraint): the record's scalar `lam`."""
    return float(sum(lam)) if isinstance(lam, tuple) else lam


class MultiplierRule(Protocol):
    """How a multiplier method weighs the violation, in the spirit of SB3's callbacks: the surrogate's weights for the
    next policy, a new rule from the full evaluation of the last one, and whatever it keeps between iterations as
    plain JSON data, so that a resumed run continues exactly (any rule, with any state of its own)."""

    @property
    def lam(self) -> Lam:
        """The multiplier (<= 0) of Relu(g) in the surrogate r + lam*Relu(g) - rho/2*Relu(g)^2 (one per constraint
        where the env has several, see `ConstraintAware`)."""
        ...

    @property
    def rho(self) -> float:
        """The quadratic penalty (>= 0)."""
        ...

    def updated(self, evaluation: Evaluation) -> MultiplierRule:
        """The rule for the next outer iteration, given pi_k's return, violation and discounted violation."""
        ...

    def state(self) -> dict[str, Any]:
        """What a checkpoint keeps (plain JSON data)."""
        ...

    def with_state(self, state: Mapping[str, Any]) -> MultiplierRule:
        """This rule at a checkpoint's `state` (the inverse of `state`)."""
        ...


class ConstraintAware(MultiplierRule, Protocol):
    """A rule that can weigh several constraints apart (one multiplier each). The outer loop asks it for the env's
    number of constraints m before the first iteration; a rule without this member runs only on envs with one."""

    def for_constraints(self, m: int) -> MultiplierRule:
        """This rule with one multiplier per constraint (itself for m = 1)."""
        ...


def for_constraints(rule: MultiplierRule, m: int) -> MultiplierRule:
    """`rule` set up for an env with m constraints; a rule that knows only one constraint is refused where m > 1."""
    method = getattr(rule, "for_constraints", None)
    if method is not None:
        return method(m)
    if m > 1:
        raise ParameterError(f"the multiplier rule {type(rule).__name__} has one multiplier, but the env has {m} "
                             f"constraints: give it a `for_constraints(m)` (see ConstraintAware)")
    return rule


@dataclass(frozen=True)
class TrainingCosts:
    """The inner learner's training episodes that ended since the rule's last in-learner update: their mean
    sum_t gamma^t Relu(g), mean sum_t Relu(g) (summed over the constraints), how many there were (at least one), and
    with several constraints the mean discounted violation of each."""

    discounted_violation: float
    violation: float
    episodes: int
    discounted_violations: tuple[float, ...] = ()

    @property
    def discounted_each(self) -> float | tuple[float, ...]:
        """The discounted violation per constraint (the float itself for one constraint)."""
        return self.discounted_violations or self.discounted_violation


class InLearnerRule(MultiplierRule, Protocol):
    """A rule that also moves inside the inner learner (PPO-Lagrangian's per-rollout dual step): every `update_every`
    training steps of an outer iteration (0: never), from the training episodes that ended in that window. The new
    weights shape the training steps after the update; a window in which no episode ended leaves the rule as it is
    (its episodes count in the next window of the same iteration). A rule without these members moves only between
    outer iterations, through `updated`."""

    @property
    def update_every(self) -> int:
        """Training steps between in-learner updates; it divides the iteration's steps, so none spans two."""
        ...

    def updated_in_learner(self, costs: TrainingCosts) -> MultiplierRule:
        """The rule after an in-learner update from the window's training episodes."""
        ...


class ShapingRule(MultiplierRule, Protocol):
    """A rule whose surrogate is not eq. 8 (a barrier, a multiplier per state): every solver trains on its `shaping`
    in place of r + lam*Relu(g) - rho/2*Relu(g)^2. Its lam and rho are still what the records keep (see the rule)."""

    def shaping(self, reward: np.ndarray, cost: np.ndarray, obs: np.ndarray) -> np.ndarray:
        """The surrogate reward of steps with task reward `reward` (shape B), violation `cost` = Relu(g) (B, or
        B + (m,) for m constraints) taken from observations `obs` (B + (d,), the observation flattened)."""
        ...


def shaped(rule: MultiplierRule, reward: np.ndarray | float, cost: np.ndarray | float,
           obs: np.ndarray) -> np.ndarray | float:
    """The surrogate reward `rule` trains on (shapes as in `ShapingRule.shaping`): its own `shaping` where it has one,
    else eq. 8 with its lam and rho (then `obs` is not read)."""
    shaping = getattr(rule, "shaping", None)
    return surrogate(reward, cost, rule.lam, rule.rho) if shaping is None else shaping(reward, cost, obs)


def diagnostics(rule: MultiplierRule) -> dict[str, float]:
    """What the records keep of `rule` for the iteration it starts: its own `diagnostics()` where it has one (a
    barrier's t), else the surrogate's weights `lam` (summed over constraints), `rho` and, with several constraints,
    each `lam_g<i>`."""
    own = getattr(rule, "diagnostics", None)
    if own is not None:
        return {name: float(value) for name, value in own().items()}
    lam = rule.lam
    each = {f"lam_g{i}": float(v) for i, v in enumerate(lam, start=1)} if isinstance(lam, tuple) else {}
    return {"lam": total(lam), "rho": float(rule.rho), **each}


def update_every(rule: MultiplierRule) -> int:
    """The rule's in-learner update period in training steps (0 for a rule that moves only between iterations)."""
    return int(getattr(rule, "update_every", 0) or 0)


@dataclass(frozen=True)
class Multipliers:
    r"""lam <= 0 (the Lagrange multiplier), rho >= 0 (the quadratic penalty) and how they move.

    Surrogate (eq. 8): r~ = r + lam * Relu(g) - (rho / 2) * Relu(g)^2.
    Update after each outer iteration: lam <- min(0, lam - lr * E[sum_t gamma^t Relu(g)]), rho <- c_rho * rho.
    With `dual_every` > 0 the lam step is taken inside the learner instead, every `dual_every` training steps, from
    the training episodes' mean sum_t gamma^t Relu(g) (PPO-Lagrangian's per-rollout update); rho still moves per
    outer iteration. With m constraints lam is a vector and each lam_i steps on its own constraint's violation;
    rho is one penalty for all.
    """

    lam: Lam = 0.0
    rho: float = 0.0
    c_rho: float = 1.0
    lr: float = 0.01
    dual_update: bool = True
    dual_every: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "lam", as_lam(self.lam))  # a checkpoint's JSON list comes back as a tuple
        check_range("lam", self.lam, bool(np.all(np.asarray(self.lam) <= 0)), "<= 0 (the multiplier of a <= 0 constraint)")
        check_range("rho", self.rho, self.rho >= 0, ">= 0 (the quadratic penalty)")
        check_range("c_rho", self.c_rho, self.c_rho >= 1, ">= 1 (the penalty grows as rho <- c_rho * rho)")
        check_range("lr", self.lr, self.lr > 0, "> 0 (the dual ascent step)")
        check_range("dual_every", self.dual_every, self.dual_every >= 0,
                    ">= 0 (training steps between in-learner dual updates; 0: once per outer iteration)")

    @property
    def update_every(self) -> int:
        return self.dual_every if self.dual_update else 0

    def surrogate(self, reward: np.ndarray | float, cost: np.ndarray | float) -> np.ndarray | float:
        """The surrogate reward for task reward `reward` and violation `cost` = Relu(g) (arrays broadcast)."""
        return surrogate(reward, cost, self.lam, self.rho)

    def for_constraints(self, m: int) -> Multipliers:
        return replace(self, lam=broadcast_lam(self.lam, m))

    def updated(self, evaluation: Evaluation) -> Multipliers:
        """The multipliers for the next outer iteration, from E[sum_t gamma^t Relu(g)] of the new policy."""
        outer = self.dual_update and not self.dual_every
        lam = dual_step(self.lam, self.lr, evaluation.discounted_each) if outer else self.lam
        return replace(self, lam=lam, rho=self.c_rho * self.rho)

    def updated_in_learner(self, costs: TrainingCosts) -> Multipliers:
        """One dual step inside the learner, from the training episodes' mean discounted violation."""
        return replace(self, lam=dual_step(self.lam, self.lr, costs.discounted_each))

    def state(self) -> dict[str, Any]:
        return asdict(self)

    def with_state(self, state: Mapping[str, Any]) -> Multipliers:
        return replace(self, **state)


_SHORT = reprlib.Repr()
"""Plugin objects in messages: their repr, cut at 160 characters."""
_SHORT.maxother = 160

_RULE_MEMBERS = ("lam", "rho", "updated", "state", "with_state")


def _rule_name(rule: object) -> str:
    return f"{type(rule).__module__}.{type(rule).__qualname__}"


def _called(rule: MultiplierRule, method: str, *args: Any) -> Any:
    """`rule.method(*args)`, whatever it raises said as the pre-flight's mistake naming the method."""
    try:
        return getattr(rule, method)(*args)
    except Exception as exc:
        raise SpecError(f"`{method}` raised {type(exc).__name__}: {exc}") from exc


def _check_returned(rule: Any, method: str, m: int) -> None:
    """What `method` gave is a rule (its members there), with lam <= 0 (each of m entries) and rho >= 0, finite."""
    if missing := [name for name in _RULE_MEMBERS if not hasattr(rule, name)]:
        raise SpecError(f"`{method}` returned {_SHORT.repr(rule)} (a {type(rule).__qualname__}), not a multiplier rule "
                        f"(it has no {', '.join(missing)}): it must return the rule for the next iteration, e.g. "
                        f"dataclasses.replace(self, lam=...)")
    lam, rho = np.asarray(rule.lam, dtype=float), rule.rho
    if m > 1 and lam.size != m:
        raise SpecError(f"{method}: lam = {rule.lam!r} has {lam.size} entries, but the env has {m} constraints: one "
                        f"multiplier per constraint (see ConstraintAware)")
    if not (np.all(np.isfinite(lam)) and np.all(lam <= 0)):
        raise SpecError(f"{method}: lam = {rule.lam!r} must be <= 0 and finite, each entry (the multiplier of a <= 0 "
                        f"constraint; the surrogate is r + lam * Relu(g), so lam > 0 would reward the violation)")
    if isinstance(rho, bool) or not isinstance(rho, int | float) or not (math.isfinite(rho) and rho >= 0):
        raise SpecError(f"{method}: rho = {rho!r} must be a finite number >= 0 (the quadratic penalty)")


def _same(a: Any, b: Any) -> bool:
    """Whether two multipliers (or penalties) are equal as a checkpoint writes them (a list for a tuple)."""
    return json.dumps(as_lam(a)) == json.dumps(as_lam(b))


def _check_state(rule: MultiplierRule, method: str, m: int, evaluation: Evaluation, start: MultiplierRule) -> None:
    """`rule.state()` is JSON data, and the `start` rule's `with_state` of it read back (as a resumed run restores a
    checkpoint) gives a rule with the same lam, rho and state that moves as `rule` does on the next update."""
    state = _called(rule, "state")
    try:
        text = json.dumps(state, sort_keys=True)
    except (TypeError, ValueError) as exc:
        raise SpecError(f"`state()` (after {method}) returned {_SHORT.repr(state)}, which is not JSON data ({exc}): a "
                        f"checkpoint keeps it as JSON; give plain numbers, strings, lists and dicts") from exc
    back = _called(start, "with_state", json.loads(text))
    _check_returned(back, "with_state(state())", m)
    for name, was, now in (("lam", rule.lam, back.lam), ("rho", rule.rho, back.rho)):
        if not _same(was, now):
            raise SpecError(f"`with_state(state())` (after {method}) gives {name} = {now!r}, not {was!r}: with_state must "
                            f"restore what state() keeps, or a resumed run would not continue where it stopped")
    if (again := json.dumps(_called(back, "state"), sort_keys=True)) != text:
        raise SpecError(f"`with_state(state())` (after {method}) gives a rule whose state() is {again}, not {text}: "
                        f"with_state must restore what state() keeps")
    ahead, restored = _called(rule, "updated", evaluation), _called(back, "updated", evaluation)
    _check_returned(ahead, "updated(evaluation)", m)
    _check_returned(restored, "updated(evaluation)", m)
    for name in ("lam", "rho"):
        if not _same(getattr(ahead, name), getattr(restored, name)):
            raise SpecError(f"`with_state(state())` (after {method}) gives a rule that updates to {name} = "
                            f"{getattr(restored, name)!r}, where the rule it was saved from updates to {name} = "
                            f"{getattr(ahead, name)!r}: state() must keep everything updated() reads, or a resumed run "
                            f"would not repeat the uninterrupted one")


def check_rule(rule: MultiplierRule, m: int) -> None:
    """Before any training, call the rule as the outer loop will on a dummy evaluation (each constraint violated once):
    each method's result a rule with lam <= 0 (each of the env's m constraints) and rho >= 0, and its `state()` JSON
    that `with_state` restores. A plugin's mistake is said here, naming the rule and method, not after iteration 0."""
    ones = np.ones(m) if m > 1 else 1.0
    evaluation = Evaluation.of(0.0, ones, ones)
    try:
        _check_returned(rule, "the rule", m)
        after = _called(rule, "updated", evaluation)
        _check_returned(after, "updated(evaluation)", m)
        _check_state(rule, "the start", m, evaluation, rule)
        _check_state(after, "updated(evaluation)", m, evaluation, rule)
        if update_every(rule):
            costs = TrainingCosts(1.0 * m, 1.0 * m, 1, tuple(np.ones(m)) if m > 1 else ())
            inside = _called(rule, "updated_in_learner", costs)
            _check_returned(inside, "updated_in_learner(costs)", m)
            _check_state(inside, "updated_in_learner(costs)", m, evaluation, rule)
    except SpecError as exc:
        raise SpecError(f"the multiplier rule {_rule_name(rule)}: {exc}") from exc
