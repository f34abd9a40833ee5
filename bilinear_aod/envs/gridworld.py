"""Grid World (paper sec. 3, after Zhang & Sutton 2017) with pixel observations.

The agent starts at the same cell every episode (top-left, our choice) and must reach a fixed
goal (bottom-right, our choice) past fixed walls, with four actions (left, right, up, down).
Rewards, as in the paper: -0.1 for bumping into a wall or the border (the agent stays where it
is and the episode goes on: our reading of the paper's "it stops moving"), +1 at the goal (the
episode ends), -0.1 at the last allowed step ("no further step is allowed"; the episode is
truncated; -0.1 also when that step bumps), 0 otherwise.

The paper does not publish its layouts, so ours are generated once from a seed and fixed:
each cell a wall with probability ``density`` (default 0.2), the start and goal cells kept
free, redrawn until the goal is reachable and the shortest path is at least 1.2 times the
Manhattan distance (the walls matter). :func:`layout` returns them and :func:`layout_text`
draws them; ``docs/gridworld.md`` shows both default layouts. The episode limit (not in the
paper) is ``10 * size`` steps.

Observations are ``(3, S, S)`` uint8 images (``S`` = ``image_size``; 64 by default, three
pixels a cell in the ``small`` budget): free cells light grey, walls black, the goal green, the
agent red, each cell a block of about ``S / size`` pixels (nearest-neighbour resizing). The
colours are ours (the paper shows none). The agent was white once: on light grey it differs by
55 levels in each channel, and a Q-network learned to ignore it (identical Q-values on every
cell, ``docs/results/fig5_small_v3/README.md``); red differs from every other colour by at
least 170 levels in some channel.
"""

from __future__ import annotations

from collections import deque
from functools import cache
from typing import Any

import cv2
import gymnasium as gym
from gymnasium import spaces
import numpy as np

from bilinear_aod.scenes.grid import DIRECTIONS

__all__ = ['AGENT_COLOUR', 'GridWorldEnv', 'layout', 'layout_text', 'shortest_path_length']

_MOVES = {'left': (0, -1), 'right': (0, 1), 'up': (-1, 0), 'down': (1, 0)}
_FREE = (200, 200, 200)
_WALL = (0, 0, 0)
_GOAL = (40, 190, 60)
_AGENT = (220, 30, 30)
AGENT_COLOUR: tuple[int, int, int] = _AGENT
"""The agent's default colour (RGB)."""


def shortest_path_length(walls: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> int:
    """Fewest moves from start to goal, or -1 when the goal is walled off.

    :param walls: ``(n, n)`` bool.
    :param start: ``(row, col)``.
    :param goal: ``(row, col)``.
    :return: the number of moves.
    """
    n = walls.shape[0]
    dist = {start: 0}
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        if cell == goal:
            return dist[cell]
        for dr, dc in _MOVES.values():
            r, c = cell[0] + dr, cell[1] + dc
            if 0 <= r < n and 0 <= c < n and not walls[r, c] and (r, c) not in dist:
                dist[(r, c)] = dist[cell] + 1
                queue.append((r, c))
    return -1


@cache
def layout(
    size: int, seed: int = 0, density: float = 0.2
) -> tuple[np.ndarray, tuple[int, int], tuple[int, int]]:
    """The fixed layout of a grid.

    :param size: cells per side.
    :param seed: layout seed (0 gives the documented layouts).
    :param density: probability that a cell is drawn as a wall.
    :return: ``walls`` (``(size, size)`` bool, read-only), ``start`` and ``goal`` cells.
    """
    if size < 4:
        raise ValueError(f'size must be >= 4, got {size}')
    if not 0.0 <= density < 0.5:
        raise ValueError(f'density must be in [0, 0.5), got {density}')
    rng = np.random.default_rng(np.random.SeedSequence([seed, size]))
    start, goal = (0, 0), (size - 1, size - 1)
    manhattan = 2 * (size - 1)
    for _ in range(10_000):
        walls = rng.random((size, size)) < density
        walls[start] = walls[goal] = False
        length = shortest_path_length(walls, start, goal)
        if length >= 1.2 * manhattan or (density == 0 and length > 0):
            walls.setflags(write=False)
            return walls, start, goal
    raise RuntimeError(f'no layout for size {size}, seed {seed}, density {density}')


def layout_text(size: int, seed: int = 0) -> str:
    """The layout as text: ``S`` start, ``G`` goal, ``#`` wall, ``.`` free.

    :param size: cells per side.
    :param seed: layout seed.
    :return: one line per row.
    """
    walls, start, goal = layout(size, seed)
    rows = []
    for r in range(size):
        row = ''
        for c in range(size):
            row += (
                'S' if (r, c) == start else 'G' if (r, c) == goal else '#' if walls[r, c] else '.'
            )
        rows.append(row)
    return '\n'.join(rows)


class GridWorldEnv(gym.Env[np.ndarray, np.int64]):
    """The paper's Grid World with pixel observations."""

    metadata = {'render_modes': ['rgb_array'], 'render_fps': 10}

    def __init__(
        self,
        size: int = 10,
        image_size: int = 64,
        max_steps: int | None = None,
        layout_seed: int = 0,
        render_mode: str | None = None,
        agent_colour: tuple[int, int, int] = AGENT_COLOUR,
    ) -> None:
        """Create the env.

        :param size: cells per side (paper: 10 and 20).
        :param image_size: side of the observation, pixels.
        :param max_steps: steps per episode (default ``10 * size``).
        :param layout_seed: seed of the fixed layout.
        :param render_mode: ``'rgb_array'`` or ``None``.
        :param agent_colour: RGB of the agent's cell (for render studies such as
            ``scripts/gridworld_fit_q.py``; every budget uses the default).
        :raises ValueError: for an image smaller than the grid, an unknown render mode or a
            colour that is not three values in 0..255.
        """
        colour = tuple(int(v) for v in agent_colour)
        if len(colour) != 3 or not all(0 <= v <= 255 for v in colour):
            raise ValueError(f'agent_colour must be three values in 0..255, got {agent_colour!r}')
        self.agent_colour = colour
        """RGB of the agent's cell."""
        if image_size < size:
            raise ValueError(f'image_size {image_size} is smaller than the grid ({size})')
        if render_mode not in (None, 'rgb_array'):
            raise ValueError(f'unsupported render_mode {render_mode!r}')
        self.size = size
        self.image_size = image_size
        self.max_steps = max_steps or 10 * size
        self.walls, self.start, self.goal = layout(size, layout_seed)
        self.render_mode = render_mode
        self.observation_space = spaces.Box(0, 255, (3, image_size, image_size), dtype=np.uint8)
        self.action_space = spaces.Discrete(len(DIRECTIONS))
        base = np.empty((size, size, 3), dtype=np.uint8)
        base[:] = _FREE
        base[self.walls] = _WALL
        base[self.goal] = _GOAL
        self._base = base
        self._pos = self.start
        self._steps = 0

    def _image(self) -> np.ndarray:
        cells = self._base.copy()
        cells[self._pos] = self.agent_colour
        return cv2.resize(
            cells, (self.image_size, self.image_size), interpolation=cv2.INTER_NEAREST
        )

    def _obs(self) -> np.ndarray:
        return np.ascontiguousarray(self._image().transpose(2, 0, 1))

    def _info(self) -> dict[str, Any]:
        return {'position': self._pos, 'step': self._steps}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Put the agent on the start cell, or on ``options['start']``.

        :param seed: reseeds the env's generator (the env itself is deterministic).
        :param options: ``{'start': (row, col)}`` starts the episode on that free cell
            instead (for diagnostics and tests: the paper's agent always starts on ``S``).
        :return: observation and info.
        :raises ValueError: for a start outside the grid, on a wall or on the goal.
        """
        super().reset(seed=seed)
        start = self.start
        if options and options.get('start') is not None:
            row, col = (int(v) for v in options['start'])
            if not (0 <= row < self.size and 0 <= col < self.size):
                raise ValueError(f'start {(row, col)} is outside the {self.size}x{self.size} grid')
            if self.walls[row, col] or (row, col) == self.goal:
                what = 'a wall' if self.walls[row, col] else 'the goal'
                raise ValueError(f'start {(row, col)} is {what}; pick a free cell')
            start = (row, col)
        self._pos = start
        self._steps = 0
        return self._obs(), self._info()

    def step(
        self, action: int | np.integer
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move one cell.

        :param action: 0 left, 1 right, 2 up, 3 down.
        :return: observation, reward, terminated (goal), truncated (step limit), info.
        """
        a = int(action)
        if not self.action_space.contains(a):
            raise ValueError(f'action {action!r} is outside 0..3')
        dr, dc = _MOVES[DIRECTIONS[a]]
        r, c = self._pos[0] + dr, self._pos[1] + dc
        bumped = not (0 <= r < self.size and 0 <= c < self.size) or bool(self.walls[r, c])
        if not bumped:
            self._pos = (r, c)
        self._steps += 1
        terminated = self._pos == self.goal
        truncated = not terminated and self._steps >= self.max_steps
        if terminated:
            reward = 1.0
        elif truncated or bumped:
            reward = -0.1
        else:
            reward = 0.0
        info = self._info()
        info['bumped'] = bumped
        return self._obs(), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """The current image, ``(S, S, 3)`` (``render_mode='rgb_array'``)."""
        return self._image() if self.render_mode == 'rgb_array' else None
