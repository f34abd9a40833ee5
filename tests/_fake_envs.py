"""Tiny Gymnasium environments with pixel observations, for the agent and trainer tests.

Both follow the project's contract: ``Box(0, 255, (3, S, S), uint8)`` observations,
``Discrete`` actions, failure at the step limit reported as ``truncated=True`` with reward -1,
``info['success']`` at every step.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

CUE_COLOURS = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 255]], dtype=np.uint8)
"""Colour of the cue patch per correct action of :class:`CueEnv`."""


class CueEnv(gym.Env[np.ndarray, np.int64]):
    """A one-step contextual bandit: the colour of a central patch says which action pays.

    Right action: reward +1, ``terminated``. Wrong action: reward -1, ``truncated`` (the
    step limit of 1 is reached without success). A constant or random policy succeeds 1/4 of
    the time.

    :param image_size: side of the square image.
    """

    metadata: dict[str, Any] = {'render_modes': []}

    def __init__(self, image_size: int = 16) -> None:
        self.image_size = image_size
        self.observation_space = gym.spaces.Box(0, 255, (3, image_size, image_size), np.uint8)
        self.action_space = gym.spaces.Discrete(len(CUE_COLOURS))
        self._cue = 0

    def _obs(self) -> np.ndarray:
        s = self.image_size
        img = self.np_random.integers(0, 40, size=(3, s, s), dtype=np.uint8)  # background noise
        lo, hi = s // 4, s - s // 4
        img[:, lo:hi, lo:hi] = CUE_COLOURS[self._cue][:, None, None]
        return img

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._cue = int(self.np_random.integers(len(CUE_COLOURS)))
        return self._obs(), {'success': False, 'cue': self._cue}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        correct = int(action) == self._cue
        obs = self._obs()
        return obs, 1.0 if correct else -1.0, correct, not correct, {'success': correct}


class CorridorEnv(gym.Env[np.ndarray, np.int64]):
    """A corridor of cells with the goal in the middle; the agent starts on either side.

    Actions: 0 left, 1 right, 2 and 3 stay (four actions, as in the 4-direction tasks). Reward
    +1 on reaching the goal (``terminated``), -1 at the step limit (``truncated``), 0
    otherwise. A constant policy can succeed from one side only.

    :param length: number of cells (odd, at least 3).
    :param image_size: side of the square image (at least 3 pixels per cell).
    :param max_steps: step limit.
    """

    metadata: dict[str, Any] = {'render_modes': []}

    def __init__(self, length: int = 5, image_size: int = 16, max_steps: int = 8) -> None:
        assert length % 2 == 1 and length >= 3 and image_size >= 3 * length
        self.length, self.image_size, self.max_steps = length, image_size, max_steps
        self.goal = length // 2
        self.starts = [p for p in range(length) if p != self.goal]
        self.observation_space = gym.spaces.Box(0, 255, (3, image_size, image_size), np.uint8)
        self.action_space = gym.spaces.Discrete(4)
        self._pos = 0
        self._t = 0

    def optimal_length(self, start: int) -> int:
        return abs(start - self.goal)

    def _obs(self) -> np.ndarray:
        s, cell = self.image_size, self.image_size // self.length
        img = np.zeros((3, s, s), dtype=np.uint8)
        g = self.goal * cell
        img[1, :, g : g + cell] = 200  # goal column, green
        p = self._pos * cell
        img[:, s // 3 : s - s // 3, p : p + cell] = 255  # agent block, white
        return img

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options and 'start' in options:
            self._pos = int(options['start'])
        else:
            self._pos = int(self.starts[self.np_random.integers(len(self.starts))])
        self._t = 0
        return self._obs(), {'success': False}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        move = {0: -1, 1: 1}.get(int(action), 0)
        self._pos = min(max(self._pos + move, 0), self.length - 1)
        self._t += 1
        reached = self._pos == self.goal
        truncated = not reached and self._t >= self.max_steps
        reward = 1.0 if reached else (-1.0 if truncated else 0.0)
        return self._obs(), reward, reached, truncated, {'success': reached}
