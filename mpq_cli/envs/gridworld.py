"""The bridge grid world of the thesis's Q-learning example (2.2, figures 2.1-2.8): drive
from A (cell 12) to the bridge B (cell 10) without falling into the water around the grid.
A pure transition function and the gymnasium environment around it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium
from gymnasium import spaces

from mpq_cli.domain import Dim, Domain

COLUMNS = 5
"""Cells per row; cells 1..20 are numbered row by row from the top left."""
ROWS = 4
START = 12
"""A, where every episode starts."""
BRIDGE = 10
"""B, the only border cell that is not water."""
INTERIOR = frozenset({7, 8, 9, 12, 13, 14})
"""The cells that are neither water nor the bridge (reward 0, not terminal)."""
BRIDGE_REWARD = 8.0
WATER_REWARD = -8.0

N, S, W, E = 0, 1, 2, 3
ACTION_NAMES = ("N", "S", "W", "E")
_MOVES = {N: (-1, 0), S: (1, 0), W: (0, -1), E: (0, 1)}


def transition(cell: int, action: int) -> tuple[int, float, bool]:
    """``(next_cell, reward, terminal)`` for moving one cell ``action`` (N, S, W, E) from
    ``cell`` (1..20). Arriving at the bridge pays +8, in any other border cell (water) -8;
    both end the episode. Interior cells pay 0. A move off the grid's outer edge (only
    possible from a border cell, i.e. after the episode has ended) stays in ``cell``."""
    if not 1 <= cell <= COLUMNS * ROWS:
        raise ValueError(f"cell {cell} outside 1..{COLUMNS * ROWS}")
    dr, dc = _MOVES[int(action)]
    row, col = divmod(cell - 1, COLUMNS)
    row = min(max(row + dr, 0), ROWS - 1)
    col = min(max(col + dc, 0), COLUMNS - 1)
    nxt = row * COLUMNS + col + 1
    if nxt in INTERIOR:
        return nxt, 0.0, False
    return nxt, (BRIDGE_REWARD if nxt == BRIDGE else WATER_REWARD), True


class GridWorldEnv(gymnasium.Env):
    """
    ## Description

    The thesis's bridge example (section 2.2, figures 2.1-2.3): a 5 x 4 grid of cells
    numbered 1..20 row by row from the top left. The border is water except cell 10, the
    bridge (B); the agent starts at cell 12 (A). The interior cells are 7, 8, 9, 12, 13,
    14. Deterministic; the smallest end-to-end test of the Q-learning update.

    ## Action Space

    ``Discrete(4)``: 0 = N, 1 = S, 2 = W, 3 = E, each one cell.

    ## Observation Space

    ``Discrete(20, start=1)``: the thesis's cell number.

    ## Rewards

    +8 for arriving at the bridge (cell 10), -8 for arriving in any other border cell
    (water), 0 for arriving in an interior cell.

    ## Starting State

    Always cell 12.

    ## Episode End

    Terminated on arriving at the bridge or in the water. Never truncated here.
    """

    metadata = {"render_modes": []}

    def __init__(self, render_mode: str | None = None) -> None:
        self.render_mode = render_mode
        self.observation_space = spaces.Discrete(COLUMNS * ROWS, start=1)
        self.action_space = spaces.Discrete(4)
        self.cell = START

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[int, dict[str, Any]]:
        super().reset(seed=seed)
        self.cell = START
        return self.cell, {}

    def step(self, action: Any) -> tuple[int, float, bool, bool, dict[str, Any]]:
        self.cell, reward, terminated = transition(self.cell, int(action))
        return self.cell, reward, terminated, False, {}


@dataclass
class GridWorldConfig:
    """``env=gridworld``: the bridge grid has no settings."""


def gridworld_domain() -> Domain:
    """The table-sized domain of the grid world: the cell number 1..20 and the move 0..3
    (N, S, W, E), both on unit grids."""
    return Domain([Dim("cell", 1, COLUMNS * ROWS, 1)], [Dim("move", 0, 3, 1)])


def make_gridworld(config: GridWorldConfig) -> tuple[GridWorldEnv, Domain]:
    """The grid world and the learners' domain (:func:`gridworld_domain`)."""
    return GridWorldEnv(), gridworld_domain()
