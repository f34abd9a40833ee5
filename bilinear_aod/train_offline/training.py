"""Offline DQN: train a Q-network from recorded episode bags only, with no environment.

The transitions (s, a, r, s', done) are rebuilt from each bag's ``/aod/image``,
``/aod/next_view``, ``/aod/episode`` and ``/aod/detection`` by
:func:`bilinear_aod.episodes.iter_transitions`, with observations made by the same
:func:`~bilinear_aod.envs.observation.make_observation` the env and the policy node use.
They fill the replay buffer once; then the agent runs ``updates`` gradient updates on it,
syncing the target network every ``target_sync_updates``. The run folder has the same
checkpoint format as online training (``checkpoint.pt`` + ``config.json``), so ``evaluate``,
the nodes and ``--resume``-free reloading treat both alike.

Every ``eval_every`` updates the policy is scored, and the best copies are kept
(``OfflineConfig.keep_best``): on the held-out episodes of the bags where
``OfflineConfig.holdout`` is set (the split and the rollouts on the recorded views are
:mod:`bilinear_aod.train_offline.selection`), and on whatever ``eval_callback`` returns (the
live selection of the command line).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
import csv
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
import time
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from bilinear_aod.agents.checkpoint import CHECKPOINT_FILE, save_checkpoint
from bilinear_aod.agents.dqn import DQNAgent, DQNConfig
from bilinear_aod.compute import resolve_compute
from bilinear_aod.envs.baselines import QPolicy
from bilinear_aod.envs.observation import make_observation, message_observation, observation_shape
from bilinear_aod.episodes import episode_transitions, iter_episodes
from bilinear_aod.evaluate import EpisodePlan, start_seed
from bilinear_aod.experiments import task_variant
from bilinear_aod.interfaces.messages import identified_mask
from bilinear_aod.nets import QNetConfig
from bilinear_aod.task import TaskConfig
from bilinear_aod.train import BEST_DIR
from bilinear_aod.train_offline.errors import OfflineDataError
from bilinear_aod.train_offline.selection import (
    HOLDOUT_UNITS,
    BagSelection,
    EpisodeKey,
    RecordedViews,
    holdout_split,
)

__all__ = [
    'OfflineConfig',
    'OfflineResult',
    'bag_observation_fn',
    'train_offline',
]

OFFLINE_CSV = 'offline.csv'
"""Per-logging-period metrics of an offline run."""


@dataclass(frozen=True)
class OfflineConfig:
    """Settings of an offline run (the DQN's own settings are in :class:`DQNConfig`)."""

    updates: int = 20_000
    """Gradient updates on the fixed dataset."""
    target_sync_updates: int = 500
    """Copy the online network into the target network every this many updates."""
    log_every: int = 100
    """Write a row of metrics every this many updates."""
    image_size: int = 64
    """Observation side the images are resized to (paper: 64)."""
    policies: tuple[str, ...] | None = None
    """Only episodes of these behaviour policies; ``None``: every trainable episode."""
    progress: bool = True
    """Show a progress bar."""
    keep_best: str | Mapping[str, str] | None = None
    """A metric of the evaluation (e.g. ``sr_seen`` from the callback, or
    :data:`~bilinear_aod.train_offline.selection.BAG_SR`): whenever it beats its best value so
    far, the agent is also saved to ``<run folder>/best/`` (a run folder of its own, with the
    update count and value in its config's ``extra.best``), as online training does. A mapping
    ``{folder: metric}`` keeps one copy per metric (e.g. ``{'best': BAG_SR, 'best_live':
    'select/sr_seen'}``). ``None``: no best copy. Select on the seen (training) scenes or the
    held-out episodes, never on the unseen scenes a result is reported on."""
    holdout: float = 0.0
    """Fraction of the trainable episodes held out of the replay buffer for the bag selection
    (e.g. 0.2); 0: none held out, no bag selection."""
    holdout_by: str = 'episode'
    """``episode``: hold out that fraction of each behaviour policy's episodes; ``scene``:
    hold out every episode of that fraction of the scenes (a score on scenes the network never
    trained on, at the cost of their transitions)."""
    holdout_seed: int = 0
    """Seeds the draw of the held-out episodes or scenes."""
    namespace: str | None = None
    """Graph namespace the bags were recorded in (``None``: the one each bag holds)."""

    def __post_init__(self) -> None:
        for name in ('updates', 'target_sync_updates', 'log_every', 'image_size'):
            if getattr(self, name) < 1:
                raise ValueError(f'{name} must be at least 1, got {getattr(self, name)}')
        if self.holdout and not 0.0 < self.holdout < 1.0:
            raise ValueError(
                f'holdout must be a fraction strictly between 0 and 1 (or 0 for none), '
                f'got {self.holdout}'
            )
        if self.holdout_by not in HOLDOUT_UNITS:
            raise ValueError(f'holdout_by must be one of {HOLDOUT_UNITS}, got {self.holdout_by!r}')

    @property
    def best_copies(self) -> dict[str, str]:
        """``{folder: metric}`` of the best copies kept (``keep_best`` spelled out)."""
        if self.keep_best is None:
            return {}
        if isinstance(self.keep_best, str):
            return {BEST_DIR: self.keep_best}
        return dict(self.keep_best)


@dataclass
class OfflineResult:
    """What :func:`train_offline` returns."""

    run_dir: Path
    agent: DQNAgent
    transitions: int
    """Transitions loaded."""
    episodes_by_policy: dict[str, int]
    """Trainable episodes loaded per behaviour policy."""
    history: list[dict[str, float]]
    best: dict[str, float] | None = None
    """The update count and metric value of the copy in ``best/`` (``keep_best``)."""
    bests: dict[str, dict[str, float]] = field(default_factory=dict)
    """Every best copy kept: folder -> its update count and metric value."""
    holdout: dict[str, Any] | None = None
    """The held-out split (:meth:`BagSelection.describe`), where ``holdout`` is set."""


def bag_observation_fn(
    variant: str, image_size: int, n_box_channels: int = 0
) -> Callable[[np.ndarray, Any, Any], np.ndarray]:
    """The observation function for rebuilt episodes, matching the env's observations.

    :param variant: ``map``, ``mop1`` or ``mop2``.
    :param image_size: observation side.
    :param n_box_channels: MOP2's box channels (the env's ``n_targets``).
    :return: ``(image, detection, episode) -> obs``.
    """

    n_box = n_box_channels if variant == 'mop2' else 0

    def fn(image: np.ndarray, detection: Any, episode: Any) -> np.ndarray:
        if not n_box:
            return make_observation(image, image_size)
        # The targets found so far: every view of the episode up to this one.
        k = next(i for i, v in enumerate(episode.views) if v.detection is detection)
        found = 0
        for view in episode.views[: k + 1]:
            if view.detection is not None:
                found |= identified_mask(view.detection, episode.target_ids)
        return message_observation(image, image_size, detection, episode.target_ids, found, n_box)

    return fn


def train_offline(
    bags: Sequence[str | Path],
    out_dir: str | Path,
    *,
    task: str,
    net: QNetConfig,
    dqn: DQNConfig | None = None,
    config: OfflineConfig | None = None,
    eval_callback: Callable[[DQNAgent, int], Mapping[str, float] | None] | None = None,
    eval_every: int | None = None,
    device: str = 'cpu',
    precision: str = 'fp32',
) -> OfflineResult:
    """Train from bags.

    :param bags: episode bags (folders or ``.mcap`` files).
    :param out_dir: the run folder (must not hold a run).
    :param task: ``aod-map``, ``aod-mop1`` or ``aod-mop2``.
    :param net: network options.
    :param dqn: DQN settings (the replay capacity grows to hold every transition).
    :param config: offline settings.
    :param eval_callback: ``callback(agent, updates_done)`` returning metrics to log.
    :param eval_every: call it every this many updates.
    :param device: ``auto``, ``cpu``, ``cuda`` or ``cuda:N`` (:mod:`bilinear_aod.compute`).
    :param precision: ``fp32``, ``bf16`` or ``auto``; recorded as ``extra.compute``.
    :return: the result.
    :raises OfflineDataError: when the bags hold no trainable episode, or actions that do not
        fit the task's action space.
    :raises ValueError: when ``out_dir`` already holds a run.
    """
    compute = resolve_compute(device, precision)
    cfg = config or OfflineConfig()
    run_dir = Path(out_dir)
    if (run_dir / CHECKPOINT_FILE).exists():
        raise ValueError(f'{run_dir} already holds a run; choose another folder')
    if cfg.holdout and not eval_every:
        raise ValueError('a held-out split (holdout) is scored every eval_every updates: set it')
    variant = task_variant(task)
    tcfg = TaskConfig(variant=variant)
    n_box = tcfg.n_targets if variant == 'mop2' else 0
    obs_shape = observation_shape(cfg.image_size, n_box)
    obs_fn = bag_observation_fn(variant, cfg.image_size, n_box)
    keys = _trainable_episodes(bags, cfg.policies, cfg.namespace)
    if not keys:
        raise OfflineDataError(
            f'no trainable episode in {", ".join(str(b) for b in bags)}; record some with '
            'bilinear-aod collect'
        )
    held = (
        holdout_split(keys, cfg.holdout, cfg.holdout_seed, cfg.holdout_by)
        if cfg.holdout
        else frozenset()
    )
    views = RecordedViews(variant, cfg.image_size, n_box) if held else None
    transitions = []
    plans: dict[tuple[str, tuple[int, ...], int], EpisodePlan] = {}
    by_policy: dict[str, int] = {}
    for bag in bags:
        for ep in iter_episodes(bag, namespace=cfg.namespace):
            if not ep.trainable:
                continue
            if views is not None:
                views.add(ep, bag)
            key = EpisodeKey(str(bag), ep.episode_id, ep.scene_id, ep.policy)
            if cfg.policies is not None and ep.policy not in cfg.policies:
                continue
            if key in held:
                start = ep.views[0].view_index
                plans.setdefault(
                    (ep.scene_id, ep.target_ids, start),
                    EpisodePlan(
                        ep.scene_id, ep.target_ids, start, start_seed(0, ep.scene_id, start)
                    ),
                )
                continue
            bad = [a for a in ep.actions if not 0 <= a < tcfg.n_actions]
            if bad:
                raise OfflineDataError(
                    f'{bag}: episode {ep.episode_id} has action {bad[0]}, outside the '
                    f'{tcfg.n_actions} actions of {task}; record the bag with that variant'
                )
            transitions.extend(episode_transitions(ep, obs_fn))
            by_policy[ep.policy] = by_policy.get(ep.policy, 0) + 1
    selection = (
        BagSelection.build(views, list(plans.values()), held, cfg.holdout_by)
        if views is not None
        else None
    )
    base = dqn or DQNConfig.for_task('aod')
    dqn_cfg = replace(
        base,
        buffer_size=max(base.buffer_size, len(transitions)),
        learning_starts=0,
        per_beta_anneal_episodes=None,
    )
    agent = DQNAgent(
        dqn_cfg,
        net,
        obs_shape,
        tcfg.n_actions,
        compute.torch_device,
        precision=compute.precision,
    )
    for tr in transitions:
        done = tr.terminated or (tr.truncated and not dqn_cfg.bootstrap_on_truncation)
        agent.replay.add(tr.obs, tr.action, tr.reward, tr.next_obs, done)
    run_dir.mkdir(parents=True, exist_ok=True)
    history: list[dict[str, float]] = []
    window: list[dict[str, float]] = []
    t0 = time.perf_counter()
    extra = {
        'offline': {
            **asdict(cfg),
            'bags': [str(b) for b in bags],
            'transitions': len(transitions),
            'episodes_by_policy': by_policy,
            'selection': cfg.best_copies,
            'holdout_split': selection.describe() if selection is not None else None,
        },
        'compute': compute.to_dict(),
    }
    copies = cfg.best_copies
    bests: dict[str, dict[str, float]] = {}
    with (run_dir / OFFLINE_CSV).open('w', newline='') as fh:
        writer: csv.DictWriter | None = None
        for u in tqdm(range(1, cfg.updates + 1), desc=f'offline {task}', disable=not cfg.progress):
            window.append(agent.update())
            if u % cfg.target_sync_updates == 0:
                agent.sync_target()
            if u % cfg.log_every == 0 or u == cfg.updates:
                row = {'updates': float(u), 'seconds': time.perf_counter() - t0}
                for key in window[0]:
                    row[key] = float(np.mean([w[key] for w in window if key in w]))
                window = []
                if eval_every and (u % eval_every == 0 or u == cfg.updates):
                    metrics: dict[str, float] = {}
                    if selection is not None:
                        metrics.update(selection.score(QPolicy(agent.greedy_policy())))
                    if eval_callback is not None:
                        metrics.update(eval_callback(agent, u) or {})
                    row.update(metrics)
                    for folder, metric in copies.items():
                        value = metrics.get(metric)
                        if value is None or (folder in bests and value <= bests[folder][metric]):
                            continue
                        bests[folder] = {'updates': float(u), metric: float(value)}
                        info = {'best': {**bests[folder], 'metric': metric, 'folder': folder}}
                        save_checkpoint(
                            run_dir / folder, agent, task=task, extra={**extra, **info}
                        )
                if writer is None:
                    writer = csv.DictWriter(fh, fieldnames=list(row), extrasaction='ignore')
                    writer.writeheader()
                writer.writerow(row)
                fh.flush()
                history.append(row)
    save_checkpoint(run_dir, agent, task=task, extra=extra)
    return OfflineResult(
        run_dir,
        agent,
        len(transitions),
        by_policy,
        history,
        bests.get(BEST_DIR),
        bests,
        selection.describe() if selection is not None else None,
    )


def _trainable_episodes(
    bags: Sequence[str | Path], policies: tuple[str, ...] | None, namespace: str | None
) -> list[EpisodeKey]:
    return [
        EpisodeKey(str(bag), ep.episode_id, ep.scene_id, ep.policy)
        for bag in bags
        for ep in iter_episodes(bag, images=False, namespace=namespace)
        if ep.trainable and (policies is None or ep.policy in policies)
    ]
