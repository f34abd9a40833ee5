"""Where the nodes' scenes come from, by their ``source`` parameter: a BOP folder or a scene bag.

The sources themselves are :class:`~bilinear_aod.scenes.source.BopSceneSource` (a BOP / T-LESS
dataset folder) and :class:`~bilinear_aod.episodes.scene_bag.BagSceneSource` (a recorded scene
bag); :func:`open_source` and :func:`open_dataset` pick one of the two.
"""

from __future__ import annotations

from pathlib import Path

from bilinear_aod.episodes.scene_bag import BagSceneSource, SceneBagDataset
from bilinear_aod.scenes.dataset import Dataset
from bilinear_aod.scenes.source import BopSceneSource, SceneSource

__all__ = ['SOURCES', 'check_source', 'open_dataset', 'open_source']

SOURCES = ('bop', 'bag')
"""Values of the nodes' ``source`` parameter."""


def check_source(source: str, scene_bag: str) -> None:
    """Check a node's ``source`` / ``scene_bag`` pair.

    :param source: ``bop`` or ``bag``.
    :param scene_bag: the scene bag folder (needed for ``bag``).
    :raises ValueError: for another source, or ``bag`` without a bag.
    """
    if source not in SOURCES:
        raise ValueError(f"source must be 'bop' or 'bag', got {source!r}")
    if source == 'bag' and not scene_bag:
        raise ValueError("source 'bag' needs scene_bag (a scene bag folder)")


def open_source(source: str, data: str | Path, scene_bag: str | Path = '') -> SceneSource:
    """A scene source by name (what the viewpoint server serves).

    :param source: ``bop`` or ``bag``.
    :param data: the dataset root (``bop``).
    :param scene_bag: the scene bag (``bag``).
    :return: the source.
    :raises ValueError: for another name, or ``bag`` without a bag.
    """
    check_source(source, str(scene_bag))
    if source == 'bop':
        return BopSceneSource(data)
    return BagSceneSource(scene_bag)


def open_dataset(source: str, data: str | Path, scene_bag: str | Path = '') -> Dataset:
    """The scenes with their ground truth, by the nodes' ``source`` parameter.

    :param source: ``bop`` (the dataset folder ``data``) or ``bag`` (the ground truth of the
        scene bag ``scene_bag``, read without images).
    :param data: the dataset root (``bop``).
    :param scene_bag: the scene bag (``bag``).
    :return: the dataset.
    :raises ValueError: for another name, or ``bag`` without a bag.
    :raises SceneBagError: for a scene bag without ground truth.
    """
    check_source(source, str(scene_bag))
    if source == 'bop':
        return Dataset(data)
    return SceneBagDataset(scene_bag, images=False)
