"""Gymnasium environments: active object detection (MAP, MOP1, MOP2) and Grid World.

Both envs have ``Box(0, 255, (C, H, W), uint8)`` channel-first image observations and
``Discrete`` actions, and pass ``gymnasium.utils.env_checker.check_env``.

Importing this package registers them with Gymnasium (:data:`GYM_IDS`)::

    gymnasium.make('bilinear_aod/AOD-MAP-v0', data='data/synth', split='seen', image_size=64)
    gymnasium.make('bilinear_aod/GridWorld10-v0', image_size=64)

The AOD ids take the keyword arguments of :func:`make_aod_env` (``data`` defaults to the
default dataset folder); the Grid World ids those of :func:`make_gridworld_env`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from bilinear_aod.envs.aod import AODEnv
from bilinear_aod.envs.gridworld import GridWorldEnv
from bilinear_aod.envs.observation import make_observation
from bilinear_aod.scenes.dataset import Dataset, load_dataset
from bilinear_aod.task import TaskConfig

__all__ = [
    'GYM_IDS',
    'AODEnv',
    'GridWorldEnv',
    'make_aod_env',
    'make_gridworld_env',
    'make_observation',
]

GYM_IDS: dict[str, tuple[str, int]] = {
    'bilinear_aod/AOD-MAP-v0': ('map', 0),
    'bilinear_aod/AOD-MOP1-v0': ('mop1', 0),
    'bilinear_aod/AOD-MOP2-v0': ('mop2', 0),
    'bilinear_aod/GridWorld10-v0': ('gridworld', 10),
    'bilinear_aod/GridWorld20-v0': ('gridworld', 20),
}
"""Gymnasium ids registered on import -> (variant or ``gridworld``, Grid World size)."""


def make_aod_env(
    data: str | Path | Dataset,
    split: str = 'seen',
    variant: str = 'map',
    image_size: int = 64,
    seed: int | None = None,
    config: TaskConfig | None = None,
    render_mode: str | None = None,
    **task_options: Any,
) -> AODEnv:
    """The active object detection env on a dataset split.

    :param data: dataset root (e.g. made by ``bilinear-aod scenes synth``) or a
        :class:`~bilinear_aod.scenes.Dataset`.
    :param split: ``seen``, ``unseen`` or ``all``.
    :param variant: ``map``, ``mop1`` or ``mop2`` (ignored when ``config`` is given).
    :param image_size: observation side, pixels (paper: 64).
    :param seed: seeds the env's generator (episodes are reproducible from it).
    :param config: full task settings; otherwise built from ``variant`` and ``task_options``
        (fields of :class:`~bilinear_aod.task.TaskConfig`).
    :param render_mode: ``'rgb_array'`` or ``None``.
    :return: the env, already seeded.
    """
    dataset = data if isinstance(data, Dataset) else load_dataset(data)
    cfg = config or TaskConfig(variant=variant, **task_options)
    scenes = dataset.split(split)
    if not scenes:
        raise ValueError(f'split {split!r} of {dataset.root} has no scenes')
    env = AODEnv(
        scenes,
        {s.scene_id: dataset.targets(s.scene_id) for s in scenes},
        cfg,
        image_size=image_size,
        render_mode=render_mode,
    )
    if seed is not None:
        env.reset(seed=seed)
    return env


def make_gridworld_env(
    size: int = 10, image_size: int = 64, seed: int | None = None, **options: Any
) -> GridWorldEnv:
    """The paper's Grid World.

    :param size: 10 or 20 in the paper (any size >= 4 works).
    :param image_size: observation side, pixels.
    :param seed: seeds the env's generator.
    :param options: ``max_steps``, ``layout_seed``, ``render_mode``.
    :return: the env.
    """
    env = GridWorldEnv(size=size, image_size=image_size, **options)
    if seed is not None:
        env.reset(seed=seed)
    return env


def _gym_aod_env(variant: str, data: str | Path | Dataset | None = None, **kwargs: Any) -> AODEnv:
    """Entry point of the ``bilinear_aod/AOD-*-v0`` ids."""
    from bilinear_aod.paths import default_data_dir

    return make_aod_env(
        data if data is not None else default_data_dir(), variant=variant, **kwargs
    )


def _register() -> None:
    import gymnasium

    for gym_id, (kind, size) in GYM_IDS.items():
        if gym_id in gymnasium.registry:
            continue
        if kind == 'gridworld':
            gymnasium.register(
                gym_id, entry_point='bilinear_aod.envs:make_gridworld_env', kwargs={'size': size}
            )
        else:
            gymnasium.register(
                gym_id, entry_point='bilinear_aod.envs:_gym_aod_env', kwargs={'variant': kind}
            )


_register()
