"""Online DQN training on any Gymnasium environment with ``uint8`` image observations.

:func:`train` runs episodes with a :class:`~bilinear_aod.agents.dqn.DQNAgent` (one update every
``train_every`` steps once the buffer is warm, target sync every ``target_update_episodes``),
writes one row of metrics per episode to ``episodes.csv`` and TensorBoard, checkpoints the run
folder every ``checkpoint_every`` episodes and at the end, calls an evaluation callback every
``eval_every`` episodes, and resumes from the run folder's checkpoint with ``resume=True``.

Episode ``k`` (0-based) resets the environment with a seed derived from ``(env_seed, k)``, so a
run is reproducible and a resumed run sees the same episodes as an uninterrupted one.

Metrics: TensorBoard tags and CSV columns, one value per episode, TensorBoard step = the number
of episodes done (the paper plots against episodes; ``charts/global_step`` gives the steps):

``charts/episodic_return``
    Sum of the episode's rewards.
``charts/episodic_length``
    Steps in the episode.
``charts/success``
    1 if the episode succeeded, else 0: ``info['success']`` (or ``info['is_success']``) at the
    last step when the env provides it, else whether the episode ended by ``terminated``.
``charts/epsilon``
    Exploration rate used during the episode.
``charts/beta``
    Importance-sampling exponent of prioritized replay during the episode.
``charts/global_step``
    Environment steps so far.
``charts/updates``
    Gradient updates so far.
``charts/target_syncs``
    Target-network syncs so far.
``charts/sps``
    Environment steps per second since this call of :func:`train` started (updates included).
``losses/td_loss``
    Mean over the episode's updates of the (importance-weighted) TD loss; empty when none ran.
``losses/q_values``
    Mean over the episode's updates of the mean ``Q(s, a)`` of the sampled transitions.
``losses/td_abs``
    Mean over the episode's updates of the mean ``|TD error|``.
``losses/grad_norm``
    Mean over the episode's updates of the gradient norm before clipping.
``eval/*``
    Whatever the evaluation callback returns (:func:`make_greedy_eval`: ``eval/success_rate``,
    ``eval/episodic_return``, ``eval/episodic_length``), written to TensorBoard and
    ``eval.csv``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping
import csv
from dataclasses import asdict, dataclass, field, fields, replace
import logging
import math
import os
from pathlib import Path
import time
from typing import Any
import warnings

import gymnasium as gym
import numpy as np
import torch
from tqdm.auto import tqdm

from bilinear_aod.agents.checkpoint import (
    CHECKPOINT_FILE,
    CheckpointMismatchError,
    load_agent,
    save_checkpoint,
)
from bilinear_aod.agents.dqn import DQNAgent, DQNConfig
from bilinear_aod.compute import resolve_compute
from bilinear_aod.nets import QNetConfig

__all__ = [
    'EPISODE_METRICS',
    'BEST_DIR',
    'EVAL_CSV',
    'EPISODES_CSV',
    'EvalCallback',
    'RolloutStats',
    'TrainConfig',
    'TrainResult',
    'env_spaces',
    'episode_seed',
    'greedy_rollouts',
    'make_greedy_eval',
    'train',
]

_LOG = logging.getLogger(__name__)

EPISODES_CSV = 'episodes.csv'
"""Per-episode metrics file in the run folder."""
EVAL_CSV = 'eval.csv'
"""Evaluation metrics file in the run folder."""
BEST_DIR = 'best'
"""Sub-folder holding the best checkpoint by :attr:`TrainConfig.keep_best`."""

EPISODE_METRICS: tuple[str, ...] = (
    'charts/episodic_return',
    'charts/episodic_length',
    'charts/success',
    'charts/epsilon',
    'charts/beta',
    'charts/global_step',
    'charts/updates',
    'charts/target_syncs',
    'charts/sps',
    'losses/td_loss',
    'losses/q_values',
    'losses/td_abs',
    'losses/grad_norm',
)
"""Metric names of every episode, in CSV column order (after ``episode``)."""

_UPDATE_METRICS = ('losses/td_loss', 'losses/q_values', 'losses/td_abs', 'losses/grad_norm')

EvalCallback = Callable[[DQNAgent, int], Mapping[str, float] | None]
"""Called as ``callback(agent, episodes_done)``; returns metrics to log (names like
``eval/success_rate``) or ``None``. It must not change the agent."""


@dataclass(frozen=True)
class TrainConfig:
    """Settings of a training run (the DQN's own settings are in :class:`DQNConfig`)."""

    episodes: int = 20_000
    """Total episodes of the run, counting those before a resume (paper: 20,000 for the
    10 x 10 Grid World, 40,000 for 20 x 20; not given for AOD)."""
    eval_every: int | None = None
    """Call the evaluation callback every this many episodes; ``None``: never."""
    checkpoint_every: int | None = 100
    """Checkpoint every this many episodes (and always at the end); ``None``: at the end only."""
    save_replay: bool = False
    """Also save the replay buffer with each checkpoint, so that a resume continues exactly
    (about 120 MB for 10,000 64 x 64 RGB frames)."""
    max_episode_steps: int | None = None
    """Truncate episodes at this many steps; ``None``: the environment's own limit only."""
    env_seed: int | None = None
    """Base of the per-episode reset seeds; ``None``: ``DQNConfig.seed``."""
    tensorboard: bool = True
    """Write TensorBoard event files."""
    tensorboard_dir: str | None = None
    """Where to write them; ``None``: ``<run folder>/tb``."""
    progress: bool = True
    """Show a tqdm progress bar."""
    torch_threads: int | None = None
    """Set torch's intra-op thread count for the run (process-wide); ``None``: leave it."""
    keep_best: str | None = None
    """An evaluation metric (e.g. ``eval/success_rate``): whenever it beats its best value so
    far, the agent is also saved to ``<run folder>/best/`` (a run folder of its own, with the
    episode and value in its config's ``extra.best``). ``None``: no best copy. Select on
    seen-scene evaluations, not on the unseen scenes a result is reported on."""

    def __post_init__(self) -> None:
        """Check the settings.

        :raises ValueError: for non-positive counts.
        """
        if self.episodes < 0:
            raise ValueError(f'episodes must be non-negative, got {self.episodes}')
        for name in ('eval_every', 'checkpoint_every', 'max_episode_steps', 'torch_threads'):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f'{name} must be None or at least 1, got {value}')
        if self.env_seed is not None and self.env_seed < 0:
            raise ValueError(f'env_seed must be non-negative, got {self.env_seed}')


@dataclass
class TrainResult:
    """What :func:`train` returns."""

    run_dir: Path
    """The run folder."""
    agent: DQNAgent
    """The trained agent."""
    episodes: int
    """Episodes done in total (including those before a resume)."""
    resumed: bool
    """Whether the run continued from a checkpoint."""
    history: list[dict[str, float]] = field(default_factory=list)
    """The rows written during this call, ``episode`` plus :data:`EPISODE_METRICS`."""


@dataclass(frozen=True)
class RolloutStats:
    """Summary of greedy episodes."""

    episodes: int
    """Number of episodes run."""
    success_rate: float
    """Fraction of successful episodes."""
    mean_return: float
    """Mean episodic return."""
    mean_length: float
    """Mean episode length in steps."""


def episode_seed(base: int, episode: int) -> int:
    """The reset seed of an episode.

    :param base: the run's environment seed.
    :param episode: 0-based episode index.
    :return: a seed in ``[0, 2**31)``.
    """
    return int(np.random.SeedSequence([base, episode]).generate_state(1)[0] >> 1)


def env_spaces(env: gym.Env) -> tuple[tuple[int, int, int], int]:
    """Observation shape and action count of an environment we can train on.

    :param env: the environment.
    :return: ``((C, H, W), n_actions)``.
    :raises ValueError: unless observations are a ``uint8`` ``Box`` of rank 3 and actions
        ``Discrete``.
    """
    obs_space, act_space = env.observation_space, env.action_space
    if not (
        isinstance(obs_space, gym.spaces.Box)
        and obs_space.dtype == np.uint8
        and len(obs_space.shape) == 3
    ):
        raise ValueError(
            f'observations must be a uint8 Box of shape (C, H, W), got {obs_space}; '
            'images are channel-first uint8 in this project'
        )
    if not isinstance(act_space, gym.spaces.Discrete):
        raise ValueError(f'actions must be Discrete, got {act_space}')
    c, h, w = obs_space.shape
    return (int(c), int(h), int(w)), int(act_space.n)


def _episode_success(info: Mapping[str, Any], terminated: bool) -> bool:
    for key in ('success', 'is_success'):
        if key in info:
            return bool(info[key])
    return bool(terminated)


def greedy_rollouts(
    policy: Callable[[np.ndarray], int],
    env: gym.Env,
    episodes: int,
    seed: int = 0,
    max_episode_steps: int | None = None,
) -> RolloutStats:
    """Run a deterministic policy for some episodes and summarise them.

    :param policy: maps an observation to an action (e.g. ``GreedyPolicy.act``).
    :param env: the environment (reset with seeds :func:`episode_seed` ``(seed, k)``).
    :param episodes: number of episodes, at least 1.
    :param seed: base of the reset seeds.
    :param max_episode_steps: truncate episodes at this many steps (``None``: env's limit).
    :return: the summary.
    """
    if episodes < 1:
        raise ValueError(f'episodes must be at least 1, got {episodes}')
    successes, returns, lengths = 0, 0.0, 0
    for k in range(episodes):
        obs, info = env.reset(seed=episode_seed(seed, k))
        terminated = truncated = False
        steps = 0
        while not (terminated or truncated):
            obs, reward, terminated, truncated, info = env.step(policy(obs))
            returns += float(reward)
            steps += 1
            if max_episode_steps is not None and steps >= max_episode_steps:
                truncated = True
        successes += _episode_success(info, terminated)
        lengths += steps
    return RolloutStats(episodes, successes / episodes, returns / episodes, lengths / episodes)


def make_greedy_eval(
    env: gym.Env | Callable[[], gym.Env],
    episodes: int = 20,
    seed: int = 1_000_003,
    max_episode_steps: int | None = None,
) -> EvalCallback:
    """An evaluation callback that runs the agent's greedy policy on its own environment.

    :param env: an environment or a function that makes one (made once, on first use); use a
        separate instance from the training env, e.g. unseen scenes.
    :param episodes: episodes per evaluation.
    :param seed: base of the evaluation reset seeds (the same episodes every time).
    :param max_episode_steps: truncate episodes at this many steps.
    :return: a callback returning ``eval/success_rate``, ``eval/episodic_return`` and
        ``eval/episodic_length``. It uses no random numbers of the agent.
    """
    holder: dict[str, gym.Env] = {}

    def callback(agent: DQNAgent, episodes_done: int) -> dict[str, float]:
        if 'env' not in holder:
            holder['env'] = env if isinstance(env, gym.Env) else env()
        stats = greedy_rollouts(
            agent.greedy_policy().act, holder['env'], episodes, seed, max_episode_steps
        )
        return {
            'eval/success_rate': stats.success_rate,
            'eval/episodic_return': stats.mean_return,
            'eval/episodic_length': stats.mean_length,
        }

    return callback


def _resolve_dqn(dqn: DQNConfig, episodes: int) -> DQNConfig:
    if dqn.per_beta_anneal_episodes is None:
        return replace(dqn, per_beta_anneal_episodes=episodes)
    return dqn


def _check_resume_configs(
    path: Path,
    saved: DQNConfig,
    saved_net: QNetConfig,
    dqn: DQNConfig | None,
    net: QNetConfig | None,
) -> None:
    if net is not None and net != saved_net:
        raise CheckpointMismatchError(path, 'net', net.to_dict(), saved_net.to_dict())
    if dqn is None:
        return
    if dqn.per_beta_anneal_episodes is None:
        dqn = replace(dqn, per_beta_anneal_episodes=saved.per_beta_anneal_episodes)
    for f in fields(DQNConfig):
        mine, theirs = getattr(dqn, f.name), getattr(saved, f.name)
        if mine != theirs:
            raise CheckpointMismatchError(path, f'dqn.{f.name}', mine, theirs)


def _mean(values: list[float]) -> float:
    return float(np.mean(values)) if values else math.nan


class _CsvLog:
    """Append-only CSV of metric rows; on resume, rows past the checkpoint are dropped."""

    def __init__(self, path: Path, columns: list[str], keep_until: int | None) -> None:
        self.path = path
        self.columns = columns
        if keep_until is not None and path.is_file():
            with path.open(newline='', encoding='utf-8') as f:
                rows = list(csv.DictReader(f))
            kept = [r for r in rows if int(r['episode']) <= keep_until]
            if len(kept) < len(rows):
                warnings.warn(
                    f'{path}: dropping {len(rows) - len(kept)} rows logged after the '
                    f'checkpoint (episode {keep_until}); they are run again',
                    stacklevel=3,
                )
            self._rewrite(kept)
        else:
            self._rewrite([])
        self._file = path.open('a', newline='', encoding='utf-8')
        self._writer = csv.DictWriter(self._file, fieldnames=self.columns, extrasaction='ignore')

    def _rewrite(self, rows: list[dict[str, str]]) -> None:
        tmp = self.path.with_suffix('.csv.tmp')
        with tmp.open('w', newline='', encoding='utf-8') as f:
            writer = csv.DictWriter(f, fieldnames=self.columns, extrasaction='ignore')
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, self.path)

    def write(self, row: Mapping[str, float]) -> None:
        self._writer.writerow({k: ('' if _isnan(v) else v) for k, v in row.items()})
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def _previous_best(run_dir: Path, metric: str | None) -> float:
    """The best value a resumed run had reached (``-inf`` when there is no best copy)."""
    if metric is None or not (run_dir / BEST_DIR / CHECKPOINT_FILE).is_file():
        return -math.inf
    from bilinear_aod.agents.checkpoint import read_run_config

    best = read_run_config(run_dir / BEST_DIR).extra.get('best', {})
    return float(best.get(metric, -math.inf))


def _isnan(value: object) -> bool:
    return isinstance(value, float) and math.isnan(value)


def train(
    env: gym.Env | Callable[[], gym.Env],
    out_dir: str | os.PathLike[str],
    *,
    task: str,
    dqn: DQNConfig | None = None,
    net: QNetConfig | None = None,
    config: TrainConfig | None = None,
    eval_callback: EvalCallback | None = None,
    resume: bool = False,
    device: str | torch.device = 'cpu',
    precision: str = 'fp32',
) -> TrainResult:
    """Train a DQN agent online and keep its run folder up to date.

    :param env: the training environment, or a function that makes it (then it is closed at
        the end). Observations ``uint8`` ``(C, H, W)``, ``Discrete`` actions.
    :param out_dir: the run folder: ``checkpoint.pt``, ``config.json``, ``episodes.csv``,
        ``eval.csv``, ``tb/``.
    :param task: name of the task, recorded in the config and checked on resume and load.
    :param dqn: DQN settings (default :class:`DQNConfig`); ``per_beta_anneal_episodes=None``
        becomes ``config.episodes``. On resume, ``None`` means the saved settings, and given
        settings must equal them.
    :param net: network options (default :class:`QNetConfig`); on resume, ``None`` means the
        saved options, and given options must equal them.
    :param config: run settings (default :class:`TrainConfig`).
    :param eval_callback: called every ``config.eval_every`` episodes (see
        :func:`make_greedy_eval`).
    :param resume: continue from the checkpoint in ``out_dir`` (counters, schedules, weights,
        optimizer; the replay buffer too if it was saved). Without one, start a new run.
    :param device: where the networks run: ``auto``, ``cpu``, ``cuda``, ``cuda:N`` (see
        :func:`bilinear_aod.compute.resolve_device`).
    :param precision: ``fp32``, ``bf16`` or ``auto`` (see :mod:`bilinear_aod.compute`). The
        choice and its reason are logged and recorded in the config as ``extra.compute``.
    :return: the result, with the agent.
    :raises ValueError: for an unsuitable environment, or when ``out_dir`` already holds a run
        and ``resume`` is false (nothing is overwritten).
    :raises CheckpointError: when the checkpoint to resume does not fit the task, environment
        or settings.
    :raises ComputeError: for a device or precision this machine cannot provide.
    """
    compute = resolve_compute(device, precision)
    _LOG.info('%s', compute.describe())
    device = compute.torch_device
    cfg = config or TrainConfig()
    run_dir = Path(out_dir)
    ckpt = run_dir / CHECKPOINT_FILE
    if ckpt.exists() and not resume:
        raise ValueError(
            f'{run_dir} already holds a run ({CHECKPOINT_FILE}); pass resume=True to continue '
            'it or choose another folder'
        )
    owns_env = not isinstance(env, gym.Env)
    environment = env if isinstance(env, gym.Env) else env()
    writer = None
    csv_log = eval_log = None
    try:
        obs_shape, n_actions = env_spaces(environment)
        resumed = resume and ckpt.exists()
        if resumed:
            agent, saved = load_agent(
                run_dir,
                task=task,
                obs_shape=obs_shape,
                n_actions=n_actions,
                device=device,
                precision=compute.precision,
            )
            _check_resume_configs(ckpt, saved.dqn, saved.net, dqn, net)
        else:
            dqn_cfg = _resolve_dqn(dqn or DQNConfig(), cfg.episodes)
            agent = DQNAgent(
                dqn_cfg,
                net or QNetConfig(),
                obs_shape,
                n_actions,
                device=device,
                precision=compute.precision,
            )
        if cfg.torch_threads is not None:
            torch.set_num_threads(cfg.torch_threads)
        run_dir.mkdir(parents=True, exist_ok=True)
        start = agent.episodes
        keep = start if resumed else None
        csv_log = _CsvLog(run_dir / EPISODES_CSV, ['episode', *EPISODE_METRICS], keep)
        if cfg.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            tb_dir = cfg.tensorboard_dir or str(run_dir / 'tb')
            writer = SummaryWriter(tb_dir, purge_step=start + 1 if resumed else None)
        extra = {'train': asdict(cfg), 'compute': compute.to_dict()}
        env_seed = agent.config.seed if cfg.env_seed is None else cfg.env_seed
        result = TrainResult(run_dir=run_dir, agent=agent, episodes=start, resumed=resumed)
        recent: deque[tuple[float, float]] = deque(maxlen=100)
        best_value = _previous_best(run_dir, cfg.keep_best) if resumed else -math.inf
        t0, steps0 = time.perf_counter(), agent.steps
        bar = tqdm(
            total=cfg.episodes, initial=start, disable=not cfg.progress, unit='ep', desc=task
        )
        try:
            for episode in range(start, cfg.episodes):
                epsilon, beta = agent.epsilon, agent.beta
                obs, info = environment.reset(seed=episode_seed(env_seed, episode))
                ep_return, length = 0.0, 0
                update_metrics: dict[str, list[float]] = {k: [] for k in _UPDATE_METRICS}
                terminated = truncated = False
                while not (terminated or truncated):
                    action = agent.act(obs, epsilon)
                    next_obs, reward, terminated, truncated, info = environment.step(action)
                    length += 1
                    if cfg.max_episode_steps is not None and length >= cfg.max_episode_steps:
                        truncated = True
                    metrics = agent.observe(obs, action, reward, next_obs, terminated, truncated)
                    for k in _UPDATE_METRICS:
                        if k in metrics:
                            update_metrics[k].append(metrics[k])
                    ep_return += float(reward)
                    obs = next_obs
                agent.end_episode()
                success = float(_episode_success(info, bool(terminated)))
                elapsed = max(time.perf_counter() - t0, 1e-9)
                row: dict[str, float] = {
                    'episode': agent.episodes,
                    'charts/episodic_return': ep_return,
                    'charts/episodic_length': length,
                    'charts/success': success,
                    'charts/epsilon': epsilon,
                    'charts/beta': beta,
                    'charts/global_step': agent.steps,
                    'charts/updates': agent.updates,
                    'charts/target_syncs': agent.target_syncs,
                    'charts/sps': (agent.steps - steps0) / elapsed,
                    **{k: _mean(v) for k, v in update_metrics.items()},
                }
                csv_log.write(row)
                if writer is not None:
                    for k in EPISODE_METRICS:
                        if not _isnan(row[k]):
                            writer.add_scalar(k, row[k], agent.episodes)
                result.history.append(row)
                result.episodes = agent.episodes
                recent.append((ep_return, success))
                bar.update(1)
                if cfg.progress and agent.episodes % 10 == 0:
                    bar.set_postfix(
                        ret=f'{np.mean([r for r, _ in recent]):.2f}',
                        sr=f'{np.mean([s for _, s in recent]):.2f}',
                        eps=f'{epsilon:.2f}',
                    )
                if cfg.checkpoint_every and agent.episodes % cfg.checkpoint_every == 0:
                    save_checkpoint(
                        run_dir, agent, task=task, extra=extra, include_replay=cfg.save_replay
                    )
                if eval_callback and cfg.eval_every and agent.episodes % cfg.eval_every == 0:
                    eval_metrics = dict(eval_callback(agent, agent.episodes) or {})
                    if eval_metrics:
                        if eval_log is None:
                            columns = ['episode', *sorted(eval_metrics)]
                            eval_log = _CsvLog(run_dir / EVAL_CSV, columns, keep)
                        eval_log.write({'episode': agent.episodes, **eval_metrics})
                        value = eval_metrics.get(cfg.keep_best) if cfg.keep_best else None
                        if value is not None and value > best_value:
                            best_value = float(value)
                            best = {'episode': agent.episodes, cfg.keep_best: best_value}
                            save_checkpoint(
                                run_dir / BEST_DIR, agent, task=task, extra={**extra, 'best': best}
                            )
                        if writer is not None:
                            for k, v in eval_metrics.items():
                                writer.add_scalar(k, v, agent.episodes)
        except KeyboardInterrupt:
            save_checkpoint(run_dir, agent, task=task, extra=extra, include_replay=cfg.save_replay)
            raise
        finally:
            bar.close()
        save_checkpoint(run_dir, agent, task=task, extra=extra, include_replay=cfg.save_replay)
        return result
    finally:
        if writer is not None:
            writer.close()
        for log in (csv_log, eval_log):
            if log is not None:
                log.close()
        if owns_env:
            environment.close()
