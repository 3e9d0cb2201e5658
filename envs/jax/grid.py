"""JAX port of `icrl/Grid-v0` and `icrl/GridTwoConstraints-v0` (envs/grid.py, the reference).

Cells row * cols + col, start bottom-left, goal bottom-right (absorbing, terminal), the bottom row's inner cells
unsafe. Actions stay/up/down/left/right; a move off the grid stays put; with probability `slip` a uniformly random
action replaces the chosen one. Reward +10 for the move that enters the goal, else -1. h is of the cell *before* the
move (the paper's tabular g(s, a)): 1 on an unsafe cell, else 0; with two constraints [g1, g2], g2 = 1 on `second`.
The observation is the cell index (int32), as Gymnasium's Discrete observation.
"""

from __future__ import annotations

import inspect
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from gymnax.environments import environment, spaces

from icrl_bench.envs.grid import ACTIONS, GridTwoConstraintsEnv
from icrl_bench.envs.jax.base import ConstrainedEnvironment

_MOVES = np.array(((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)), dtype=np.int32)
"""(d_row, d_col) of each action of `ACTIONS`."""
SECOND: tuple[tuple[int, int], ...] = inspect.signature(GridTwoConstraintsEnv.__init__).parameters["second"].default
"""The second constraint's default cells, read from the reference's constructor."""


@struct.dataclass
class GridState(environment.EnvState):
    cell: jax.Array
    time: int


@struct.dataclass
class GridParams(environment.EnvParams):
    slip: float = 0.0
    max_steps_in_episode: int = 100


class Grid(ConstrainedEnvironment):
    """The constrained grid of `rows` x `cols`; `second` (cells (row, col)) adds the second constraint."""

    def __init__(self, rows: int = 3, cols: int = 10, second: tuple[tuple[int, int], ...] | None = None) -> None:
        super().__init__()
        if rows < 2 or cols < 3:
            raise ValueError(f"the grid needs rows >= 2 and cols >= 3, got {rows}x{cols}")
        self.rows, self.cols = rows, cols
        self.start, self.goal = (rows - 1) * cols, rows * cols - 1
        marks = np.zeros((rows * cols, 1 if second is None else 2))
        marks[(rows - 1) * cols + 1: rows * cols - 1, 0] = 1.0
        if second is not None:
            for r, c in second:
                if not (0 <= r < rows and 0 <= c < cols):
                    raise ValueError(f"second-constraint cell {(r, c)} lies off the {rows}x{cols} grid")
                marks[r * cols + c, 1] = 1.0
            if marks[[self.start, self.goal], 1].any():
                raise ValueError("the second constraint may not mark the start or the goal")
        self.n_constraints = marks.shape[1]
        self._marks = marks if second is not None else marks[:, 0]

    @property
    def default_params(self) -> GridParams:
        return GridParams()

    def successor(self, cell: jax.Array, action: jax.Array) -> jax.Array:
        """The deterministic next cell: a move off the grid stays put, the goal is absorbing."""
        row, col = cell // self.cols, cell % self.cols
        move = jnp.asarray(_MOVES)[action]
        r, c = row + move[0], col + move[1]
        inside = (r >= 0) & (r < self.rows) & (c >= 0) & (c < self.cols)
        return jnp.where((cell == self.goal) | ~inside, cell, r * self.cols + c)

    def step_env(self, key: jax.Array, state: GridState, action: jax.Array, params: GridParams
                 ) -> tuple[jax.Array, GridState, jax.Array, jax.Array, dict[str, jax.Array]]:
        key_slip, key_action = jax.random.split(key)
        slipped = jax.random.uniform(key_slip) < params.slip
        a = jnp.where(slipped, jax.random.randint(key_action, (), 0, len(ACTIONS)), jnp.asarray(action, jnp.int32))
        h = self.constraint(state, params)
        nxt_cell = self.successor(state.cell, a)
        entered = (nxt_cell == self.goal) & (state.cell != self.goal)
        reward = jnp.where(entered, 10.0, -1.0)
        nxt = GridState(cell=nxt_cell, time=state.time + 1)
        done, info = self.signal(nxt, params, nxt_cell == self.goal, h)
        return self.get_obs(nxt), nxt, reward, done, info

    def reset_env(self, key: jax.Array, params: GridParams) -> tuple[jax.Array, GridState]:
        state = GridState(cell=jnp.asarray(self.start, jnp.int32), time=0)
        return self.get_obs(state), state

    def get_obs(self, state: GridState, params: Any = None, key: Any = None) -> jax.Array:
        return state.cell

    def constraint(self, state: GridState, params: Any = None) -> jax.Array:
        """h of the step taken from `state`'s cell: g per constraint."""
        return jnp.asarray(self._marks, jnp.result_type(float))[state.cell]

    def is_terminal(self, state: GridState, params: GridParams) -> jax.Array:
        return (state.cell == self.goal) | (state.time >= params.max_steps_in_episode)

    def action_space(self, params: GridParams | None = None) -> spaces.Discrete:
        return spaces.Discrete(len(ACTIONS))

    def observation_space(self, params: GridParams | None = None) -> spaces.Discrete:
        return spaces.Discrete(self.rows * self.cols)

    @property
    def name(self) -> str:
        return "icrl/Grid-v0" if self.n_constraints == 1 else "icrl/GridTwoConstraints-v0"

    @property
    def num_actions(self) -> int:
        return len(ACTIONS)

    def state_from_gymnasium(self, env: Any, time: int = 0) -> GridState:
        """The port's state of a Gymnasium env's unwrapped `GridEnv` (its current cell) at step `time`."""
        return GridState(cell=jnp.asarray(env._state, jnp.int32), time=time)


def make(max_episode_steps: int, rows: int = 3, cols: int = 10, slip: float = 0.0, gamma: float = 0.95
         ) -> tuple[Grid, GridParams]:
    """`icrl/Grid-v0`'s port and params for the Gymnasium constructor's kwargs (`gamma` is the exact model's
    discount only: checked, it changes nothing in a step)."""
    return _make(max_episode_steps, rows, cols, slip, gamma, None)


def make_two_constraints(max_episode_steps: int, rows: int = 3, cols: int = 10, slip: float = 0.0, gamma: float = 0.95,
                         second: tuple[tuple[int, int], ...] = SECOND) -> tuple[Grid, GridParams]:
    """`icrl/GridTwoConstraints-v0`'s port and params for the Gymnasium constructor's kwargs."""
    return _make(max_episode_steps, rows, cols, slip, gamma, tuple((int(r), int(c)) for r, c in second))


def _make(max_episode_steps: int, rows: int, cols: int, slip: float, gamma: float,
          second: tuple[tuple[int, int], ...] | None) -> tuple[Grid, GridParams]:
    if not 0.0 <= slip <= 1.0:
        raise ValueError(f"slip is a probability, got {slip}")
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must lie in [0, 1), got {gamma}")
    return Grid(rows, cols, second), GridParams(slip=float(slip), max_steps_in_episode=max_episode_steps)
