"""Success rate (SR) and average path length (APL) of a policy over every start view.

Evaluation runs one greedy episode from every start view (every view where the targets are
not yet identified) of every scene of a split, so its figures have no sampling noise from
the choice of episodes. SR is the fraction of successful episodes. The paper does not define
APL; we report ``apl``, the mean number of actions of the successful episodes (what the
AOD literature usually tabulates), and ``apl_all``, the mean over all episodes with failures
counted at the action limit.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
import hashlib
from typing import Any

import numpy as np
from tqdm import tqdm

from bilinear_aod.envs.aod import AODEnv
from bilinear_aod.envs.baselines import Policy

__all__ = ['EpisodeRecord', 'EvalResult', 'episode_seed', 'evaluate', 'markdown_table']


@dataclass(frozen=True)
class EpisodeRecord:
    """One evaluation episode."""

    scene_id: str
    """Scene."""
    start_view: int
    """Start view index."""
    targets: tuple[int, ...]
    """Target object ids."""
    success: bool
    """Whether every target was identified within the action limit."""
    path_length: int
    """Actions taken."""
    views: tuple[int, ...]
    """Views visited, the start view first."""
    actions: tuple[int, ...]
    """Actions taken."""


@dataclass
class EvalResult:
    """Every episode of an evaluation, and the figures pooled over them."""

    policy: str
    """Policy name."""
    split: str
    """Split evaluated."""
    variant: str
    """Task variant."""
    episodes: list[EpisodeRecord] = field(default_factory=list)
    """The episodes, by scene then start view."""

    @property
    def n(self) -> int:
        """Number of episodes."""
        return len(self.episodes)

    @property
    def sr(self) -> float:
        """Success rate."""
        return (
            float(np.mean([e.success for e in self.episodes])) if self.episodes else float('nan')
        )

    @property
    def apl(self) -> float:
        """Mean path length of the successful episodes."""
        lengths = [e.path_length for e in self.episodes if e.success]
        return float(np.mean(lengths)) if lengths else float('nan')

    @property
    def apl_all(self) -> float:
        """Mean path length of all episodes (failures at the action limit)."""
        return (
            float(np.mean([e.path_length for e in self.episodes]))
            if self.episodes
            else float('nan')
        )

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
            out['episode_records'] = [asdict(e) for e in self.episodes]
        return out


def episode_seed(seed: int, scene_id: str, start_view: int) -> int:
    """A seed per (evaluation seed, scene, start view), independent of evaluation order.

    :param seed: evaluation seed.
    :param scene_id: scene.
    :param start_view: start view.
    :return: a 63-bit seed.
    """
    digest = hashlib.blake2b(f'{seed}/{scene_id}/{start_view}'.encode(), digest_size=8).digest()
    return int.from_bytes(digest, 'little') >> 1


def evaluate(
    env: AODEnv,
    policy: Policy,
    split: str = '',
    seed: int = 0,
    scene_ids: Iterable[str] | None = None,
    progress: bool = False,
    on_episode: Callable[[EpisodeRecord], None] | None = None,
    start_stride: int = 1,
) -> EvalResult:
    """Run one episode from every start view of every scene of the env.

    :param env: the env (its scenes are the split).
    :param policy: the policy.
    :param split: split name for the report.
    :param seed: seeds the policy per episode (random policy, epsilon).
    :param scene_ids: a subset of the env's scenes.
    :param progress: show a progress bar.
    :param on_episode: called after each episode.
    :param start_stride: use every ``start_stride``-th start view of each scene (1: all).
    :return: the result.
    """
    if start_stride < 1:
        raise ValueError(f'start_stride must be >= 1, got {start_stride}')
    ids = list(scene_ids) if scene_ids is not None else env.scene_ids
    jobs = [(sid, int(v)) for sid in ids for v in env.task(sid).start_views()[::start_stride]]
    result = EvalResult(getattr(policy, 'name', type(policy).__name__), split, env.config.variant)
    for sid, start in tqdm(
        jobs, desc=f'evaluate {result.policy}', disable=not progress, unit='ep'
    ):
        obs, info = env.reset(options={'scene_id': sid, 'start_view': start})
        policy.reset(episode_seed(seed, sid, start))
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
        rec = EpisodeRecord(
            sid,
            start,
            tuple(info['targets']),
            bool(success),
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
            f'| {r.policy} | {r.variant} | {r.split} | {r.n} | {r.sr:.1%} | {r.apl:.2f} '
            f'| {r.apl_all:.2f} |'
        )
    return '\n'.join(lines)
