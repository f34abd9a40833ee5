"""Success rate (SR) and average path length (APL) of a policy over every start view.

Evaluation runs one greedy episode from every start view (every view where the targets are
not yet identified) of every scene of a split, so its figures have no sampling noise from
the choice of episodes. SR is the fraction of successful episodes. The paper does not define
APL; we report ``apl``, the mean number of actions of the successful episodes (what the
AOD literature usually tabulates), and ``apl_all``, the mean over all episodes with failures
counted at the action limit.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
import hashlib
from typing import Any

import numpy as np
from tqdm import tqdm

from bilinear_aod.envs.aod import AODEnv
from bilinear_aod.envs.baselines import Policy
from bilinear_aod.outcome import EpisodeOutcome, Outcome
from bilinear_aod.task import SceneTask

__all__ = [
    'EpisodePlan',
    'EvalResult',
    'Rates',
    'evaluate',
    'markdown_table',
    'rates',
    'start_plans',
    'start_seed',
]


@dataclass(frozen=True)
class Rates:
    """SR and APL of a set of episodes that ended with success or failure.

    Every figure is ``None`` where there is no episode to take it over (never NaN, so that the
    JSON stays JSON).
    """

    n: int
    """Episodes counted."""
    sr: float | None
    """Success rate."""
    apl: float | None
    """Mean path length of the successful episodes."""
    apl_all: float | None
    """Mean path length of all episodes (failures at their full length)."""


def rates(episodes: Iterable[tuple[bool, int]]) -> Rates:
    """SR and APL over episodes, the one place they are computed.

    :param episodes: ``(success, path_length)`` per counted episode.
    :return: the figures.
    """
    pairs = [(bool(ok), int(n)) for ok, n in episodes]
    wins = [n for ok, n in pairs if ok]
    return Rates(
        n=len(pairs),
        sr=float(np.mean([ok for ok, _ in pairs])) if pairs else None,
        apl=float(np.mean(wins)) if wins else None,
        apl_all=float(np.mean([n for _, n in pairs])) if pairs else None,
    )


def start_seed(seed: int, scene_id: str, start_view: int) -> int:
    """A seed per (evaluation seed, scene, start view), independent of evaluation order.

    :param seed: evaluation seed.
    :param scene_id: scene.
    :param start_view: start view.
    :return: a 63-bit seed.
    """
    digest = hashlib.blake2b(f'{seed}/{scene_id}/{start_view}'.encode(), digest_size=8).digest()
    return int.from_bytes(digest, 'little') >> 1


@dataclass(frozen=True)
class EpisodePlan:
    """One episode of a schedule: where it starts and how its policy is seeded."""

    scene_id: str
    targets: tuple[int, ...]
    start_view: int
    seed: int
    """Seeds the policy for this episode (:func:`start_seed`)."""


def start_plans(tasks: Iterable[SceneTask], seed: int, start_stride: int = 1) -> list[EpisodePlan]:
    """The start-view schedule: one episode from every start view of every scene, in order.

    Evaluation and the policy node's ``all_starts`` schedule both run it.

    :param tasks: the scenes' tasks (targets included), in running order.
    :param seed: the evaluation seed (:func:`start_seed` seeds each episode from it).
    :param start_stride: use every ``start_stride``-th start view of each scene (1: all).
    :return: the plans; none for a scene without start views.
    :raises ValueError: for a stride below 1.
    """
    if start_stride < 1:
        raise ValueError(f'start_stride must be >= 1, got {start_stride}')
    return [
        EpisodePlan(
            task.scene.scene_id,
            task.targets,
            int(v),
            start_seed(seed, task.scene.scene_id, int(v)),
        )
        for task in tasks
        for v in task.start_views()[::start_stride]
    ]


@dataclass
class EvalResult:
    """Every episode of an evaluation, and the figures pooled over them."""

    policy: str
    """Policy name."""
    split: str
    """Split evaluated."""
    variant: str
    """Task variant."""
    episodes: list[EpisodeOutcome] = field(default_factory=list)
    """The episodes, by scene then start view."""

    @property
    def n(self) -> int:
        """Number of episodes."""
        return len(self.episodes)

    @property
    def rates(self) -> Rates:
        """SR and APL over the episodes."""
        return rates((e.success, e.path_length) for e in self.episodes)

    @property
    def sr(self) -> float | None:
        """Success rate (``None`` without episodes)."""
        return self.rates.sr

    @property
    def apl(self) -> float | None:
        """Mean path length of the successful episodes (``None`` without any)."""
        return self.rates.apl

    @property
    def apl_all(self) -> float | None:
        """Mean path length of all episodes, failures at the action limit."""
        return self.rates.apl_all

    def per_scene(self) -> dict[str, dict[str, float]]:
        """SR and APL per scene."""
        out: dict[str, dict[str, float]] = {}
        for sid in sorted({e.scene_id for e in self.episodes}):
            sub = EvalResult(
                self.policy,
                self.split,
                self.variant,
                [e for e in self.episodes if e.scene_id == sid],
            )
            out[sid] = {'n': sub.n, 'sr': sub.sr, 'apl': sub.apl}
        return out

    def summary(self) -> dict[str, Any]:
        """Pooled figures, JSON-ready."""
        return {
            'policy': self.policy,
            'split': self.split,
            'variant': self.variant,
            'episodes': self.n,
            'sr': self.sr,
            'apl': self.apl,
            'apl_all': self.apl_all,
        }

    def as_dict(self, episodes: bool = False) -> dict[str, Any]:
        """Summary, per-scene figures and optionally every episode, JSON-ready."""
        out = {**self.summary(), 'per_scene': self.per_scene()}
        if episodes:
            out['episode_records'] = [e.as_dict() for e in self.episodes]
        return out


def evaluate(
    env: AODEnv,
    policy: Policy,
    split: str = '',
    seed: int = 0,
    scene_ids: Iterable[str] | None = None,
    progress: bool = False,
    on_episode: Callable[[EpisodeOutcome], None] | None = None,
    start_stride: int = 1,
    plans: Sequence[EpisodePlan] | None = None,
) -> EvalResult:
    """Run one episode from every start view of every scene of the env.

    :param env: the env (its scenes are the split); any env with its ``reset(options=...)``
        and ``step`` contract serves with ``plans`` given (the recorded views of the offline
        trainer's bag selection, :class:`bilinear_aod.train_offline.RecordedEnv`).
    :param policy: the policy.
    :param split: split name for the report.
    :param seed: seeds the policy per episode (random policy, epsilon).
    :param scene_ids: a subset of the env's scenes.
    :param progress: show a progress bar.
    :param on_episode: called after each episode.
    :param start_stride: use every ``start_stride``-th start view of each scene (1: all).
    :param plans: run these episodes instead of the start-view schedule (``scene_ids``,
        ``seed`` and ``start_stride`` are then unused).
    :return: the result.
    """
    if plans is None:
        ids = list(scene_ids) if scene_ids is not None else env.scene_ids
        plans = start_plans((env.task(sid) for sid in ids), seed, start_stride)
    result = EvalResult(getattr(policy, 'name', type(policy).__name__), split, env.config.variant)
    for plan in tqdm(plans, desc=f'evaluate {result.policy}', disable=not progress, unit='ep'):
        sid, start = plan.scene_id, plan.start_view
        obs, info = env.reset(
            options={'scene_id': sid, 'start_view': start, 'targets': plan.targets}
        )
        policy.reset(plan.seed)
        views, actions = [start], []
        done = False
        success = False
        while not done:
            a = policy.act(obs, info)
            obs, _r, terminated, truncated, info = env.step(a)
            actions.append(int(a))
            views.append(int(info['view_index']))
            done = terminated or truncated
            success = terminated
        rec = EpisodeOutcome(
            sid,
            start,
            tuple(info['targets']),
            Outcome.SUCCESS if success else Outcome.FAILURE,
            len(actions),
            tuple(views),
            tuple(actions),
        )
        result.episodes.append(rec)
        if on_episode:
            on_episode(rec)
    return result


def markdown_table(results: Iterable[EvalResult]) -> str:
    """A markdown table of SR and APL, one row per result.

    :param results: evaluation results.
    :return: the table.
    """
    lines = [
        '| policy | variant | split | episodes | SR | APL | APL (all) |',
        '|---|---|---|---:|---:|---:|---:|',
    ]
    for r in results:
        lines.append(
            f'| {r.policy} | {r.variant} | {r.split} | {r.n} | {_fmt(r.sr, ".1%")} '
            f'| {_fmt(r.apl, ".2f")} | {_fmt(r.apl_all, ".2f")} |'
        )
    return '\n'.join(lines)


def _fmt(value: float | None, spec: str) -> str:
    return 'n/a' if value is None else format(value, spec)
