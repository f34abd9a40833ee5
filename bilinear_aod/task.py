"""The active object detection task on the view grid, without any simulator API.

One code path serves every variant of the paper (sec. 3):

- ``map``: one target; 4 directions x step sizes 1..4 (16 actions), multiple-step action
  prediction;
- ``mop1``: several targets, success when all were identified (each counts once it has been
  identified at some view of the episode); 4 actions of one step; the image only;
- ``mop2``: as ``mop1``, and the targets' oriented boxes come with the image.

An episode ends with reward +1 at the first view where the targets are identified, or with
-1 after ``max_actions`` actions without success; every other step gives 0. The
:class:`SceneTask` of one scene and its targets knows, for every view, which targets the
detector identifies there, and from that the oracle's shortest paths and the exact success
probability of the random policy (dynamic programming on the grid, no sampling).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from bilinear_aod.detection import DetectorConfig, DetectorStub
from bilinear_aod.scenes.bop import Scene
from bilinear_aod.scenes.grid import DIRECTIONS, GRID, ViewGrid

__all__ = ['VARIANTS', 'Action', 'SceneTask', 'TaskConfig']

VARIANTS: tuple[str, ...] = ('map', 'mop1', 'mop2')
"""Task variants of the paper's Table 1."""

UNREACHABLE = np.iinfo(np.int64).max // 4
"""Distance of states from which the targets cannot be identified."""


@dataclass(frozen=True)
class Action:
    """One action of the task's action space."""

    action_id: int
    """Index in the action space."""
    direction: str
    """``left``, ``right``, ``up`` or ``down``."""
    step_size: int
    """Grid cells moved."""

    @property
    def direction_index(self) -> int:
        """Index of the direction in :data:`~bilinear_aod.scenes.grid.DIRECTIONS`."""
        return DIRECTIONS.index(self.direction)


@dataclass(frozen=True)
class TaskConfig:
    """Settings of the AOD task; the defaults are the paper's."""

    variant: str = 'map'
    """``map``, ``mop1`` or ``mop2``."""
    max_actions: int = 15
    """Largest number of actions per episode (paper: 15)."""
    max_step: int | None = None
    """Largest step size; ``None`` means the paper's: 4 for MAP, 1 for MOP."""
    n_targets: int = 3
    """MOP: number of targets per episode (the first ones of the scene's target list)."""
    start_views: str = 'unidentified'
    """``unidentified``: episodes start where the targets are not yet all identified (an
    episode that starts identified has nothing to do); ``all``: any view."""
    reward_success: float = 1.0
    """Reward at the step where the targets are identified."""
    reward_failure: float = -1.0
    """Reward at the last allowed step without success."""
    reward_step: float = 0.0
    """Reward at every other step."""
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    """Detector stub settings (threshold 0.9)."""

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f'unknown variant {self.variant!r}; expected one of {VARIANTS}')
        if self.max_actions < 1:
            raise ValueError(f'max_actions must be >= 1, got {self.max_actions}')
        if self.max_step is not None and self.max_step < 1:
            raise ValueError(f'max_step must be >= 1, got {self.max_step}')
        if self.n_targets < 1:
            raise ValueError(f'n_targets must be >= 1, got {self.n_targets}')
        if self.start_views not in ('unidentified', 'all'):
            raise ValueError(
                f"start_views must be 'unidentified' or 'all', got {self.start_views!r}"
            )

    @property
    def multi_target(self) -> bool:
        """Whether episodes have several targets (MOP)."""
        return self.variant != 'map'

    @property
    def step_sizes(self) -> int:
        """Largest step size in use."""
        if self.max_step is not None:
            return self.max_step
        return 4 if self.variant == 'map' else 1

    @cached_property
    def actions(self) -> tuple[Action, ...]:
        """The action table: id ``direction_index * step_sizes + step_size - 1``."""
        return tuple(Action(i, d, s) for i, (d, s) in enumerate(GRID.actions(self.step_sizes)))

    @property
    def n_actions(self) -> int:
        """Size of the action space (16 for MAP, 4 for MOP)."""
        return len(self.actions)

    def episode_targets(self, scene_targets: Sequence[int]) -> tuple[int, ...]:
        """The targets of an episode from a scene's target list (MAP target first).

        :param scene_targets: the scene's targets.
        :return: one target for MAP, the first ``n_targets`` for MOP.
        """
        if not scene_targets:
            raise ValueError('a scene needs at least one target')
        n = min(self.n_targets, len(scene_targets)) if self.multi_target else 1
        return tuple(int(t) for t in scene_targets[:n])


def next_views(grid: ViewGrid, config: TaskConfig) -> np.ndarray:
    """The view each action leads to from each view, ``(n_views, n_actions)`` int array.

    :param grid: the grid.
    :param config: task settings (the action table).
    :return: the table.
    """
    return np.array(
        [
            [grid.move(v, a.direction, a.step_size) for a in config.actions]
            for v in range(grid.n_views)
        ],
        dtype=np.int64,
    )


class SceneTask:
    """The task on one scene with given targets: identifiability, oracle and random policy."""

    def __init__(
        self,
        scene: Scene,
        targets: Sequence[int],
        config: TaskConfig | None = None,
        detector: DetectorStub | None = None,
    ) -> None:
        """Score every view of the scene for every target.

        :param scene: the scene.
        :param targets: the episode's target object ids.
        :param config: task settings.
        :param detector: the detector (one made from ``config.detector`` by default).
        """
        self.scene = scene
        self.config = config or TaskConfig()
        self.targets = tuple(int(t) for t in targets)
        if not self.targets:
            raise ValueError('a task needs at least one target')
        if len(self.targets) > 16:
            raise ValueError('at most 16 targets per episode')
        self.detector = detector or DetectorStub(self.config.detector)
        grid = scene.grid
        #: ``(n_targets, n_views)`` bool: target identified at view.
        self.identifiable = np.stack(
            [self.detector.identifiable_mask(scene, t) for t in self.targets]
        )
        self._next = next_views(grid, self.config)
        self._full = (1 << len(self.targets)) - 1
        bits = (1 << np.arange(len(self.targets)))[:, None]
        #: bit mask of the targets identified at each view
        self.view_bits = (self.identifiable * bits).sum(axis=0).astype(np.int64)

    @property
    def n_views(self) -> int:
        """Number of views."""
        return self.scene.grid.n_views

    @property
    def all_found(self) -> int:
        """Bit mask with every target found."""
        return self._full

    def found_at(self, view: int, found: int = 0) -> int:
        """Targets found after arriving at a view.

        :param view: view index.
        :param found: bit mask of the targets found before.
        :return: the new bit mask.
        """
        return found | int(self.view_bits[view])

    def move(self, view: int, action_id: int) -> int:
        """The view an action leads to.

        :param view: view index.
        :param action_id: action id.
        :return: the view index.
        :raises IndexError: for an action id outside the action space.
        """
        if not 0 <= action_id < self.config.n_actions:
            raise IndexError(f'action {action_id} is outside 0..{self.config.n_actions - 1}')
        return int(self._next[view, action_id])

    def start_views(self) -> np.ndarray:
        """Views an episode may start from (ascending).

        :return: view indices; with ``start_views='unidentified'`` those where not every
            target is identified.
        """
        if self.config.start_views == 'all':
            return np.arange(self.n_views)
        return np.flatnonzero(self.view_bits != self._full)

    @cached_property
    def distance(self) -> np.ndarray:
        """Oracle cost-to-go: fewest actions from state (view, found) to all found.

        :return: ``(n_views, 2**n_targets)`` int array; :data:`UNREACHABLE` where impossible.
        """
        n_masks = self._full + 1
        masks = np.arange(n_masks)
        dist = np.full((self.n_views, n_masks), UNREACHABLE, dtype=np.int64)
        dist[:, self._full] = 0
        # After an action from (v, b): view nv = next[v, a], found b | bits[nv].
        nv = self._next  # (V, A)
        nb = masks[None, :, None] | self.view_bits[nv][:, None, :]  # (V, M, A)
        nv_b = np.broadcast_to(nv[:, None, :], nb.shape)
        for _ in range(self.n_views * n_masks):
            cand = 1 + dist[nv_b, nb].min(axis=2)
            new = np.minimum(dist, cand)
            new[:, self._full] = 0
            if np.array_equal(new, dist):
                break
            dist = new
        return dist

    def oracle_length(self, view: int, found: int | None = None) -> int:
        """Fewest actions from a view to success (0 if already successful).

        :param view: start view.
        :param found: targets found so far (those identified at ``view`` by default).
        :return: the number of actions, or -1 when no path exists.
        """
        found = self.found_at(view) if found is None else found
        d = int(self.distance[view, found])
        return -1 if d >= UNREACHABLE else d

    def oracle_action(self, view: int, found: int) -> int:
        """An action on a shortest path to success (the lowest id among the best).

        :param view: current view.
        :param found: targets found so far.
        :return: action id (0 when no path exists).
        """
        nv = self._next[view]
        nb = found | self.view_bits[nv]
        cost = self.distance[nv, nb]
        return int(np.argmin(cost))

    def random_success(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact success probability and mean path length of the uniform random policy.

        :return: per start view (as :meth:`start_views` defines), ``P(success within
            max_actions)`` and ``E[actions | success]`` (NaN where success is impossible).
        """
        n_masks = self._full + 1
        masks = np.arange(n_masks)
        nv = self._next
        nb = masks[None, :, None] | self.view_bits[nv][:, None, :]
        nv_b = np.broadcast_to(nv[:, None, :], nb.shape)
        # surv[k][v, b]: P(success within k actions | at (v, b)).
        prob = np.zeros((self.n_views, n_masks))
        prob[:, self._full] = 1.0
        within = [prob]
        for _ in range(self.config.max_actions):
            nxt = within[-1][nv_b, nb].mean(axis=2)
            nxt[:, self._full] = 1.0
            within.append(nxt)
        starts = self.start_views()
        start_bits = self.view_bits[starts]
        cum = np.stack([w[starts, start_bits] for w in within])  # (K+1, S)
        p_success = cum[-1]
        p_exact = np.diff(cum, axis=0)  # P(T = k), k = 1..K
        ks = np.arange(1, self.config.max_actions + 1)[:, None]
        with np.errstate(invalid='ignore', divide='ignore'):
            mean_len = (p_exact * ks).sum(axis=0) / p_success
        mean_len[p_success <= 0] = np.nan
        return p_success, mean_len
