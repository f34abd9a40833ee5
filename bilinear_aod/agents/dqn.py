"""Deep Q-learning with a target network, epsilon-greedy exploration and (prioritized) replay.

The algorithm of the paper (sec. 2.2 and 3): a dueling Q-network (linear or bilinear, from
:mod:`bilinear_aod.nets`), prioritized experience replay, one Adam update of a mini-batch of 64
after each environment step, the mean squared TD error as the loss, and a target network copied
from the online one every 400 (AOD) or 100 (Grid World) episodes. These are
:class:`DQNConfig`'s defaults and the ``paper`` budget's; the ``small`` and ``tiny`` budgets
(:data:`bilinear_aod.experiments.BUDGETS`) use smaller batches, one update every 4 steps,
shorter target periods, double DQN and the Huber loss. The TD target is eq. 8::

    y = r + gamma * (1 - done) * max_a' Q_target(s', a')

with ``double_dqn=True`` taking the ``argmax`` from the online network instead (van Hasselt et
al.). ``done`` is 1 at a terminal step and, by default, also when an episode is cut at its step
limit (``bootstrap_on_truncation=False``): the paper gives the failure reward -1 at that last
step and ends the episode there.

The agent owns its random generators, all derived from ``DQNConfig.seed``: the network's
initial weights, exploration and replay sampling are the same for the same seed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import copy
from dataclasses import asdict, dataclass, fields
import json
import math
from typing import Any, Literal, get_args

import numpy as np
import torch
from torch import nn
import torch.nn.functional as F

from bilinear_aod.agents.inference import Backend, QFunction, make_q_function
from bilinear_aod.agents.replay import ReplayBuffer, make_replay
from bilinear_aod.agents.schedules import LinearSchedule
from bilinear_aod.compute import autocast
from bilinear_aod.nets import DuelingQNet, QNetConfig, build_qnet
from bilinear_aod.scenes.grid import DIRECTIONS, mirrored_actions

__all__ = [
    'TASK_TARGET_UPDATE_EPISODES',
    'DQNAgent',
    'DQNConfig',
    'GreedyPolicy',
    'LossKind',
]

LossKind = Literal['mse', 'huber']
"""TD loss: squared error (the paper) or Huber."""

TASK_TARGET_UPDATE_EPISODES: dict[str, int] = {'aod': 400, 'gridworld': 100}
"""The paper's target-network period, in episodes, per task family (sec. 3)."""


@dataclass(frozen=True)
class DQNConfig:
    """DQN hyperparameters; defaults are the paper's (sec. 3) where it gives them.

    Fields marked "not in the paper" are our choices; see ``docs/paper-departures.md``.
    """

    gamma: float = 0.99
    """Discount factor (paper: 0.99)."""
    lr: float = 1e-3
    """Adam learning rate (paper: 0.001)."""
    batch_size: int = 64
    """Mini-batch size (paper: 64)."""
    buffer_size: int = 10_000
    """Replay capacity in transitions (paper: 10,000)."""
    target_update_episodes: int = 400
    """Copy the online network into the target network every this many episodes (paper: 400
    for AOD, 100 for Grid World; :meth:`for_task` sets it by task). Ignored when
    ``target_update_steps`` is set."""
    target_update_steps: int | None = None
    """``None`` (the paper): the target network is synced by episodes. An integer: sync it every
    this many environment steps instead, whatever the episodes' lengths (not in the paper; the
    ``small`` Grid World budget, whose episodes run from 300 steps while exploring to 22 once
    solved, so that a period of episodes would hold thirteen times more updates early than
    late)."""
    prioritized: bool = True
    """Prioritized experience replay (paper: yes, Schaul et al.); ``False``: uniform."""
    per_alpha: float = 0.6
    """Priority exponent (Schaul et al.'s proportional variant; not in the paper)."""
    per_beta0: float = 0.4
    """Initial importance-sampling exponent (Schaul et al.; not in the paper)."""
    per_beta_anneal_episodes: int | None = None
    """Episodes over which beta rises linearly from ``per_beta0`` to 1. ``None``: over the
    whole run (:func:`bilinear_aod.train.train` sets it to the run's episode count); an agent
    built directly with ``None`` keeps beta at ``per_beta0``."""
    per_eps: float = 1e-6
    """Added to ``|TD error|`` so that every transition keeps a positive priority."""
    epsilon_start: float = 1.0
    """Exploration rate of the first episode (epsilon-greedy; value not in the paper)."""
    epsilon_end: float = 0.05
    """Final exploration rate (not in the paper)."""
    epsilon_decay_episodes: int = 1000
    """Episodes over which epsilon falls linearly to ``epsilon_end`` (not in the paper). The
    budgets override it: 5,000 (``paper``), 600 AOD / 250 Grid World (``small``), 100
    (``tiny``); this default serves only a config built without a budget."""
    loss: LossKind = 'mse'
    """``'mse'``: mean squared TD error (the paper); ``'huber'``: Huber loss (the ``small`` and
    ``tiny`` budgets)."""
    huber_delta: float = 1.0
    """Threshold of the Huber loss (``loss='huber'`` only)."""
    double_dqn: bool = False
    """Choose the next action with the online network, value it with the target (a departure
    from the paper's eq. 8; the ``small`` and ``tiny`` budgets)."""
    grad_clip_norm: float | None = None
    """Clip the gradient's global L2 norm to this value; ``None``: no clipping (the paper)."""
    learning_starts: int = 1000
    """Updates start once the buffer holds this many transitions (and a full batch); not in
    the paper. The ``paper`` budget keeps this default; ``small`` sets 300, ``tiny`` 100. A run
    resumed without its replay buffer fills it again first."""
    train_every: int = 1
    """One update every this many environment steps (paper: after each step)."""
    bootstrap_on_truncation: bool = False
    """``False`` (the paper): an episode cut at its step limit is terminal, no bootstrap from
    its last observation. ``True``: bootstrap there, treating the cut as a time limit only."""
    mirror_augment: bool = False
    """Augmentation (not in the paper): each sampled transition is, with probability 1/2,
    replaced by its mirror image: both observations flipped left-right and the action's left
    and right swapped (:func:`bilinear_aod.scenes.grid.mirrored_actions`). A mirrored AOD
    scene is a scene of the same kind, so the agent sees twice the arrangements and has to
    read the direction from the image. For image-only observations on the view grid's
    action space (AOD MAP and MOP1), not Grid World."""
    seed: int = 0
    """Seed of the network's initial weights, exploration and replay sampling."""

    def __post_init__(self) -> None:
        """Check the settings.

        :raises ValueError: for impossible values.
        """
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f'gamma must be in [0, 1], got {self.gamma}')
        for name in ('lr', 'huber_delta', 'per_eps'):
            if not getattr(self, name) > 0:
                raise ValueError(f'{name} must be positive, got {getattr(self, name)}')
        for name in ('batch_size', 'buffer_size', 'target_update_episodes', 'train_every'):
            if getattr(self, name) < 1:
                raise ValueError(f'{name} must be at least 1, got {getattr(self, name)}')
        for name in ('learning_starts', 'epsilon_decay_episodes'):
            if getattr(self, name) < 0:
                raise ValueError(f'{name} must be non-negative, got {getattr(self, name)}')
        for name in ('per_alpha', 'per_beta0', 'epsilon_start', 'epsilon_end'):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f'{name} must be in [0, 1], got {getattr(self, name)}')
        if self.target_update_steps is not None and self.target_update_steps < 1:
            raise ValueError(
                f'target_update_steps must be None or at least 1, got {self.target_update_steps}'
            )
        if self.per_beta_anneal_episodes is not None and self.per_beta_anneal_episodes < 0:
            raise ValueError('per_beta_anneal_episodes must be None or non-negative')
        if self.loss not in get_args(LossKind):
            raise ValueError(f"loss must be 'mse' or 'huber', got {self.loss!r}")
        if self.grad_clip_norm is not None and not self.grad_clip_norm > 0:
            raise ValueError(f'grad_clip_norm must be None or positive, got {self.grad_clip_norm}')
        if self.batch_size > self.buffer_size:
            raise ValueError(
                f'batch_size {self.batch_size} exceeds the replay capacity {self.buffer_size}'
            )

    @classmethod
    def for_task(cls, task: str, **overrides: Any) -> DQNConfig:
        """The paper's settings for a task family, with overrides.

        :param task: ``'aod'`` or ``'gridworld'``.
        :param overrides: other fields.
        :return: the config, with ``target_update_episodes`` from
            :data:`TASK_TARGET_UPDATE_EPISODES` unless overridden.
        :raises ValueError: for an unknown task family.
        """
        if task not in TASK_TARGET_UPDATE_EPISODES:
            known = ', '.join(sorted(TASK_TARGET_UPDATE_EPISODES))
            raise ValueError(f'unknown task family {task!r}; known: {known}')
        values: dict[str, Any] = {'target_update_episodes': TASK_TARGET_UPDATE_EPISODES[task]}
        values.update(overrides)
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        """The settings as JSON-ready values.

        :return: one entry per field.
        """
        return asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> DQNConfig:
        """Build a config from :meth:`to_dict` output.

        :param data: field values; missing fields take their defaults.
        :return: the config.
        :raises ValueError: for unknown fields or invalid values.
        """
        unknown = sorted(set(data) - {f.name for f in fields(cls)})
        if unknown:
            raise ValueError(f'unknown DQN settings: {", ".join(unknown)}')
        return cls(**dict(data))


def _obs_batch(obs: np.ndarray, obs_shape: tuple[int, ...], device: torch.device) -> torch.Tensor:
    arr = np.asarray(obs)
    if arr.shape != obs_shape or arr.dtype != np.uint8:
        raise ValueError(
            f'expected one uint8 observation of shape {obs_shape}, got {arr.dtype} {arr.shape}'
        )
    return torch.from_numpy(np.ascontiguousarray(arr)).to(device).unsqueeze(0)


class GreedyPolicy:
    """Acts greedily with a Q-network: ``act(obs) = argmax_a Q(obs, a)``, batch 1.

    Used by evaluation and the policy node; get one from
    :func:`bilinear_aod.agents.checkpoint.load_policy` (``backend='auto'`` for the fast
    path) or :meth:`DQNAgent.greedy_policy` (eager, sharing the learning network).

    :param net: the Q-network (its train/eval mode is left as it is). With ``'eager'`` it is
        shared, not copied; a fast backend copies its weights when the policy is made.
    :param device: where it runs.
    :param backend: ``'eager'`` (plain PyTorch), ``'auto'`` or ``'onnxruntime'``; see
        :func:`bilinear_aod.agents.inference.make_q_function`.
    :param precision: ``fp32`` or ``bf16`` (eager forward passes under bf16 autocast).
    :raises InferenceBackendError: for ``backend='onnxruntime'`` where it cannot run.
    """

    def __init__(
        self,
        net: DuelingQNet,
        device: str | torch.device = 'cpu',
        backend: Backend = 'eager',
        precision: str = 'fp32',
    ) -> None:
        self.device = torch.device(device)
        self.net = net.to(self.device)
        self.obs_shape = net.obs_shape
        self.n_actions = net.n_actions
        self.precision = precision
        self.q_function: QFunction = make_q_function(
            self.net, backend, self.device, precision=precision
        )
        self.backend: str = self.q_function.backend
        """The backend in use (``'onnxruntime'`` or ``'eager'``)."""

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Q-values of one observation.

        :param obs: ``uint8`` ``(C, H, W)``.
        :return: ``float32`` ``[n_actions]``.
        :raises ValueError: for an observation of the wrong shape or dtype.
        """
        if self.backend == 'eager':
            x = _obs_batch(obs, self.obs_shape, self.device)
            with torch.inference_mode(), autocast(self.precision, self.device):
                return self.net(x)[0].float().cpu().numpy()
        arr = np.asarray(obs)
        if arr.shape != self.obs_shape or arr.dtype != np.uint8:
            raise ValueError(
                f'expected one uint8 observation of shape {self.obs_shape}, '
                f'got {arr.dtype} {arr.shape}'
            )
        return self.q_function(arr[None])[0]

    def act(self, obs: np.ndarray) -> int:
        """The greedy action (lowest index among ties).

        :param obs: ``uint8`` ``(C, H, W)``.
        :return: the action.
        """
        return int(np.argmax(self.q_values(obs)))


def _seed_of(seq: np.random.SeedSequence) -> int:
    return int(seq.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))


class DQNAgent:
    """A DQN agent: online and target Q-networks, replay, optimizer, schedules, counters.

    Drive it with :meth:`act`, :meth:`observe` after every step (which stores the transition and
    runs :meth:`update` when due) and :meth:`end_episode` after every episode (which advances
    the schedules and syncs the target network when due).

    :param config: the DQN settings.
    :param net_config: the Q-network options.
    :param obs_shape: ``(C, H, W)`` of the environment's observations.
    :param n_actions: number of discrete actions.
    :param device: where the networks run.
    :param channels_last: keep the networks' conv weights and the mini-batches in the
        channels-last memory layout, which the CPU convolution kernels (oneDNN) run without
        reordering (about 1.1-1.2x faster updates here, ``bench/``); ``False``: the default
        contiguous layout. The numbers are the same up to float rounding.
    :param precision: ``fp32``, or ``bf16``: forward passes (acting, the Q-values and the
        targets of an update) under bf16 autocast; the weights, the loss, the TD targets and
        the optimizer state stay fp32. Resolve ``auto`` with
        :func:`bilinear_aod.compute.resolve_compute` first.
    """

    def __init__(
        self,
        config: DQNConfig,
        net_config: QNetConfig,
        obs_shape: Sequence[int],
        n_actions: int,
        device: str | torch.device = 'cpu',
        *,
        channels_last: bool = True,
        precision: str = 'fp32',
    ) -> None:
        if precision not in ('fp32', 'bf16'):
            raise ValueError(f"precision must be 'fp32' or 'bf16', got {precision!r}")
        self.precision = precision
        """``fp32`` or ``bf16``."""
        self.config = config
        self.net_config = net_config
        self.obs_shape = tuple(int(s) for s in obs_shape)
        self.n_actions = int(n_actions)
        self.device = torch.device(device)
        net_seed, act_seed, replay_seed = np.random.SeedSequence(config.seed).spawn(3)
        # weights from a private torch generator state: the global one is left as it was
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(_seed_of(net_seed))
            online = build_qnet(net_config, self.obs_shape, self.n_actions)
        self.memory_format = torch.channels_last if channels_last else torch.contiguous_format
        """Memory layout of the conv weights and of the mini-batches."""
        self.online: DuelingQNet = online.to(self.device, memory_format=self.memory_format)
        self.target: DuelingQNet = copy.deepcopy(self.online).requires_grad_(False)
        self.optimizer = torch.optim.Adam(self.online.parameters(), lr=config.lr)
        self.rng = np.random.default_rng(act_seed)
        """Exploration generator."""
        self.mirror_perm: torch.Tensor | None = None
        """The action permutation of mirror augmentation (``None``: off)."""
        if config.mirror_augment:
            if self.obs_shape[0] != 3 or self.n_actions % len(DIRECTIONS):
                raise ValueError(
                    'mirror_augment needs RGB observations and view-grid actions (AOD MAP, '
                    f'MOP1), not observations {self.obs_shape} with {self.n_actions} actions'
                )
            self.mirror_perm = torch.from_numpy(mirrored_actions(self.n_actions)).to(self.device)
        self.aug_rng = np.random.default_rng(np.random.SeedSequence(config.seed).spawn(4)[3])
        """Augmentation generator (drawn from only with ``mirror_augment``)."""
        self.replay: ReplayBuffer = make_replay(
            config.prioritized,
            config.buffer_size,
            self.obs_shape,
            alpha=config.per_alpha,
            eps=config.per_eps,
            seed=np.random.default_rng(replay_seed),
        )
        self.epsilon_schedule = LinearSchedule(
            config.epsilon_start, config.epsilon_end, config.epsilon_decay_episodes
        )
        anneal = config.per_beta_anneal_episodes
        self.beta_schedule = (
            LinearSchedule(config.per_beta0, config.per_beta0, 0)
            if anneal is None
            else LinearSchedule(config.per_beta0, 1.0, anneal)
        )
        self.steps = 0
        """Environment steps observed."""
        self.episodes = 0
        """Episodes finished."""
        self.updates = 0
        """Gradient updates done."""
        self.target_syncs = 0
        """Times the target network was synced (the initial copy not counted)."""

    @property
    def epsilon(self) -> float:
        """Exploration rate for the current episode."""
        return self.epsilon_schedule(self.episodes)

    @property
    def beta(self) -> float:
        """Importance-sampling exponent for the current episode (prioritized replay)."""
        return self.beta_schedule(self.episodes)

    @property
    def learning(self) -> bool:
        """Whether the buffer holds enough transitions for updates to run."""
        needed = max(self.config.learning_starts, self.config.batch_size)
        return len(self.replay) >= needed

    def q_values(self, obs: np.ndarray) -> np.ndarray:
        """Online Q-values of one observation.

        :param obs: ``uint8`` ``(C, H, W)``.
        :return: ``float32`` ``[n_actions]``.
        """
        x = _obs_batch(obs, self.obs_shape, self.device)
        with torch.inference_mode(), autocast(self.precision, self.device):
            return self.online(x)[0].float().cpu().numpy()

    def act(self, obs: np.ndarray, epsilon: float | None = None) -> int:
        """Epsilon-greedy action.

        :param obs: ``uint8`` ``(C, H, W)``.
        :param epsilon: exploration rate; ``None``: the schedule's current :attr:`epsilon`.
        :return: the action (greedy ties go to the lowest index).
        :raises ValueError: for an observation of the wrong shape or dtype.
        """
        x = _obs_batch(obs, self.obs_shape, self.device)  # checked even when exploring
        eps = self.epsilon if epsilon is None else float(epsilon)
        if self.rng.random() < eps:
            return int(self.rng.integers(self.n_actions))
        with torch.inference_mode(), autocast(self.precision, self.device):
            return int(self.online(x)[0].float().argmax())

    def greedy_policy(self) -> GreedyPolicy:
        """A greedy policy that shares (does not copy) the online network.

        :return: the policy; it sees later updates.
        """
        return GreedyPolicy(self.online, self.device, backend='eager', precision=self.precision)

    def _sync_due_by_steps(self) -> bool:
        period = self.config.target_update_steps
        return period is not None and self.steps % period == 0

    def observe(
        self,
        obs: np.ndarray,
        action: int,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
    ) -> dict[str, float]:
        """Store a transition, update when due (every ``train_every`` steps once learning) and
        sync the target network when ``target_update_steps`` says so (after that update).

        :param obs: observation the action was taken in.
        :param action: the action.
        :param reward: the reward.
        :param next_obs: the observation after it.
        :param terminated: the environment's ``terminated``.
        :param truncated: the environment's ``truncated`` (step limit); terminal unless
            ``bootstrap_on_truncation``.
        :return: the update's metrics (see :meth:`update`), empty when none ran.
        """
        done = bool(terminated) or (bool(truncated) and not self.config.bootstrap_on_truncation)
        self.replay.add(obs, action, reward, next_obs, done)
        self.steps += 1
        metrics: dict[str, float] = {}
        if self.learning and self.steps % self.config.train_every == 0:
            metrics = self.update()
        if self._sync_due_by_steps():
            self.sync_target()
        return metrics

    def end_episode(self) -> bool:
        """Count a finished episode and sync the target network when its period is reached
        (``target_update_episodes``; never when ``target_update_steps`` is set).

        :return: whether the target network was synced.
        """
        self.episodes += 1
        if self.config.target_update_steps is not None:
            return False
        if self.episodes % self.config.target_update_episodes == 0:
            self.sync_target()
            return True
        return False

    def sync_target(self) -> None:
        """Copy the online network's weights into the target network."""
        self.target.load_state_dict(self.online.state_dict())
        self.target_syncs += 1

    def _as_tensor(self, arr: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(arr).to(self.device)

    def update(self) -> dict[str, float]:
        """One gradient step on a sampled mini-batch; priorities get the new TD errors.

        :return: ``losses/td_loss`` (the weighted loss), ``losses/q_values`` (mean Q of the
            actions taken), ``losses/td_abs`` (mean ``|TD error|``), ``losses/grad_norm``
            (before clipping) and ``charts/beta``.
        :raises ValueError: when the buffer holds no transition.
        """
        cfg = self.config
        beta = self.beta
        batch = self.replay.sample(cfg.batch_size, beta)
        obs = self._as_tensor(batch.obs)
        next_obs = self._as_tensor(batch.next_obs)
        actions = self._as_tensor(batch.actions)
        if self.mirror_perm is not None:
            flip = self._as_tensor(self.aug_rng.random(len(actions)) < 0.5)
            obs = torch.where(flip[:, None, None, None], obs.flip(-1), obs)
            next_obs = torch.where(flip[:, None, None, None], next_obs.flip(-1), next_obs)
            actions = torch.where(flip, self.mirror_perm[actions], actions)
        obs = obs.contiguous(memory_format=self.memory_format)
        next_obs = next_obs.contiguous(memory_format=self.memory_format)
        rewards = self._as_tensor(batch.rewards)
        dones = self._as_tensor(batch.dones)
        weights = self._as_tensor(batch.weights)

        with autocast(self.precision, self.device):
            q_all = self.online(obs)
        q = q_all.float().gather(1, actions.unsqueeze(1)).squeeze(1)
        with torch.no_grad():
            with autocast(self.precision, self.device):
                next_target = self.target(next_obs).float()
                next_online = self.online(next_obs).float() if cfg.double_dqn else None
            if next_online is not None:
                next_actions = next_online.argmax(dim=1, keepdim=True)
                next_q = next_target.gather(1, next_actions).squeeze(1)
            else:
                next_q = next_target.max(dim=1).values
            y = rewards + cfg.gamma * (1.0 - dones) * next_q
        td = y - q
        if cfg.loss == 'mse':
            elementwise = td.pow(2)
        else:
            elementwise = F.huber_loss(q, y, reduction='none', delta=cfg.huber_delta)
        loss = (weights * elementwise).mean()

        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        max_norm = math.inf if cfg.grad_clip_norm is None else cfg.grad_clip_norm
        grad_norm = nn.utils.clip_grad_norm_(self.online.parameters(), max_norm)
        self.optimizer.step()
        td_abs = td.detach().abs()
        self.replay.update_priorities(batch.indices, td_abs.cpu().numpy())
        self.updates += 1
        return {
            'losses/td_loss': float(loss.detach()),
            'losses/q_values': float(q.detach().mean()),
            'losses/td_abs': float(td_abs.mean()),
            'losses/grad_norm': float(grad_norm),
            'charts/beta': beta,
        }

    def state_dict(self) -> dict[str, Any]:
        """Networks, optimizer, counters and exploration state (not the replay buffer).

        :return: tensors and plain values, loadable with ``torch.load(weights_only=True)``.
        """
        return {
            'online': self.online.state_dict(),
            'target': self.target.state_dict(),
            'optimizer': self.optimizer.state_dict(),
            'counters': {
                'steps': self.steps,
                'episodes': self.episodes,
                'updates': self.updates,
                'target_syncs': self.target_syncs,
            },
            'rng': json.dumps(self.rng.bit_generator.state),
            'aug_rng': json.dumps(self.aug_rng.bit_generator.state),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict` output into an agent with the same networks.

        :param state: the state.
        :raises RuntimeError: if the networks' parameters do not match (torch's message).
        """
        self.online.load_state_dict(state['online'])
        self.target.load_state_dict(state['target'])
        self.optimizer.load_state_dict(state['optimizer'])
        counters = state['counters']
        self.steps = int(counters['steps'])
        self.episodes = int(counters['episodes'])
        self.updates = int(counters['updates'])
        self.target_syncs = int(counters['target_syncs'])
        self.rng.bit_generator.state = json.loads(state['rng'])
        if 'aug_rng' in state:  # checkpoints from before augmentation existed lack it
            self.aug_rng.bit_generator.state = json.loads(state['aug_rng'])
