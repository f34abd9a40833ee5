"""Model selection from the bags alone: the held-out episodes, rolled out on the recorded views.

A seeded fraction of the recorded episodes (or of the scenes) is held out of the replay buffer
(:func:`holdout_split`), and every ``eval_every`` updates the trainer
(:func:`bilinear_aod.train_offline.training.train_offline`) rolls the greedy policy out from
each held-out episode's start view on the *recorded views*: the task's dynamics are known (the
action -> next view table of :func:`bilinear_aod.task.next_views`), and the image and
detection at every (scene, view) any episode of the bags visited are in the bags
(:class:`RecordedViews`, served as an env by :class:`RecordedEnv` to the one episode loop,
:func:`bilinear_aod.evaluate.evaluate`). A rollout succeeds where a recorded detection
identifies the target(s), fails at the action limit, and goes *off the data* where it reaches
a view no episode recorded for that scene. The pessimistic SR (off-data counted as failure;
:data:`BAG_SR`) is what ``best/`` is selected on; the optimistic SR (off-data counted as
success) and the coverage bound the live SR of the same starts from above and say how much of
the score the data could check (:class:`BagSelection`).

The live selection (greedy SR on the seen scenes of a dataset) is an ``eval_callback`` of the
trainer, made by the command line (:mod:`bilinear_aod.cli.train_offline`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from bilinear_aod.envs.baselines import Policy
from bilinear_aod.envs.observation import make_observation, message_observation, observation_shape
from bilinear_aod.episodes import Episode
from bilinear_aod.evaluate import EpisodePlan, EvalResult, evaluate
from bilinear_aod.interfaces.messages import identified_ids
from bilinear_aod.scenes.grid import GRID
from bilinear_aod.task import TaskConfig, next_views
from bilinear_aod.train_offline.errors import HoldoutError, InconsistentBagsError

__all__ = [
    'BAG_SR',
    'HOLDOUT_UNITS',
    'BagSelection',
    'EpisodeKey',
    'RecordedEnv',
    'RecordedViews',
    'holdout_split',
]

BAG_SR = 'select/bag_sr'
"""The bag selection's metric: pessimistic SR of the held-out starts on the recorded views."""

HOLDOUT_UNITS: tuple[str, ...] = ('episode', 'scene')
"""What the held-out fraction is drawn over: recorded episodes, or whole scenes."""


class EpisodeKey(NamedTuple):
    """One trainable episode of the bags, as the held-out split sees it."""

    bag: str
    """The bag it was read from."""
    episode_id: str
    scene_id: str
    policy: str
    """The behaviour policy that played it."""


def holdout_split(
    episodes: Sequence[EpisodeKey], fraction: float, seed: int = 0, by: str = 'episode'
) -> frozenset[EpisodeKey]:
    """The held-out episodes: a seeded draw, independent of the order the bags were read in.

    :param episodes: every trainable episode.
    :param fraction: share held out, strictly between 0 and 1.
    :param seed: seeds the draw.
    :param by: ``episode``: ``round(fraction * n)`` of each behaviour policy's ``n``
        episodes; ``scene``: every episode of ``round(fraction * n)`` of the ``n`` scenes.
    :return: the held-out keys.
    :raises ValueError: for a fraction outside (0, 1) or an unknown ``by``.
    :raises HoldoutError: when the draw would hold out nothing or everything.
    """
    if not 0.0 < fraction < 1.0:
        raise ValueError(f'the held-out fraction must be strictly between 0 and 1, got {fraction}')
    if by not in HOLDOUT_UNITS:
        raise ValueError(f'holdout by must be one of {HOLDOUT_UNITS}, got {by!r}')
    rng = np.random.default_rng(seed)
    ordered = sorted(set(episodes))
    held: set[EpisodeKey] = set()
    if by == 'scene':
        scenes = sorted({e.scene_id for e in ordered})
        k = round(fraction * len(scenes))
        chosen = {scenes[i] for i in rng.permutation(len(scenes))[:k]}
        held = {e for e in ordered if e.scene_id in chosen}
        unit, n_units = 'scenes', len(scenes)
    else:
        for policy in sorted({e.policy for e in ordered}):
            mine = [e for e in ordered if e.policy == policy]
            k = round(fraction * len(mine))
            held.update(mine[i] for i in rng.permutation(len(mine))[:k])
        k, unit, n_units = len(held), 'episodes', len(ordered)
    if not held or len(held) == len(ordered):
        what = 'nothing' if not held else 'everything'
        raise HoldoutError(
            f'holding out {fraction:g} of {n_units} {unit} holds out {what}: choose a fraction '
            f'that leaves both a held-out and a training part, or record more episodes'
        )
    return frozenset(held)


@dataclass
class _RecordedView:
    identified: frozenset[int]
    """Object ids the recorded detection identifies."""
    obs: np.ndarray
    """The image-only observation."""
    image: np.ndarray | None = None
    """MOP2: the full image (its box channels are drawn in source pixels)."""
    detection: Any = None
    """MOP2: the detection (its boxes)."""
    source: str = ''
    """The bag and episode it was first recorded in."""


class RecordedViews:
    """Every (scene, view) the episodes of the bags visited: the partial model of the task.

    :param variant: ``map``, ``mop1`` or ``mop2``.
    :param image_size: observation side.
    :param n_box_channels: MOP2's box channels.
    """

    def __init__(self, variant: str, image_size: int, n_box_channels: int = 0) -> None:
        self.config = TaskConfig(variant=variant)
        self.image_size = image_size
        self.n_box_channels = n_box_channels if variant == 'mop2' else 0
        self._next = next_views(GRID, self.config)
        self._views: dict[tuple[str, int], _RecordedView] = {}

    def add(self, episode: Episode, bag: str | Path = '') -> None:
        """Record the views of one trainable episode read with its images.

        :param episode: the episode.
        :param bag: where it comes from (for error messages).
        :raises InconsistentBagsError: where a move of the episode is not the task's move, or
            a view's detection differs from the one recorded before for that (scene, view).
        """
        where = f'{bag}: episode {episode.episode_id} (scene {episode.scene_id})'
        path = episode.view_indices
        for k, action in enumerate(episode.actions):
            if not 0 <= action < self.config.n_actions or not 0 <= path[k] < GRID.n_views:
                raise InconsistentBagsError(
                    f'{where}: step {k + 1} has action {action} from view {path[k]}, outside '
                    f'the {self.config.variant} task; record the bags with that variant'
                )
            if self._next[path[k], action] != path[k + 1]:
                raise InconsistentBagsError(
                    f'{where}: action {action} at view {path[k]} led to view {path[k + 1]}, '
                    f'the task moves to {self._next[path[k], action]}; the bag was recorded '
                    'with another grid or action table than this task'
                )
        for view in episode.views:
            if view.image is None or view.detection is None:
                raise ValueError(f'{where} was read without images or detections')
            ids = identified_ids(view.detection)
            key = (episode.scene_id, view.view_index)
            known = self._views.get(key)
            if known is not None:
                if known.identified != ids:
                    raise InconsistentBagsError(
                        f'{where}: view {view.view_index} identifies objects {sorted(ids)}, '
                        f'{known.source} recorded {sorted(known.identified)} there; the bags '
                        'come from different datasets or detector settings: train on bags of '
                        'one dataset'
                    )
                continue
            mop2 = bool(self.n_box_channels)
            self._views[key] = _RecordedView(
                ids,
                make_observation(view.image, self.image_size),
                view.image if mop2 else None,
                view.detection if mop2 else None,
                f'{bag}: episode {episode.episode_id}',
            )

    def __len__(self) -> int:
        return len(self._views)

    def move(self, view: int, action: int) -> int:
        """The view an action leads to (the task's action table)."""
        return int(self._next[view, action])

    def has(self, scene_id: str, view: int) -> bool:
        """Whether some episode recorded this view of this scene."""
        return (scene_id, int(view)) in self._views

    def scene_ids(self) -> list[str]:
        """Scenes with recorded views, sorted."""
        return sorted({sid for sid, _ in self._views})

    def coverage(self) -> dict[str, int]:
        """Recorded views per scene (of ``GRID.n_views``)."""
        counts: dict[str, int] = {}
        for sid, _ in self._views:
            counts[sid] = counts.get(sid, 0) + 1
        return dict(sorted(counts.items()))

    def found_at(self, scene_id: str, view: int, targets: Sequence[int]) -> int:
        """Bit mask of the targets the recorded detection at a view identifies."""
        ids = self._views[(scene_id, int(view))].identified
        return sum(1 << i for i, t in enumerate(targets) if int(t) in ids)

    def observation(
        self, scene_id: str, view: int, targets: Sequence[int] = (), found: int = 0
    ) -> np.ndarray:
        """The observation at a recorded view, as the env makes it (a fresh array)."""
        rec = self._views[(scene_id, int(view))]
        if not self.n_box_channels:
            return rec.obs.copy()
        assert rec.image is not None
        return message_observation(
            rec.image, self.image_size, rec.detection, targets, found, self.n_box_channels
        )


class RecordedEnv:
    """The AOD task played on recorded views only, with the env's ``reset``/``step`` contract.

    Moves follow the task's action table; a move to a view no episode recorded for the scene
    ends the episode as a failure with ``info['off_data']`` true (its observation is zeros,
    never acted on). Rewards and the action limit are the task's (:class:`TaskConfig`).

    :param views: the recorded views.
    """

    def __init__(self, views: RecordedViews) -> None:
        self.views = views
        self.config = views.config
        self.scene_ids = views.scene_ids()
        self._scene = ''
        self._targets: tuple[int, ...] = ()
        self._view = 0
        self._found = 0
        self._steps = 0
        self._full = 0

    def _info(self, off_data: bool = False) -> dict[str, Any]:
        return {
            'scene_id': self._scene,
            'view_index': self._view,
            'targets': list(self._targets),
            'identified': [bool(self._found >> i & 1) for i in range(len(self._targets))],
            'step': self._steps,
            'off_data': off_data,
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode at a recorded view.

        :param seed: unused (the episode is given).
        :param options: ``scene_id``, ``start_view`` and ``targets``, all required.
        :return: observation and info.
        :raises ValueError: for a start view that was not recorded, or where the targets are
            already identified.
        """
        del seed
        opts = options or {}
        sid, start, targets = str(opts['scene_id']), int(opts['start_view']), opts['targets']
        if not self.views.has(sid, start):
            raise ValueError(f'scene {sid}: view {start} was not recorded; start elsewhere')
        self._scene, self._view, self._steps = sid, start, 0
        self._targets = tuple(int(t) for t in targets)
        self._full = (1 << len(self._targets)) - 1
        self._found = self.views.found_at(sid, start, self._targets)
        if self._found == self._full:
            raise ValueError(f'scene {sid}: the targets are already identified at view {start}')
        return self._observation(), self._info()

    def _observation(self) -> np.ndarray:
        return self.views.observation(self._scene, self._view, self._targets, self._found)

    def step(
        self, action: int | np.integer
    ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move the camera on the recorded views.

        :param action: action id.
        :return: observation, reward, terminated (success), truncated (action limit, or off
            the data), info.
        """
        cfg = self.config
        a = int(action)
        if not 0 <= a < cfg.n_actions:
            raise ValueError(f'action {action!r} is outside 0..{cfg.n_actions - 1}')
        self._view = self.views.move(self._view, a)
        self._steps += 1
        if not self.views.has(self._scene, self._view):
            info = self._info(off_data=True)
            info['success'] = False
            obs = np.zeros(observation_shape(self.views.image_size, self.views.n_box_channels))
            return obs.astype(np.uint8), cfg.reward_failure, False, True, info
        self._found |= self.views.found_at(self._scene, self._view, self._targets)
        success = self._found == self._full
        truncated = not success and self._steps >= cfg.max_actions
        reward = (
            cfg.reward_success if success else cfg.reward_failure if truncated else cfg.reward_step
        )
        info = self._info()
        if success or truncated:
            info['success'] = success
        return self._observation(), float(reward), success, truncated, info


@dataclass
class BagSelection:
    """Scores a policy from the held-out episodes' start views on the recorded views."""

    env: RecordedEnv
    plans: list[EpisodePlan]
    """One episode per distinct held-out (scene, targets, start view)."""
    held_out: frozenset[EpisodeKey]
    """The held-out episodes."""
    by: str = 'episode'
    """What was held out (:data:`HOLDOUT_UNITS`)."""

    @classmethod
    def build(
        cls,
        views: RecordedViews,
        plans: Sequence[EpisodePlan],
        held_out: frozenset[EpisodeKey],
        by: str = 'episode',
    ) -> BagSelection:
        """The selection of the held-out episodes' starts that have something to score.

        :param views: the recorded views of every trainable episode.
        :param plans: one episode per distinct held-out (scene, targets, start view).
        :param held_out: the held-out episodes.
        :param by: what was held out (:data:`HOLDOUT_UNITS`).
        :return: the selection.
        :raises HoldoutError: when every held-out episode starts where its targets are
            already identified.
        """
        # a start where the targets are already identified has nothing to score (an episode
        # recorded with start_views='all'); the env refuses it as AODEnv does
        starts = [
            p
            for p in plans
            if views.found_at(p.scene_id, p.start_view, p.targets) != (1 << len(p.targets)) - 1
        ]
        if not starts:
            raise HoldoutError(
                'every held-out episode starts where its targets are already identified: '
                'nothing to select on; record episodes that start unidentified'
            )
        return cls(RecordedEnv(views), starts, held_out, by)

    def rollouts(self, policy: Policy) -> tuple[EvalResult, list[bool]]:
        """Roll the policy out from every held-out start.

        :param policy: the policy.
        :return: the episodes (through :func:`evaluate`) and, per episode, whether it went
            off the recorded views.
        """
        env: Any = self.env  # the env contract of evaluate(), on the recorded views
        result = evaluate(env, policy, split='held-out', plans=self.plans)
        off = [
            not e.success and not self.env.views.has(e.scene_id, e.views[-1])
            for e in result.episodes
        ]
        return result, off

    def score(self, policy: Policy) -> dict[str, float]:
        """The bag-only figures of a policy.

        :param policy: the policy.
        :return: :data:`BAG_SR` (off-data counted as failure), ``select/bag_sr_optimistic``
            (off-data counted as success: with the pessimistic one, bounds of the live SR of
            these starts), ``select/bag_coverage`` (share of rollouts that stayed on the
            recorded views), ``select/bag_off_data`` (how many did not) and
            ``select/bag_apl`` (mean actions of the successes; NaN without any).
        """
        result, off = self.rollouts(policy)
        n = result.n
        wins = sum(e.success for e in result.episodes)
        n_off = sum(off)
        return {
            BAG_SR: wins / n,
            'select/bag_sr_optimistic': (wins + n_off) / n,
            'select/bag_coverage': (n - n_off) / n,
            'select/bag_off_data': float(n_off),
            'select/bag_apl': float('nan') if result.apl is None else result.apl,
        }

    def describe(self) -> dict[str, Any]:
        """The split, JSON-ready: what was held out and how much of the grid the bags cover."""
        coverage = self.env.views.coverage()
        return {
            'by': self.by,
            'episodes': len(self.held_out),
            'scenes': sorted({e.scene_id for e in self.held_out}),
            'starts': len(self.plans),
            'recorded_views': len(self.env.views),
            'views_per_scene': coverage,
            'grid_views': GRID.n_views,
        }
