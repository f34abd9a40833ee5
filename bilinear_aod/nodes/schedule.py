"""The policy's start-view schedule: which episodes it runs, in which order.

``all_starts`` is :func:`bilinear_aod.evaluate.start_plans`, the schedule evaluation runs (one
episode from every start view of every scene, each seeded by
:func:`~bilinear_aod.evaluate.start_seed`); ``random`` draws ``episodes`` (scene, start view)
pairs from a seeded generator.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np

from bilinear_aod.evaluate import EpisodePlan, start_plans, start_seed
from bilinear_aod.scenes.dataset import Dataset
from bilinear_aod.task import SceneTask, TaskConfig

__all__ = ['SCHEDULES', 'ScheduleSettings', 'make_schedule']

SCHEDULES = ('all_starts', 'random')
"""Episode schedules: every start view of every scene in order, or seeded random draws."""


class ScheduleSettings(Protocol):
    """What a schedule is made from (the policy's parameters have these fields)."""

    @property
    def split(self) -> str:
        """``seen``, ``unseen`` or ``all``."""

    @property
    def scenes(self) -> str:
        """Comma-separated scene ids to restrict the split to; empty: the whole split."""

    @property
    def schedule(self) -> str:
        """One of :data:`SCHEDULES`."""

    @property
    def episodes(self) -> int:
        """``random``: how many; ``all_starts``: only the first this many (0: all)."""

    @property
    def seed(self) -> int:
        """Seeds the random schedule and each episode."""


def make_schedule(
    params: ScheduleSettings,
    dataset: Dataset,
    config: TaskConfig,
    task: Callable[..., SceneTask],
) -> list[EpisodePlan]:
    """The episodes a policy node runs.

    :param params: its parameters (split, scenes, schedule, episodes, seed).
    :param dataset: the dataset.
    :param config: the task settings.
    :param task: ``task(scene_id, targets) -> SceneTask`` (cached by the caller).
    :return: the plans, in running order.
    :raises ValueError: for scenes outside the split, or a split without start views.
    """
    ids = dataset.scene_ids if params.split == 'all' else list(dataset.splits[params.split])
    if params.scenes:
        wanted = [s.strip() for s in params.scenes.split(',') if s.strip()]
        outside = [s for s in wanted if s not in ids]
        if outside:
            raise ValueError(f'scenes {outside} are not in split {params.split!r}: {ids}')
        ids = wanted
    tasks = {sid: task(sid, config.episode_targets(dataset.targets(sid))) for sid in ids}
    ids = [sid for sid in ids if tasks[sid].start_views().size]
    if not ids:
        raise ValueError(f'split {params.split!r} has no scene with a start view')
    if params.schedule == 'all_starts':
        plans = start_plans((tasks[sid] for sid in ids), params.seed)
        return plans[: params.episodes] if params.episodes else plans
    rng = np.random.default_rng(params.seed)
    plans = []
    for _ in range(params.episodes):
        sid = ids[int(rng.integers(len(ids)))]
        views = tasks[sid].start_views()
        v = int(views[int(rng.integers(views.size))])
        plans.append(EpisodePlan(sid, tasks[sid].targets, v, start_seed(params.seed, sid, v)))
    return plans
