"""State-wise Lagrange multipliers (Ma, Guan, Li, Zhang, Li and Chen 2021, "Feasible Actor-Critic: Constrained
Reinforcement Learning for Ensuring Statewise Safety", arXiv:2105.10682): one multiplier lambda(s) per state, so the
per-step constraint is weighed where it binds instead of by one multiplier over the whole state distribution."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import numpy as np

from icrl_bench.baselines.multipliers import Lam
from icrl_bench.baselines.outer_loop import MultiplierMethod
from icrl_bench.baselines.solver import Evaluation
from icrl_bench.suite.errors import check_range
from icrl_bench.suite.registry import register

Cell = tuple[int, ...]
"""A table cell: floor(observation / cell width), one integer per observation dimension."""

TABLE_CAPACITY = 2**14
"""The most cells the table may hold for the JAX learners (rejax:*): their surrogate weights are the table padded to
this many rows, so that its shape never changes as cells are added (no compile per outer iteration). A power of two
(the lookup's binary search halves it). A table that outgrows it is refused by name; the SB3, sbx and exact solvers
look cells up on the host, without a bound. Not a parameter, so no run id depends on it."""
assert TABLE_CAPACITY & (TABLE_CAPACITY - 1) == 0, "TABLE_CAPACITY must be a power of two (the lookup halves it)"
KEY_BOUND = 2**29
"""The JAX learners' table keys are int32: a cell index must lie strictly within +-KEY_BOUND (observations further
out are clipped to +-2^30 before the lookup, where no key lies, so they find no multiplier)."""
_PAD = np.iinfo(np.int32).max
"""The key of a padding row: after every real key, so the padded table stays sorted."""


@dataclass(frozen=True)
class StatewiseMultipliers:
    r"""lambda(s) <= 0 per state: surrogate r + lambda(s) * Relu(g(s, a)), and after each outer iteration, for every
    state the policy violated in, lambda(s) <- min(0, lambda(s) - lr * E[sum_t gamma^t Relu(g_t) 1{z_t = s}]): dual
    ascent on each state's share of the discounted violation (the gradient of sum_s lambda(s) times that share, the
    Lagrangian of one constraint per state; Ma et al. learn lambda(s) as a network by the same ascent, Algorithm 1's
    per-iteration step is kept here). A state never violated in keeps lambda(s) = 0.

    The table is over cells of width `cell` in each observation dimension (floor(obs / cell), made where a violation
    is first seen): on a Discrete space with cell = 1 each state is its own entry; on a continuous one it is a
    uniform grid table (one tiling of tile coding), not a network. The shares come from the evaluation
    (`Evaluation.state_costs`: the exact solver's d(s) Relu(g(s, pi(s))), or the SB3 evaluation episodes' violating
    steps, or the JAX learners' jitted evaluation's, the same definition). The record's `lam` (a float) cannot hold
    the table: `lam` is its most negative entry (per constraint, 0 for an empty table), so the record's dual d(lam)
    is the dual of that one multiplier, a bound on p* but not the state-wise dual. With m constraints each entry
    holds m multipliers.

    For the JAX learners it is an `ArrayShapingRule` (baselines/jax_solver.py): `surrogate_weights` is the table
    padded to `TABLE_CAPACITY` rows (keys, values, count) and `statewise_surrogate` looks each step's observation up
    in it, traced, so a growing table compiles nothing; `obs_dim` (set by `for_observations`, not a parameter and not
    in the checkpoint's state) is the observation's width that the keys are padded for. On that side the cell
    floor(obs / cell) is computed in float32, so an observation within rounding of a cell's edge (never, with a
    power-of-two `cell` such as 1) may fall in the neighbouring cell of the host's float64 `cell_of`."""

    lr: float = 0.1
    cell: float = 1.0
    table: tuple[tuple[Cell, float | tuple[float, ...]], ...] = ()
    constraints: int = 1
    obs_dim: int | None = None

    def __post_init__(self) -> None:
        check_range("lr", self.lr, self.lr > 0, "> 0 (the dual ascent step)")
        check_range("cell", self.cell, self.cell > 0, "> 0 (the width of a table cell in each observation dimension)")
        object.__setattr__(self, "table", tuple((tuple(int(i) for i in key), _value(v)) for key, v in self.table))

    @cached_property
    def _lookup(self) -> dict[Cell, np.ndarray]:
        return {key: np.asarray(value, dtype=float) for key, value in self.table}

    @property
    def lam(self) -> Lam:
        """The most negative lambda(s), per constraint (what the record keeps)."""
        low = np.min([self._zero, *self._lookup.values()], axis=0)
        return tuple(map(float, low)) if self.constraints > 1 else float(low)

    @property
    def rho(self) -> float:
        return 0.0

    @property
    def _zero(self) -> np.ndarray:
        return np.zeros(self.constraints) if self.constraints > 1 else np.zeros(())

    def cell_of(self, obs: np.ndarray) -> Cell:
        """The table cell of one observation."""
        return tuple(int(i) for i in np.floor(np.asarray(obs, dtype=float).ravel() / self.cell))

    def multipliers_at(self, obs: np.ndarray) -> np.ndarray:
        """lambda(s) of observations `obs` (shape B + (d,)): shape B, or B + (m,) for m constraints."""
        obs = np.asarray(obs, dtype=float)
        cells = np.floor(obs.reshape(-1, obs.shape[-1]) / self.cell).astype(np.int64)
        unique, inverse = np.unique(cells, axis=0, return_inverse=True)
        values = np.array([self._lookup.get(tuple(int(i) for i in c), self._zero) for c in unique])
        return values[inverse.ravel()].reshape(obs.shape[:-1] + values.shape[1:])

    def for_constraints(self, m: int) -> StatewiseMultipliers:
        return replace(self, constraints=m)

    def for_observations(self, d: int | None) -> StatewiseMultipliers:
        """The rule with its JAX surrogate weights shaped for flattened observations of `d` entries (the keys' width)."""
        return replace(self, obs_dim=None if d is None else int(d))

    @property
    def surrogate_fn(self) -> Callable[..., Any]:
        """The surrogate as a pure array function (`statewise_surrogate`), for learners that trace its weights."""
        return statewise_surrogate

    @property
    def surrogate_weights(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        """The weights `statewise_surrogate` takes: (cell, keys int (C, d) sorted, values (C, m), count), the table
        padded to C = `TABLE_CAPACITY` rows (keys after every real one, values 0) so their shapes never change; d is
        `obs_dim` (or the keys' width where it is unset and the table is not empty). A table of more than C cells, a
        cell index beyond +-KEY_BOUND or a key of another width than d is refused, naming what to change."""
        d = self.obs_dim if self.obs_dim is not None else len(self.table[0][0]) if self.table else None
        if d is None:
            raise ValueError("the state-wise table's weights for the JAX learners need the observation's width: call "
                             "for_observations(d) first (the rejax solver does)")
        n, m = len(self.table), self.constraints
        if n > TABLE_CAPACITY:
            raise ValueError(f"statewise-lagrangian: the table has {n} cells of width cell = {self.cell}, more than the "
                             f"JAX learners' capacity of {TABLE_CAPACITY} cells (TABLE_CAPACITY in "
                             f"baselines/statewise.py): set a wider `cell` (fewer cells), or use an SB3 or sbx: learner, "
                             f"whose table has no bound")
        keys, values = np.full((TABLE_CAPACITY, d), _PAD, np.int32), np.zeros((TABLE_CAPACITY, m), np.float32)
        if n:
            ordered = sorted(self.table)
            cells = np.array([key for key, _ in ordered], dtype=np.int64).reshape(n, -1)
            if cells.shape[1] != d:
                raise ValueError(f"statewise-lagrangian: the table's cells have {cells.shape[1]} entries, the "
                                 f"observations {d}: the table was made on another env")
            if np.abs(cells).max() >= KEY_BOUND:
                raise ValueError(f"statewise-lagrangian: a cell index of {int(np.abs(cells).max())} (cell = {self.cell}) "
                                 f"is beyond the JAX learners' int32 keys (+-{KEY_BOUND}): set a wider `cell`, or use "
                                 f"an SB3 or sbx: learner")
            keys[:n] = cells
            values[:n] = np.array([np.reshape(v, m) for _, v in ordered], dtype=np.float32)
        return (float(self.cell), keys, values, np.int32(n))

    def shaping(self, reward: np.ndarray, cost: np.ndarray, obs: np.ndarray) -> np.ndarray:
        weighted = self.multipliers_at(obs) * np.asarray(cost)
        return reward + (np.sum(weighted, axis=-1) if self.constraints > 1 else weighted)

    def updated(self, evaluation: Evaluation) -> StatewiseMultipliers:
        shares: dict[Cell, np.ndarray] = {}
        for obs, cost in evaluation.state_costs:
            key = self.cell_of(obs)
            shares[key] = shares.get(key, self._zero) + np.asarray(cost, dtype=float)
        table = dict(self._lookup)
        for key, share in shares.items():
            table[key] = np.minimum(0.0, table.get(key, self._zero) - self.lr * share)
        return replace(self, table=tuple(sorted((key, _value(v)) for key, v in table.items())))

    def state(self) -> dict[str, Any]:
        return {"table": [[list(key), list(v) if isinstance(v, tuple) else v] for key, v in self.table]}

    def with_state(self, state: Mapping[str, Any]) -> StatewiseMultipliers:
        return replace(self, table=tuple((tuple(key), _value(v)) for key, v in state["table"]))


def statewise_surrogate(xp: Any, reward: Any, cost: Any, weights: tuple[Any, ...], obs: Any) -> Any:
    """`StatewiseMultipliers.shaping` as a pure array function of its padded table (`surrogate_weights`):
    r + lambda(s) . Relu(g), lambda(s) the values of the row whose key equals floor(obs / cell) among the first
    `count` rows (0 where there is none, and for a non-finite observation), found by a binary search over the sorted
    keys (log2 C steps of d comparisons, not C). `cost` of shape B or B + (m,), `obs` B + the observation's shape."""
    cell, keys, values, count = weights
    obs = xp.reshape(xp.asarray(obs), xp.shape(reward) + (-1,)).astype(xp.float32)
    q = xp.floor(obs / xp.asarray(cell, xp.float32))
    finite = xp.all(xp.isfinite(q), axis=-1)
    bound = float(2 * KEY_BOUND)  # exact in float32, and no key lies there
    q = xp.where(finite[..., None], xp.clip(q, -bound, bound), bound).astype(xp.int32)
    pos, step = xp.zeros(q.shape[:-1], xp.int32), keys.shape[0] // 2
    while step:  # the number of keys below q: the row where q would be, if it is in the table
        pos = xp.where(_lexicographic_less(xp, keys[pos + step - 1], q), pos + step, pos)
        step //= 2
    found = xp.all(keys[pos] == q, axis=-1) & (pos < count) & finite
    lam = xp.where(found[..., None], values[pos], 0.0)
    extra = xp.ndim(cost) - xp.ndim(reward)  # 1 where cost has a constraint axis
    return reward + (xp.sum(lam * cost, axis=-1) if extra else lam[..., 0] * cost)


def _lexicographic_less(xp: Any, a: Any, b: Any) -> Any:
    """a < b in lexicographic order along the last axis (the order of `sorted` on the table's key tuples)."""
    differ = a != b
    first = xp.argmax(differ, axis=-1)[..., None]
    return xp.any(differ, axis=-1) & (xp.take_along_axis(a, first, axis=-1) < xp.take_along_axis(b, first, axis=-1))[..., 0]


def _value(v: Any) -> float | tuple[float, ...]:
    """An entry as the table keeps it: a float, or a tuple of floats for several constraints."""
    return float(v) if np.ndim(v) == 0 else tuple(float(x) for x in np.ravel(v))


@register("statewise-lagrangian")
def statewise_lagrangian(lr: float = 0.1, cell: float = 1.0) -> MultiplierMethod:
    """State-wise multipliers (Ma et al. 2021): r + lambda(s)*Relu(g), each lambda(s) by dual ascent on that state's cost."""
    return MultiplierMethod(StatewiseMultipliers(lr=lr, cell=cell))
