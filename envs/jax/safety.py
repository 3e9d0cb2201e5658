"""The safety layer's exact filters (baselines/safety.py, baselines/projection.py) in JAX, for a port with a
one-dimensional action: what the SB3 solver's `ProjectionWrapper` does to an action, as a pure function of the port's
state, so that the rejax learners train and are evaluated through the same layer.

A port that declares a filter in `safety_filters` offers the numpy env's exact models as functions of its state and params:
`next_constraint_model` (c, W) for the one-step filter; `state_vector`, `next_state_model` (f, B), `invariant_set`
(barriers (G, g, mask): a state-dependent number of rows as a fixed `invariant_rows(params)` with a mask) for the
invariant and CBF filters. With one action dimension every exact projection is a clip to an interval
(`clip_to_rows`), and Dalal's closed form a sum of one-row corrections (`project`), as in numpy.

Float32: the barrier rows are summed as if in twice the precision (`affine`), and a changed action is moved by ulps
until the next state the port itself computes satisfies them (`ExactFilter.round_inside`, numpy's `round_inside`), so
that from a start inside the set no step violates in the port's own arithmetic.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from icrl_bench.envs.jax.base import ConstrainedEnvironment


class Rows(NamedTuple):
    """Rows c_i + w_i a <= 0 of a one-dimensional action a; only the rows where `mask` holds exist (a fixed count)."""

    c: jax.Array
    w: jax.Array
    mask: jax.Array


Barrier = tuple[jax.Array, jax.Array, jax.Array]
"""(G, g, mask) of one barrier h(x) = min_n (g_n - G_n x) over the rows n where `mask` holds."""


def _two_sum(a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """a + b and its rounding error, exactly (Knuth's TwoSum)."""
    s = a + b
    bb = s - a
    return s, (a - (s - bb)) + (b - bb)


def _two_product(a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """a * b and its rounding error, exactly (Dekker's product, float32 split at 2^12 + 1)."""
    p = a * b
    ah, bh = (4097.0 * v - (4097.0 * v - v) for v in (a, b))
    al, bl = a - ah, b - bh
    return p, al * bl - (((p - ah * bh) - al * bh) - ah * bl)


def affine(g_mat: jax.Array, x: jax.Array, g: jax.Array) -> jax.Array:
    """G x - g per row, as accurately as if summed in twice the precision (Ogita, Rump and Oishi's Dot2): in float32
    a row such as -d' + dt v' - dt v_L loses the small terms to the large one (6e-8 at d' = 1), where the port's own
    step forms the difference v_L - v' first and keeps them."""
    total, err = _two_product(g_mat[:, 0], x[0])
    for i in range(1, x.shape[0]):
        p, q = _two_product(g_mat[:, i], x[i])
        total, r = _two_sum(total, p)
        err = err + (q + r)
    total, r = _two_sum(total, -g)
    return total + (err + r)


def barrier_level(x: jax.Array, barrier: Barrier) -> jax.Array:
    """h(x) of one barrier (projection.barrier_level)."""
    g_mat, g, mask = barrier
    return jnp.min(jnp.where(mask, -affine(g_mat, x, g), jnp.inf))


def barrier_rows(x: jax.Array, f: jax.Array, b: jax.Array, barriers: list[Barrier], decay: float, low: jax.Array,
                 high: jax.Array) -> Rows:
    """projection.barrier_rows for one action dimension: h_j(f + B a) >= (1 - decay) h_j(x) for every barrier j, and
    the action box's two rows."""
    cs, ws, masks = [], [], []
    for g_mat, g, mask in barriers:
        cs.append(affine(g_mat, f, g) + (1.0 - decay) * barrier_level(x, (g_mat, g, mask)))
        ws.append(g_mat @ b[:, 0])
        masks.append(mask)
    one = jnp.ones(1, x.dtype)
    cs += [-jnp.reshape(high, (1,)).astype(x.dtype), jnp.reshape(low, (1,)).astype(x.dtype)]
    ws += [one, -one]
    masks.append(jnp.ones(2, bool))
    return Rows(jnp.concatenate(cs), jnp.concatenate(ws), jnp.concatenate(masks))


def project(a: jax.Array, rows: Rows, margin: float) -> jax.Array:
    """Dalal's closed form (projection.project): a - sum_i mu_i w_i, mu_i = max(0, (w_i a + c_i + margin) / w_i^2)."""
    norms = rows.w * rows.w
    active = rows.mask & (norms > 1e-12)
    mu = jnp.where(active, jnp.maximum(0.0, (rows.w * a + rows.c + margin) / jnp.where(active, norms, 1.0)), 0.0)
    return a - jnp.sum(mu * rows.w)


def project_exact(a: jax.Array, rows: Rows, margin: float) -> jax.Array:
    """The Euclidean projection (projection.project_exact) for one action dimension: `a` where it satisfies the rows,
    else `clip_to_rows`."""
    rhs = -(rows.c + margin)
    inside = jnp.all(jnp.where(rows.mask, rows.w * a <= rhs + 1e-12, True))
    return jnp.where(inside, a, clip_to_rows(a, rows.w, rhs, rows.mask))


def clip_to_rows(a: jax.Array, w: jax.Array, rhs: jax.Array, mask: jax.Array) -> jax.Array:
    """projection._clip_to_rows: `a` clipped to the interval {a : w_i a <= rhs_i}; where it is empty, the crossing of a
    rising and a falling row with the least worst excess max_k (w_k a - rhs_k), the first in numpy's (rising row,
    falling row) order among equals.

    Without numpy's N^3 table of excesses: the worst rising row meets the worst falling one at
    a* = min_i max_j crossing_ij, the unique minimiser unless a row with w = 0 (excess Z) dominates there; then every
    crossing in Z's sublevel interval [a_L, a_R] of the moving rows ties at Z, and numpy takes the first of them."""
    up, down = mask & (w > 1e-12), mask & (w < -1e-12)
    moving = jnp.where(up | down, w, 1.0)
    hi = jnp.min(jnp.where(up, rhs / moving, jnp.inf))
    lo = jnp.max(jnp.where(down, rhs / moving, -jnp.inf))
    pair = up[:, None] & down[None, :]
    crossing = (rhs[:, None] - rhs[None, :]) / jnp.where(pair, w[:, None] - w[None, :], 1.0)
    least = jnp.min(jnp.where(up, jnp.max(jnp.where(pair, crossing, -jnp.inf), axis=1), jnp.inf))
    flat = mask & ~up & ~down
    z = jnp.max(jnp.where(flat, -rhs, -jnp.inf))
    a_right = jnp.min(jnp.where(up, (z + rhs) / moving, jnp.inf))
    a_left = jnp.max(jnp.where(down, (z + rhs) / moving, -jnp.inf))
    tied = (pair & (crossing >= a_left) & (crossing <= a_right)).ravel()
    fallback = jnp.where(tied.any(), crossing.ravel()[jnp.argmax(tied)], least)
    return jnp.where(lo <= hi, jnp.clip(a, lo, hi), fallback)


PROJECTIONS = {"closed-form": project, "exact": project_exact}


@dataclass(frozen=True)
class ExactFilter:
    """The exact-model safety layer of one port (`filter` one-step / invariant / cbf, `projection` as resolved by
    `SafetySettings.projection_name`), a static part of the programs that train and evaluate through it.

    `rows` bounds the barrier rows of any state the port reaches (`invariant_rows`; 0 for the one-step filter)."""

    port: ConstrainedEnvironment
    filter: str
    projection: str
    margin: float
    decay: float
    rows: int

    @classmethod
    def of(cls, port: ConstrainedEnvironment, params: Any, filter: str, projection: str, margin: float,
           decay: float) -> ExactFilter:
        """The filter for `port` with concrete `params` (they fix the row bound)."""
        return cls(port, filter, projection, float(margin), float(decay),
                   0 if filter == "one-step" else int(port.invariant_rows(params)))  # type: ignore[attr-defined]

    def __call__(self, state: Any, action: jax.Array, params: Any) -> tuple[jax.Array, jax.Array]:
        """(the executed action (1,), float32; whether the filter changed the proposal): ProjectionWrapper.action."""
        space = self.port.action_space(params)
        low, high = jnp.asarray(space.low, jnp.float32), jnp.asarray(space.high, jnp.float32)
        a = jnp.reshape(action, (-1,))[0].astype(jnp.float32)
        rows = self.rows_at(state, params, low, high)
        safe = PROJECTIONS[self.projection](a, rows, self.margin)
        changed = jnp.abs(safe - a) > 1e-8
        executed = jnp.clip(safe, low, high).astype(jnp.float32)
        if self.filter != "one-step":  # the filters with a horizon promise no violation: round a changed action inside
            executed = jnp.where(changed, self.round_inside(state, safe, rows, params, low, high), executed)
        return jnp.reshape(executed, (1,)), changed

    def rows_at(self, state: Any, params: Any, low: jax.Array, high: jax.Array) -> Rows:
        """The filter's rows at `state`: the one-step constraint model's, or the barriers' at the next state."""
        port: Any = self.port
        if self.filter == "one-step":
            c, w = port.next_constraint_model(state, params)
            return Rows(c, w[:, 0], jnp.ones(c.shape, bool))
        x = port.state_vector(state, params)
        f, b = port.next_state_model(state, params)
        return barrier_rows(x, f, b, port.invariant_set(state, params, self.rows), self.decay, low, high)

    def excess(self, state: Any, a: jax.Array, params: Any, low: jax.Array, high: jax.Array) -> jax.Array:
        """Each row's excess (c + w a + margin, > 0 outside) for action `a`, the barriers evaluated at the next state
        the port itself computes (its own float32 arithmetic), the box rows at `a`."""
        port: Any = self.port
        x = port.state_vector(state, params)
        nxt = port.state_vector(port.step_env(jax.random.PRNGKey(0), state, jnp.reshape(a, (1,)), params)[1], params)
        parts = [affine(g_mat, nxt, g) + (1.0 - self.decay) * barrier_level(x, (g_mat, g, mask))
                 for g_mat, g, mask in port.invariant_set(state, params, self.rows)]
        return jnp.concatenate([*parts, jnp.reshape(a - high, (1,)), jnp.reshape(low - a, (1,))]) + self.margin

    def round_inside(self, state: Any, safe: jax.Array, rows: Rows, params: Any, low: jax.Array, high: jax.Array
                     ) -> jax.Array:
        """projection.round_inside in the port's arithmetic: the float32 action moved by ulps (8 at most) towards the
        rows it violates, so that the next state the port computes is inside (a projection onto the boundary, in
        float32 arithmetic, can land beyond it)."""

        def nudge(_: int, out: jax.Array) -> jax.Array:
            bad = rows.mask & (self.excess(state, out, params, low, high) > 0.0)
            direction = -jnp.sum(jnp.where(bad, rows.w, 0.0))
            moved = jnp.clip(jnp.where(direction != 0, jnp.nextafter(out, out + jnp.sign(direction)), out), low, high)
            return jnp.where(bad.any(), moved, out)

        return jax.lax.fori_loop(0, 8, nudge, jnp.clip(safe, low, high).astype(jnp.float32))
