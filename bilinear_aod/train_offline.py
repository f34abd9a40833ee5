"""Offline DQN: train a Q-network from recorded episode bags only, with no environment.

The transitions (s, a, r, s', done) are rebuilt from each bag's ``/aod/image``,
``/aod/next_view``, ``/aod/episode`` and ``/aod/detection`` by
:func:`bilinear_aod.episodes.iter_transitions`, with observations made by the same
:func:`~bilinear_aod.envs.observation.make_observation` the env and the policy node use.
They fill the replay buffer once; then the agent runs ``updates`` gradient updates on it,
syncing the target network every ``target_sync_updates``. The run folder has the same
checkpoint format as online training (``checkpoint.pt`` + ``config.json``), so ``evaluate``,
the nodes and ``--resume``-free reloading treat both alike.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
import csv
from dataclasses import asdict, dataclass, replace
from pathlib import Path
import time
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from bilinear_aod.agents.checkpoint import CHECKPOINT_FILE, save_checkpoint
from bilinear_aod.agents.dqn import DQNAgent, DQNConfig
from bilinear_aod.compute import resolve_compute
from bilinear_aod.envs.observation import make_observation, message_observation, observation_shape
from bilinear_aod.episodes import iter_episodes, iter_transitions
from bilinear_aod.errors import BilinearAodError
from bilinear_aod.experiments import task_variant
from bilinear_aod.interfaces.messages import identified_mask
from bilinear_aod.nets import QNetConfig
from bilinear_aod.task import TaskConfig
from bilinear_aod.train import BEST_DIR

__all__ = [
    'OfflineConfig',
    'OfflineDataError',
    'OfflineResult',
    'bag_observation_fn',
    'train_offline',
]

OFFLINE_CSV = 'offline.csv'
"""Per-logging-period metrics of an offline run."""


class OfflineDataError(BilinearAodError):
    """The bags hold no usable transitions for the task."""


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
    keep_best: str | None = None
    """A metric of the evaluation callback (e.g. ``sr_seen``): whenever it beats its best
    value so far, the agent is also saved to ``<run folder>/best/`` (a run folder of its own,
    with the update count and value in its config's ``extra.best``), as online training does.
    ``None``: no best copy. Select on the seen (training) scenes, never on the unseen scenes a
    result is reported on."""

    def __post_init__(self) -> None:
        for name in ('updates', 'target_sync_updates', 'log_every', 'image_size'):
            if getattr(self, name) < 1:
                raise ValueError(f'{name} must be at least 1, got {getattr(self, name)}')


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
    variant = task_variant(task)
    tcfg = TaskConfig(variant=variant)
    n_box = tcfg.n_targets if variant == 'mop2' else 0
    obs_shape = observation_shape(cfg.image_size, n_box)
    obs_fn = bag_observation_fn(variant, cfg.image_size, n_box)
    transitions = []
    episodes: dict[str, set[str]] = {}
    for bag in bags:
        for tr in iter_transitions(bag, obs_fn, policies=cfg.policies):
            if not 0 <= tr.action < tcfg.n_actions:
                raise OfflineDataError(
                    f'{bag}: episode {tr.episode_id} has action {tr.action}, outside the '
                    f'{tcfg.n_actions} actions of {task}; record the bag with that variant'
                )
            transitions.append(tr)
            episodes.setdefault(str(bag), set()).add(tr.episode_id)
    if not transitions:
        raise OfflineDataError(
            f'no trainable episode in {", ".join(str(b) for b in bags)}; record some with '
            'bilinear-aod collect'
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
    by_policy = _episodes_by_policy(bags, cfg.policies)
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
        },
        'compute': compute.to_dict(),
    }
    best: dict[str, float] | None = None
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
                if (
                    eval_callback is not None
                    and eval_every
                    and (u % eval_every == 0 or u == cfg.updates)
                ):
                    metrics = dict(eval_callback(agent, u) or {})
                    row.update(metrics)
                    value = metrics.get(cfg.keep_best) if cfg.keep_best else None
                    if value is not None and (best is None or value > best[cfg.keep_best]):
                        best = {'updates': float(u), cfg.keep_best: float(value)}
                        save_checkpoint(
                            run_dir / BEST_DIR, agent, task=task, extra={**extra, 'best': best}
                        )
                if writer is None:
                    writer = csv.DictWriter(fh, fieldnames=list(row), extrasaction='ignore')
                    writer.writeheader()
                writer.writerow(row)
                fh.flush()
                history.append(row)
    save_checkpoint(run_dir, agent, task=task, extra=extra)
    return OfflineResult(run_dir, agent, len(transitions), by_policy, history, best)


def _episodes_by_policy(
    bags: Sequence[str | Path], policies: tuple[str, ...] | None
) -> dict[str, int]:
    counts: dict[str, int] = {}
    for bag in bags:
        for ep in iter_episodes(bag, images=False):
            if ep.trainable and (policies is None or ep.policy in policies):
                counts[ep.policy] = counts.get(ep.policy, 0) + 1
    return counts
