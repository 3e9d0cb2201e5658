"""State-wise Lagrange multipliers (Ma, Guan, Li, Zhang, Li and Chen 2021, "Feasible Actor-Critic: Constrained
Reinforcement Learning for Ensuring Statewise Safety", arXiv:2105.10682): one multiplier lambda(s) per state, so the
per-step constraint is weighed where it binds instead of by one multiplier over the whole state distribution."""

from __future__ import annotations

from collections.abc import Mapping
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
    steps). The record's `lam` (a float) cannot hold the table: `lam` is its most negative entry (per constraint,
    0 for an empty table), so the record's dual d(lam) is the dual of that one multiplier, a bound on p* but not
    the state-wise dual. With m constraints each entry holds m multipliers."""

    lr: float = 0.1
    cell: float = 1.0
    table: tuple[tuple[Cell, float | tuple[float, ...]], ...] = ()
    constraints: int = 1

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


def _value(v: Any) -> float | tuple[float, ...]:
    """An entry as the table keeps it: a float, or a tuple of floats for several constraints."""
    return float(v) if np.ndim(v) == 0 else tuple(float(x) for x in np.ravel(v))


@register("statewise-lagrangian")
def statewise_lagrangian(lr: float = 0.1, cell: float = 1.0) -> MultiplierMethod:
    """State-wise multipliers (Ma et al. 2021): r + lambda(s)*Relu(g), each lambda(s) by dual ascent on that state's cost."""
    return MultiplierMethod(StatewiseMultipliers(lr=lr, cell=cell))
