"""`icrl/Grid-v0`: the paper's tabular 3x10 grid with unsafe cells between start and goal.

Rows 0 (top) to ``rows - 1`` (bottom). Start bottom-left, goal bottom-right, and every cell of the
bottom row strictly between them is unsafe. Reward +10 for the move that enters the goal, -1
otherwise; the goal is absorbing (terminal). g(s, a) = 1 when s is unsafe, else 0.

`icrl/GridTwoConstraints-v0` adds a second constraint, g2(s, a) = 1 on two middle-row cells (1, 4) and (1, 5), so
the safe detour above the bottom row must climb once more: one multiplier per constraint.
"""

from __future__ import annotations

from functools import cached_property
from typing import Any

import gymnasium as gym
import numpy as np

from icrl_bench.envs.tabular import LPSolution, TabularModel
from icrl_bench.envs.targets import Target

ACTIONS = ("stay", "up", "down", "left", "right")
_MOVES = ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1))


class GridEnv(gym.Env[np.int64, np.int64]):
    """The constrained grid. `slip` is the probability that a uniformly random action replaces the chosen one."""

    metadata = {"render_modes": ["ansi"]}

    def __init__(
        self, rows: int = 3, cols: int = 10, slip: float = 0.0, gamma: float = 0.95, render_mode: str | None = None
    ) -> None:
        if rows < 2 or cols < 3:
            raise ValueError(f"the grid needs rows >= 2 and cols >= 3, got {rows}x{cols}")
        if not 0.0 <= slip <= 1.0:
            raise ValueError(f"slip is a probability, got {slip}")
        self.rows, self.cols, self.slip, self.gamma = rows, cols, slip, gamma
        self.render_mode = render_mode
        self.start = self.index(rows - 1, 0)
        self.goal = self.index(rows - 1, cols - 1)
        self.unsafe = frozenset(self.index(rows - 1, c) for c in range(1, cols - 1))
        self.observation_space = gym.spaces.Discrete(rows * cols)
        self.action_space = gym.spaces.Discrete(len(ACTIONS))
        self._state = self.start

    def index(self, row: int, col: int) -> int:
        return row * self.cols + col

    def successor(self, state: int, action: int) -> int:
        """The deterministic next cell of `action`; a move off the table stays put, the goal is absorbing."""
        if state == self.goal:
            return state
        row, col = divmod(state, self.cols)
        dr, dc = _MOVES[action]
        r, c = row + dr, col + dc
        return self.index(r, c) if 0 <= r < self.rows and 0 <= c < self.cols else state

    @cached_property
    def model(self) -> TabularModel:
        """The exact model: slip mixes the chosen move with a uniformly random one."""
        S, A = self.rows * self.cols, len(ACTIONS)
        det = np.zeros((S, A, S))
        for s in range(S):
            for a in range(A):
                det[s, a, self.successor(s, a)] = 1.0
        P = (1.0 - self.slip) * det + self.slip * det.mean(axis=1, keepdims=True)
        enter_goal = P[:, :, self.goal].copy()
        R = 10.0 * enter_goal - 1.0 * (1.0 - enter_goal)
        R[self.goal] = 0.0
        G = self._constraint_table(S, A)
        p0 = np.zeros(S)
        p0[self.start] = 1.0
        return TabularModel(P=P, R=R, G=G, p0=p0, gamma=self.gamma)

    def _constraint_table(self, S: int, A: int) -> np.ndarray:
        """G[s, a] = 1 on the unsafe cells."""
        G = np.zeros((S, A))
        G[sorted(self.unsafe)] = 1.0
        return G

    @property
    def avoided(self) -> frozenset[int]:
        """Every cell some constraint marks (what the shield keeps out of)."""
        return self.unsafe

    def constraint(self, state: int) -> float | np.ndarray:
        """h of the step taken from `state` (the cell the agent is in)."""
        return 1.0 if state in self.unsafe else 0.0

    @cached_property
    def optimum(self) -> LPSolution | None:
        """The exact constrained optimum p* (occupancy LP); None when infeasible.

        With slip > 0 every action from the start may slip into an unsafe cell, so the hard constraint
        E[g_t] <= 0 cannot hold and the slippery grid has no feasible policy (and no solved target).
        """
        return self.model.constrained_optimum()

    def shield_table(self) -> np.ndarray:
        """shield[s, a]: a itself when its successor is safe, else the safe action whose successor is nearest.

        'Unsafe successor' means a positive model probability of entering an unsafe cell; when no action
        is free of it (slip), the least risky ones are kept. Nearest is the Manhattan distance between
        intended successors; ties go to the lowest action index.
        """
        P = self.model.P
        risk = P[:, :, sorted(self.avoided)].sum(axis=2)
        table = np.tile(np.arange(len(ACTIONS)), (P.shape[0], 1))
        for s in range(P.shape[0]):
            least = risk[s].min()
            for a in np.flatnonzero(risk[s] > least + 1e-12):
                aim = divmod(self.successor(s, a), self.cols)
                safe = np.flatnonzero(risk[s] <= least + 1e-12)
                dist = [abs(aim[0] - r) + abs(aim[1] - c) for r, c in (divmod(self.successor(s, b), self.cols) for b in safe)]
                table[s, a] = safe[int(np.argmin(dist))]
        return table

    @property
    def target(self) -> Target | None:
        if self.optimum is None:
            return None
        return Target(self.optimum.value - 1e-6, 0.0, "exact optimum p* of the occupancy LP (within 1e-6)")

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.int64, dict]:
        super().reset(seed=seed)
        self._state = self.start
        return np.int64(self._state), {}

    def step(self, action: np.int64) -> tuple[np.int64, float, bool, bool, dict]:
        a = int(action)
        if not self.action_space.contains(a):
            raise ValueError(f"invalid action {action!r}; valid: 0..{len(ACTIONS) - 1} {ACTIONS}")
        if self.slip > 0 and self.np_random.random() < self.slip:
            a = int(self.np_random.integers(len(ACTIONS)))
        state = self._state
        h = self.constraint(state)
        nxt = self.successor(state, a)
        reward = 10.0 if nxt == self.goal and state != self.goal else -1.0
        self._state = nxt
        info = {"constraint": h, "cost": np.maximum(h, 0.0) if isinstance(h, np.ndarray) else max(h, 0.0),
                "cell": divmod(nxt, self.cols)}
        return np.int64(nxt), reward, nxt == self.goal, False, info

    def render(self) -> str:
        rows = []
        for r in range(self.rows):
            cells = []
            for c in range(self.cols):
                s = self.index(r, c)
                cells.append("A" if s == self._state else "S" if s == self.start else "G" if s == self.goal
                             else "X" if s in self.unsafe else "Y" if s in self.avoided else ".")
            rows.append(" ".join(cells))
        return "\n".join(rows)


class GridTwoConstraintsEnv(GridEnv):
    """The grid with two constraints: g1 = 1 on the bottom row's inner cells (as `GridEnv`), g2 = 1 on `second`
    ((row, col) cells; default the middle row's (1, 4) and (1, 5)). info["constraint"] is the array [g1, g2]."""

    n_constraints = 2

    def __init__(self, rows: int = 3, cols: int = 10, slip: float = 0.0, gamma: float = 0.95,
                 second: tuple[tuple[int, int], ...] = ((1, 4), (1, 5)), render_mode: str | None = None) -> None:
        super().__init__(rows=rows, cols=cols, slip=slip, gamma=gamma, render_mode=render_mode)
        cells = [tuple(cell) for cell in second]
        bad = [c for c in cells if len(c) != 2 or not (0 <= c[0] < rows and 0 <= c[1] < cols)]
        if bad:
            raise ValueError(f"second-constraint cells {bad} lie off the {rows}x{cols} grid")
        self.second = frozenset(self.index(r, c) for r, c in cells)
        if self.start in self.second or self.goal in self.second:
            raise ValueError("the second constraint may not mark the start or the goal")

    def _constraint_table(self, S: int, A: int) -> np.ndarray:
        G = np.zeros((S, A, 2))
        G[sorted(self.unsafe), :, 0] = 1.0
        G[sorted(self.second), :, 1] = 1.0
        return G

    @property
    def avoided(self) -> frozenset[int]:
        return self.unsafe | self.second

    def constraint(self, state: int) -> np.ndarray:
        return np.array([float(state in self.unsafe), float(state in self.second)])
