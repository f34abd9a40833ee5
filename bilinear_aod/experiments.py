"""Named tasks and budgets: what ``bilinear-aod train`` and ``reproduce`` run.

A *task* names an environment family: ``aod-map``, ``aod-mop1``, ``aod-mop2`` (active object
detection on a dataset's seen scenes) and ``gridworld10``, ``gridworld20``. A *budget* says how
much compute a run gets and how the paper's settings are scaled down to fit:

- ``tiny``: CI-sized: 32 x 32 images, narrow conv streams (4-8 channels), 150 AOD / 100 Grid
  World episodes, 4 fresh synthetic scenes (about 10 s per AOD run and 1.5 min per 20 x 20
  Grid World run on one CPU core);
- ``small``: what made the committed results on two CPU cores: 32 x 32 images, 1,000 AOD
  episodes, double DQN with Huber loss, model selection on seen scenes; 400 Grid World episodes
  with 8-16 channel streams, three pixels per cell, an update every step, a target sync every
  500 steps and a step limit of 30 per cell of the side. The whole of Table 1 (18 runs) took
  about 3.5 h on the shared 2-core machine (``docs/results/``);
- ``paper``: the paper's settings (64 x 64 images, Fig. 3 trunk, batch 64, an update every
  step, MSE with eq. 8's max target, target update every 400 / 100 episodes, 20,000 and
  40,000 Grid World episodes) and our choices where it states none (20,000 AOD episodes,
  ``learning_starts`` 1,000, epsilon decayed over 5,000 episodes); needs a GPU.

Every departure a budget makes from the paper is a field of the budget (its ``dqn`` and
``gridworld_dqn`` overrides, its networks, episodes and evaluation), listed per budget in
``docs/paper-departures.md``. ``notes`` summarises a budget in a sentence and is not the full
list.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium as gym

from bilinear_aod.agents.dqn import DQNConfig
from bilinear_aod.catalog import AOD_TASKS, BUDGET_NAMES, GRIDWORLD_TASKS, TASKS
from bilinear_aod.nets import QNetConfig
from bilinear_aod.scenes.dataset import Dataset, load_dataset
from bilinear_aod.train import TrainConfig

__all__ = [
    'AOD_TASKS',
    'BUDGETS',
    'GRIDWORLD_TASKS',
    'TASKS',
    'Budget',
    'make_env',
    'task_family',
    'task_variant',
]


def task_family(task: str) -> str:
    """``'aod'`` or ``'gridworld'``.

    :param task: a task name.
    :return: its family.
    :raises ValueError: for an unknown task.
    """
    if task in AOD_TASKS:
        return 'aod'
    if task in GRIDWORLD_TASKS:
        return 'gridworld'
    raise ValueError(f'unknown task {task!r}; expected one of {", ".join(TASKS)}')


def task_variant(task: str) -> str:
    """The AOD variant of a task name (``aod-mop2`` -> ``mop2``).

    :param task: an AOD task name.
    :return: the variant.
    """
    if task_family(task) != 'aod':
        raise ValueError(f'{task} is not an AOD task')
    return task.split('-', 1)[1]


@dataclass(frozen=True)
class Budget:
    """How much a run may cost, and the settings that follow from it."""

    name: str
    """``tiny``, ``small`` or ``paper``."""
    image_size: int
    """Observation side, pixels (paper: 64)."""
    aod_episodes: int
    """Training episodes of an AOD run (the paper does not say)."""
    gridworld_episodes: dict[str, int]
    """Training episodes per Grid World task (paper: 20,000 and 40,000)."""
    net: QNetConfig
    """Network options (paper: the Fig. 3 trunk)."""
    dqn: dict[str, Any]
    """Overrides of :class:`DQNConfig` on top of the paper's values."""
    gridworld_net: QNetConfig | None = None
    """Network options of the Grid World runs (``None``: :attr:`net`)."""
    gridworld_dqn: dict[str, Any] = field(default_factory=dict)
    """Further DQN overrides of the Grid World runs, on top of :attr:`dqn`."""
    gridworld_image_size: dict[str, int] = field(default_factory=dict)
    """Observation side per Grid World task (a task not listed: :attr:`image_size`)."""
    gridworld_max_steps: dict[str, int] = field(default_factory=dict)
    """Step limit per Grid World task (the paper gives none; a task not listed: the env's
    default, ``10 * size``)."""
    converge_level: float = 0.5
    """Fig. 5's convergence criterion: a run has converged at the first episode after which
    the mean score of the last :attr:`converge_window` episodes never falls below this level
    again (our criterion; the paper judges its curves by eye)."""
    converge_window: int = 50
    """Episodes of that running mean."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Seeds of ``reproduce`` (each seed: one training run per method)."""
    eval_scenes: int | None = None
    """Evaluate on at most this many scenes per split (``None``: all)."""
    eval_stride: int = 1
    """Evaluate from every ``eval_stride``-th start view of a scene (1: every one)."""
    select_every: int | None = None
    """Model selection: every this many episodes, run the greedy policy on
    ``select_episodes`` episodes of the *seen* scenes and keep the best checkpoint, which is
    the one evaluated (``None``: evaluate the last checkpoint)."""
    select_episodes: int = 100
    """Episodes of each model-selection evaluation."""
    probe_epochs: int = 40
    """Training epochs of the vision probe that ``reproduce table1`` reports beside the
    networks (behaviour cloning of the oracle, :mod:`bilinear_aod.probe`)."""
    data_scenes: int | None = None
    """``reproduce`` on a fresh synthetic set of this many scenes (``None``: the given data)."""
    data_image_size: int = 128
    """Image side of that fresh synthetic set."""
    notes: str = ''
    """What this budget changes from the paper, in a sentence (a summary: the fields above are
    the settings)."""

    def dqn_config(self, task: str, seed: int, **overrides: Any) -> DQNConfig:
        """The DQN settings of a run.

        :param task: task name (sets the target-update period by family).
        :param seed: run seed.
        :param overrides: further overrides.
        :return: the settings.
        """
        family = task_family(task)
        extra = self.gridworld_dqn if family == 'gridworld' else {}
        values = {**self.dqn, **extra, 'seed': seed, **overrides}
        return DQNConfig.for_task(family, **values)

    def net_config(self, task: str, kind: str) -> QNetConfig:
        """The network options of a run.

        :param task: task name.
        :param kind: ``linear`` or ``bilinear``.
        :return: the options.
        """
        base = (
            self.gridworld_net
            if task_family(task) == 'gridworld' and self.gridworld_net
            else self.net
        )
        return QNetConfig.from_dict({**base.to_dict(), 'kind': kind})

    def observation_size(self, task: str) -> int:
        """The observation side of a run's images.

        :param task: task name.
        :return: pixels per side.
        """
        if task_family(task) == 'gridworld':
            return self.gridworld_image_size.get(task, self.image_size)
        return self.image_size

    def env_options(self, task: str) -> dict[str, Any]:
        """Options of a run's environment factory beyond the image size.

        :param task: task name.
        :return: keyword arguments of :func:`make_env` (``max_steps`` for Grid World).
        """
        if task_family(task) == 'gridworld' and task in self.gridworld_max_steps:
            return {'max_steps': self.gridworld_max_steps[task]}
        return {}

    def train_config(self, task: str, **overrides: Any) -> TrainConfig:
        """The run settings of a run.

        :param task: task name.
        :param overrides: fields of :class:`TrainConfig`.
        :return: the settings.
        """
        episodes = (
            self.aod_episodes if task_family(task) == 'aod' else self.gridworld_episodes[task]
        )
        values: dict[str, Any] = {'episodes': episodes, 'checkpoint_every': max(episodes // 10, 1)}
        values.update(overrides)
        return TrainConfig(**values)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        d = asdict(self)
        d['net'] = self.net.to_dict()
        d['gridworld_net'] = self.gridworld_net.to_dict() if self.gridworld_net else None
        return d


_NARROW = (4, 8, 8, 8, 8)

BUDGETS: dict[str, Budget] = {
    'tiny': Budget(
        name='tiny',
        image_size=32,
        aod_episodes=150,
        gridworld_episodes={'gridworld10': 100, 'gridworld20': 100},
        net=QNetConfig(channels=_NARROW),
        dqn={
            'batch_size': 16,
            'buffer_size': 2000,
            'learning_starts': 100,
            'train_every': 4,
            'target_update_episodes': 20,
            'epsilon_decay_episodes': 100,
            'double_dqn': True,
            'loss': 'huber',
        },
        seeds=(0, 1, 2),
        eval_scenes=3,
        eval_stride=4,
        probe_epochs=3,
        data_scenes=4,
        data_image_size=64,
        notes='32 px images, narrow streams (4-8 channels), 150 episodes, batch 16, one '
        'update every 4 steps, target update every 20 episodes, double DQN with Huber loss, '
        '4 fresh synthetic scenes',
    ),
    'small': Budget(
        name='small',
        image_size=32,
        aod_episodes=1000,
        gridworld_episodes={'gridworld10': 400, 'gridworld20': 400},
        net=QNetConfig(),
        dqn={
            'batch_size': 32,
            'learning_starts': 300,
            'train_every': 4,
            'target_update_episodes': 25,
            'epsilon_decay_episodes': 600,
            'double_dqn': True,
            'loss': 'huber',
        },
        seeds=(0, 1, 2),
        eval_scenes=None,
        select_every=100,
        gridworld_net=QNetConfig(channels=(8, 16, 16, 16, 16)),
        gridworld_dqn={
            'train_every': 1,
            'learning_starts': 1000,
            'buffer_size': 100_000,
            'target_update_steps': 500,
            'epsilon_decay_episodes': 200,
        },
        gridworld_image_size={'gridworld10': 30, 'gridworld20': 60},
        gridworld_max_steps={'gridworld10': 300, 'gridworld20': 600},
        notes='32 px images, 1,000 AOD episodes, batch 32, one update every 4 steps, target '
        'update every 25 episodes, double DQN with Huber loss, the best of 10 checkpoints by '
        'seen-scene success; Grid World: 400 episodes, an update every step, three pixels per '
        'cell, a step limit of 30 per cell of the side, narrow streams (8-16 channels), all '
        'transitions kept, target update every 500 steps, epsilon decayed over 200 episodes',
    ),
    'paper': Budget(
        name='paper',
        image_size=64,
        aod_episodes=20_000,
        gridworld_episodes={'gridworld10': 20_000, 'gridworld20': 40_000},
        net=QNetConfig(),
        dqn={'epsilon_decay_episodes': 5000},
        seeds=(0, 1, 2),
        notes="the paper's settings; AOD episodes (not in the paper) set to 20,000",
    ),
}
"""The budgets ``reproduce`` knows."""
assert tuple(sorted(BUDGETS)) == BUDGET_NAMES


def make_env(
    task: str,
    data: str | Path | Dataset | None,
    split: str = 'seen',
    image_size: int = 64,
    seed: int | None = None,
    **options: Any,
) -> gym.Env:
    """The environment of a task.

    :param task: task name.
    :param data: dataset (AOD tasks).
    :param split: ``seen``, ``unseen`` or ``all`` (AOD tasks).
    :param image_size: observation side.
    :param seed: env seed.
    :param options: passed to the env factory.
    :return: the environment.
    """
    from bilinear_aod.envs import make_aod_env, make_gridworld_env

    if task_family(task) == 'gridworld':
        return make_gridworld_env(int(task.removeprefix('gridworld')), image_size, seed, **options)
    if data is None:
        raise ValueError(f'{task} needs a dataset')
    dataset = data if isinstance(data, Dataset) else load_dataset(data)
    return make_aod_env(dataset, split, task_variant(task), image_size, seed, **options)


def env_factory(task: str, data: Any, image_size: int, **options: Any) -> Callable[[], gym.Env]:
    """A function making the training environment of a task (seen scenes).

    :param task: task name.
    :param data: dataset.
    :param image_size: observation side.
    :param options: passed to :func:`make_env`.
    :return: the factory.
    """
    return lambda: make_env(task, data, 'seen', image_size, **options)


def with_budget_overrides(budget: Budget, **changes: Any) -> Budget:
    """A copy of a budget with some fields changed (e.g. fewer seeds).

    Its :attr:`Budget.notes` (the sentence every report prints) gains the changes, so that a
    report never states the original settings for a changed budget; ``notes`` given among the
    changes replaces it instead.

    :param budget: the budget.
    :param changes: fields to change.
    :return: the new budget.
    """
    if changes and 'notes' not in changes:
        changed = ', '.join(f'{k}={v!r}' for k, v in sorted(changes.items()))
        changes['notes'] = f'{budget.notes}; changed: {changed}'
    return replace(budget, **changes)
