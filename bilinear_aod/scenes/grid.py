"""The view grid: 7 elevations x 18 azimuths on the upper hemisphere around the table.

A view index is ``row * N_AZIMUTHS + col``: ``row`` 0 is the lowest elevation (15 degrees),
``col`` 0 the azimuth nearest 0 degrees, going counter-clockwise seen from above. Moves:
``left``/``right`` step the azimuth column by one 20-degree cell and wrap around; ``up``/
``down`` step the elevation row and stop at the top and bottom rows (a move past the edge
leaves the camera on the edge row).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache

import numpy as np

__all__ = [
    'AZIMUTH_STEP_DEG',
    'DIRECTIONS',
    'ELEVATIONS_DEG',
    'N_AZIMUTHS',
    'N_ELEVATIONS',
    'N_VIEWS',
    'ViewGrid',
    'GRID',
    'mirrored_actions',
]

ELEVATIONS_DEG: tuple[float, ...] = (15.0, 25.0, 35.0, 45.0, 55.0, 65.0, 75.0)
"""Grid elevations, degrees above the table plane, bottom row first (T-LESS test scenes)."""
N_ELEVATIONS = len(ELEVATIONS_DEG)
AZIMUTH_STEP_DEG = 20.0
"""Azimuth spacing of the grid: T-LESS's 5-degree rings, every fourth image."""
N_AZIMUTHS = int(360 / AZIMUTH_STEP_DEG)
N_VIEWS = N_ELEVATIONS * N_AZIMUTHS

DIRECTIONS: tuple[str, ...] = ('left', 'right', 'up', 'down')
"""Move directions in action-id order (``NextView.LEFT`` .. ``NextView.DOWN``)."""


def mirrored_actions(n_actions: int) -> np.ndarray:
    """For each action id, the id of its mirror image (left and right swapped): what an agent
    does in a scene flipped left-right where it did the action in the scene itself.

    :param n_actions: size of the action space (4 directions x step sizes).
    :return: the permutation, an involution.
    """
    steps = n_actions // len(DIRECTIONS)
    swap = {DIRECTIONS.index('left'): DIRECTIONS.index('right')}
    swap.update({v: k for k, v in swap.items()})
    perm = [swap.get(a // steps, a // steps) * steps + a % steps for a in range(n_actions)]
    return np.asarray(perm, dtype=np.int64)


# (d_row, d_col) per direction. 'left' turns the camera clockwise seen from above (the scene
# appears to rotate left in the image); the convention is only a name, but it is fixed.
_DELTAS: dict[str, tuple[int, int]] = {
    'left': (0, -1),
    'right': (0, 1),
    'up': (1, 0),
    'down': (-1, 0),
}


@dataclass(frozen=True)
class ViewGrid:
    """A grid of ``n_rows`` elevations by ``n_cols`` azimuths with the moves of the task."""

    n_rows: int = N_ELEVATIONS
    """Number of elevation rows."""
    n_cols: int = N_AZIMUTHS
    """Number of azimuth columns (they wrap around)."""

    @property
    def n_views(self) -> int:
        """Number of views, ``n_rows * n_cols``."""
        return self.n_rows * self.n_cols

    def index(self, row: int, col: int) -> int:
        """View index of a cell.

        :param row: elevation row, 0 at the bottom.
        :param col: azimuth column (taken modulo ``n_cols``).
        :return: the view index.
        :raises IndexError: for a row outside the grid.
        """
        if not 0 <= row < self.n_rows:
            raise IndexError(f'elevation row {row} is outside 0..{self.n_rows - 1}')
        return row * self.n_cols + col % self.n_cols

    def cell(self, index: int) -> tuple[int, int]:
        """Row and column of a view index.

        :param index: view index.
        :return: ``(row, col)``.
        :raises IndexError: for an index outside the grid.
        """
        self.check(index)
        return divmod(int(index), self.n_cols)

    def check(self, index: int) -> int:
        """Validate a view index.

        :param index: the index to check.
        :return: the index as an ``int``.
        :raises IndexError: when it is not in ``0..n_views-1``.
        """
        if not 0 <= int(index) < self.n_views:
            raise IndexError(f'view index {index} is outside 0..{self.n_views - 1}')
        return int(index)

    def move(self, index: int, direction: str, steps: int = 1) -> int:
        """The view reached by moving ``steps`` cells in ``direction``.

        :param index: start view.
        :param direction: one of :data:`DIRECTIONS`.
        :param steps: number of cells, at least 1.
        :return: the view index after the move.
        :raises ValueError: for an unknown direction or ``steps < 1``.
        """
        try:
            d_row, d_col = _DELTAS[direction]
        except KeyError:
            raise ValueError(
                f'unknown direction {direction!r}; expected one of {", ".join(DIRECTIONS)}'
            ) from None
        if steps < 1:
            raise ValueError(f'steps must be at least 1, got {steps}')
        row, col = self.cell(index)
        row = min(max(row + d_row * steps, 0), self.n_rows - 1)
        return self.index(row, col + d_col * steps)

    def distances(self, goals: Sequence[int] | np.ndarray, max_step: int = 1) -> np.ndarray:
        """Shortest number of moves from every view to the nearest goal view.

        :param goals: goal view indices, or a boolean mask of length ``n_views``.
        :param max_step: largest step size per move (1 for 4 actions, 4 for MAP).
        :return: int array of length ``n_views``; ``-1`` where no goal is reachable.
        """
        goal_mask = _as_mask(goals, self.n_views)
        reverse = _reverse_moves(self, max_step)
        dist = np.full(self.n_views, -1, dtype=np.int64)
        queue: deque[int] = deque()
        for g in np.flatnonzero(goal_mask):
            dist[g] = 0
            queue.append(int(g))
        while queue:
            v = queue.popleft()
            for u in reverse[v]:
                if dist[u] < 0:
                    dist[u] = dist[v] + 1
                    queue.append(u)
        return dist

    def actions(self, max_step: int = 1) -> list[tuple[str, int]]:
        """The action table: ``(direction, step)`` per action id.

        Action id ``a`` is ``direction_index * max_step + (step - 1)``.

        :param max_step: largest step size.
        :return: ``4 * max_step`` pairs in action-id order.
        """
        return [(d, s) for d in DIRECTIONS for s in range(1, max_step + 1)]


def _as_mask(goals: Sequence[int] | np.ndarray, n: int) -> np.ndarray:
    arr = np.asarray(goals)
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise ValueError(f'goal mask must have shape ({n},), got {arr.shape}')
        return arr
    mask = np.zeros(n, dtype=bool)
    mask[arr.astype(np.int64)] = True
    return mask


@cache
def _reverse_moves(grid: ViewGrid, max_step: int) -> tuple[tuple[int, ...], ...]:
    """For every view, the views from which one move reaches it."""
    preds: list[set[int]] = [set() for _ in range(grid.n_views)]
    for u in range(grid.n_views):
        for d, s in grid.actions(max_step):
            v = grid.move(u, d, s)
            if v != u:
                preds[v].add(u)
    return tuple(tuple(sorted(p)) for p in preds)


GRID = ViewGrid()
"""The task's grid: 7 x 18."""
