"""The catalog of names the project offers (tasks, budgets, baselines), importable before
anything heavy (torch): the command line lists them in `--help` and the library checks against
them."""

from __future__ import annotations

__all__ = [
    'AOD_TASKS',
    'BASELINE_NAMES',
    'BLIND_KINDS',
    'BUDGET_NAMES',
    'GRIDWORLD_TASKS',
    'NETWORKS',
    'TASKS',
]

AOD_TASKS: tuple[str, ...] = ('aod-map', 'aod-mop1', 'aod-mop2')
"""Active object detection tasks, one per variant of the paper's Table 1."""
GRIDWORLD_TASKS: tuple[str, ...] = ('gridworld10', 'gridworld20')
"""The paper's Grid Worlds."""
NETWORKS: tuple[str, ...] = ('linear', 'bilinear')
"""The Q-network kinds: the paper's linear baseline and its bilinear network."""
TASKS: tuple[str, ...] = AOD_TASKS + GRIDWORLD_TASKS
"""Every task name ``train`` accepts."""
BUDGET_NAMES: tuple[str, ...] = ('paper', 'small', 'tiny')
"""Compute budgets of ``train`` and ``reproduce`` (see :mod:`bilinear_aod.experiments`)."""
BLIND_KINDS: tuple[str, ...] = ('sweep', 'open-loop', 'open-loop-rot')
"""Image-blind baselines (:mod:`bilinear_aod.envs.blind`), weakest first."""
BASELINE_NAMES: tuple[str, ...] = ('oracle', 'random', *BLIND_KINDS)
"""Every baseline policy of the AOD task, the bounds first."""
