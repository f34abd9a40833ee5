"""The active object detection environment (Gymnasium).

Each episode picks a scene of the split, its targets (see :class:`~bilinear_aod.task.
TaskConfig`) and a start view, all from the env's seeded generator; the agent moves the camera
on the 7 x 18 grid until the detector stub identifies the target(s) or the action limit is
reached. Observations are built by :func:`~bilinear_aod.envs.observation.make_observation`.

``reset(options=...)`` accepts ``scene_id``, ``start_view`` and ``targets`` to run a chosen
episode (evaluation does this for every start view). ``info`` carries ``scene_id``,
``view_index``, ``elevation_deg``, ``azimuth_deg``, ``targets``, ``identified`` (per target,
found so far), ``step``, and after an action ``action`` (direction, step size) and
``oracle_remaining`` (the oracle's actions left from here, -1 if none); at the end ``success``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
from gymnasium import spaces
import numpy as np

from bilinear_aod.detection import DetectorStub, oriented_box
from bilinear_aod.envs.observation import make_observation, observation_shape
from bilinear_aod.scenes.bop import Scene
from bilinear_aod.task import SceneTask, TaskConfig

__all__ = ['AODEnv']


class AODEnv(gym.Env[np.ndarray, np.int64]):
    """Active object detection on a set of scenes."""

    metadata = {'render_modes': ['rgb_array'], 'render_fps': 4}

    def __init__(
        self,
        scenes: Sequence[Scene],
        targets: dict[str, Sequence[int]],
        config: TaskConfig | None = None,
        image_size: int = 64,
        render_mode: str | None = None,
    ) -> None:
        """Create the env.

        :param scenes: the scenes episodes are drawn from.
        :param targets: scene id -> the scene's target list (MAP target first).
        :param config: task settings (variant, action limit, rewards, detector).
        :param image_size: side of the square observation, pixels (paper: 64).
        :param render_mode: ``'rgb_array'`` or ``None``.
        """
        if not scenes:
            raise ValueError('the env needs at least one scene')
        if image_size < 8:
            raise ValueError(f'image_size must be >= 8, got {image_size}')
        if render_mode not in (None, 'rgb_array'):
            raise ValueError(f'unsupported render_mode {render_mode!r}')
        self.config = config or TaskConfig()
        self.scenes = {s.scene_id: s for s in scenes}
        self.scene_ids = sorted(self.scenes)
        missing = [sid for sid in self.scene_ids if sid not in targets]
        if missing:
            raise ValueError(f'no targets given for scenes {missing[:10]}')
        self.scene_targets = {sid: tuple(targets[sid]) for sid in self.scene_ids}
        self.image_size = image_size
        self.render_mode = render_mode
        self.detector = DetectorStub(self.config.detector)
        self.n_box_channels = self.config.n_targets if self.config.variant == 'mop2' else 0
        self.observation_space = spaces.Box(
            0, 255, observation_shape(image_size, self.n_box_channels), dtype=np.uint8
        )
        self.action_space = spaces.Discrete(self.config.n_actions)
        self._tasks: dict[tuple[str, tuple[int, ...]], SceneTask] = {}
        self._obs_cache: dict[tuple[str, int], np.ndarray] = {}
        self._box_cache: dict[tuple[str, int, int], Any] = {}
        self._task: SceneTask | None = None
        self._view = 0
        self._found = 0
        self._steps = 0

    # -- episode bookkeeping ---------------------------------------------------------------

    def task(self, scene_id: str, targets: Sequence[int] | None = None) -> SceneTask:
        """The (cached) task of a scene with the episode targets.

        :param scene_id: scene id.
        :param targets: episode targets (the config's choice from the scene's list by default).
        :return: the task.
        """
        if scene_id not in self.scenes:
            raise KeyError(f'scene {scene_id!r} is not in this env; known: {self.scene_ids}')
        tg = (
            tuple(targets)
            if targets
            else self.config.episode_targets(self.scene_targets[scene_id])
        )
        key = (scene_id, tg)
        if key not in self._tasks:
            self._tasks[key] = SceneTask(self.scenes[scene_id], tg, self.config, self.detector)
        return self._tasks[key]

    def _observation(self) -> np.ndarray:
        assert self._task is not None
        scene = self._task.scene
        key = (scene.scene_id, self._view)
        rgb = self._obs_cache.get(key)
        if rgb is None:
            rgb = make_observation(scene.image(self._view), self.image_size)
            self._obs_cache[key] = rgb
        if not self.n_box_channels:
            return rgb.copy()  # callers keep observations: never hand out the cached array
        boxes = []
        for slot in range(self.n_box_channels):
            if slot >= len(self._task.targets):
                boxes.append(None)
                continue
            obj = self._task.targets[slot]
            bkey = (scene.scene_id, self._view, obj)
            if bkey not in self._box_cache:
                self._box_cache[bkey] = oriented_box(scene.visible_mask(self._view, obj))
            boxes.append(self._box_cache[bkey])
        found = [bool(self._found >> i & 1) for i in range(self.n_box_channels)]
        full = make_observation(scene.image(self._view), self.image_size, boxes, found)
        full[:3] = rgb
        return full

    def _info(self) -> dict[str, Any]:
        assert self._task is not None
        view = self._task.scene.view(self._view)
        return {
            'scene_id': self._task.scene.scene_id,
            'view_index': self._view,
            'elevation_deg': view.elevation_deg,
            'azimuth_deg': view.azimuth_deg,
            'image_id': view.image_id,
            'targets': list(self._task.targets),
            'identified': [bool(self._found >> i & 1) for i in range(len(self._task.targets))],
            'step': self._steps,
            'oracle_remaining': self._task.oracle_length(self._view, self._found),
        }

    # -- Gymnasium API ---------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode.

        :param seed: reseeds the env's generator.
        :param options: optional ``scene_id``, ``start_view``, ``targets``.
        :return: observation and info.
        :raises ValueError: for a start view where the targets are already identified (with
            ``start_views='unidentified'``) or outside the grid.
        """
        super().reset(seed=seed)
        options = options or {}
        sid = options.get('scene_id')
        if sid is None:
            sid = self.scene_ids[int(self.np_random.integers(len(self.scene_ids)))]
        task = self.task(str(sid), options.get('targets'))
        starts = task.start_views()
        if 'start_view' in options:
            start = int(options['start_view'])
            task.scene.grid.check(start)
            if self.config.start_views == 'unidentified' and start not in set(starts.tolist()):
                raise ValueError(
                    f'scene {sid}: the targets are already identified at view {start}; '
                    "episodes start elsewhere (or use start_views='all')"
                )
        elif starts.size == 0:
            raise ValueError(f'scene {sid}: the targets are identified from every view')
        else:
            start = int(starts[int(self.np_random.integers(starts.size))])
        self._task = task
        self._view = start
        self._found = task.found_at(start)
        self._steps = 0
        return self._observation(), self._info()

    def step(
        self, action: int | np.integer
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move the camera.

        :param action: action id.
        :return: observation, reward, terminated (success), truncated (action limit reached
            without success; the paper's -1 is given then), info.
        """
        if self._task is None:
            raise RuntimeError('call reset() before step()')
        a = int(action)
        if not self.action_space.contains(a):
            raise ValueError(f'action {action!r} is outside 0..{self.action_space.n - 1}')
        cfg = self.config
        self._view = self._task.move(self._view, a)
        self._found = self._task.found_at(self._view, self._found)
        self._steps += 1
        success = self._found == self._task.all_found
        truncated = not success and self._steps >= cfg.max_actions
        if success:
            reward = cfg.reward_success
        elif truncated:
            reward = cfg.reward_failure
        else:
            reward = cfg.reward_step
        info = self._info()
        act = cfg.actions[a]
        info['action'] = {'id': a, 'direction': act.direction, 'step_size': act.step_size}
        if success or truncated:
            info['success'] = success
        return self._observation(), float(reward), success, truncated, info

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """The current view's full-resolution RGB image (``render_mode='rgb_array'``)."""
        if self.render_mode != 'rgb_array' or self._task is None:
            return None
        return np.array(self._task.scene.image(self._view))

    # -- helpers for baselines and evaluation ------------------------------------------------

    @property
    def current_task(self) -> SceneTask | None:
        """The task of the running episode."""
        return self._task

    @property
    def state(self) -> tuple[int, int]:
        """``(view index, found bit mask)`` of the running episode."""
        return self._view, self._found
