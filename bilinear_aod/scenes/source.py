"""Where a scene's views come from: an image and the camera pose per grid view.

A :class:`SceneSource` knows a set of scenes on the 7 x 18 grid and returns, for a scene and a
view index, the image and where the camera is (a :class:`ServedView`). :class:`BopSceneSource`
serves a BOP / T-LESS dataset folder (the synthetic one included);
:class:`~bilinear_aod.episodes.scene_bag.BagSceneSource` serves a recorded scene bag.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from bilinear_aod.scenes.bop import Scene
from bilinear_aod.scenes.dataset import Dataset

__all__ = ['BopSceneSource', 'SceneSource', 'ServedView', 'UnknownViewError']


class UnknownViewError(LookupError):
    """A request names a scene or a view index the source does not have."""


@dataclass(frozen=True)
class ServedView:
    """One view as the viewpoint server publishes it."""

    image: np.ndarray
    """``(H, W, 3)`` uint8 RGB."""
    elevation_deg: float
    """Camera elevation above the table plane."""
    azimuth_deg: float
    """Camera azimuth about the scene's up axis."""
    image_id: int
    """Id of the source image in its scene."""


@runtime_checkable
class SceneSource(Protocol):
    """A set of scenes that can be served view by view."""

    def scene_ids(self) -> list[str]:
        """Ids of the scenes, sorted."""
        ...

    def n_views(self, scene_id: str) -> int:
        """Number of views of a scene (126 on the 7 x 18 grid).

        :raises UnknownViewError: for a scene it does not have.
        """
        ...

    def view(self, scene_id: str, index: int) -> ServedView:
        """The image and pose of one view.

        :raises UnknownViewError: for a scene or index it does not have.
        """
        ...


class BopSceneSource:
    """Scenes of a dataset, loaded once, images read lazily and cached.

    :param data: the dataset root, or a :class:`Dataset` (a :class:`SceneBagDataset` too).
    :param scene_ids: only these scenes (all when ``None``).
    :raises SceneError: for a folder that is not a dataset.
    :raises UnknownViewError: for scenes the dataset does not have.
    """

    def __init__(self, data: str | Path | Dataset, scene_ids: Iterable[str] | None = None) -> None:
        self.dataset = data if isinstance(data, Dataset) else Dataset(data)
        wanted = list(scene_ids) if scene_ids is not None else self.dataset.scene_ids
        missing = [s for s in wanted if s not in self.dataset]
        if missing:
            raise UnknownViewError(
                f'scenes {missing} are not in {self.dataset.root}; '
                f'known: {", ".join(self.dataset.scene_ids)}'
            )
        self._scenes = {sid: self.dataset.scene(sid) for sid in wanted}

    def scene_ids(self) -> list[str]:
        """Ids of the scenes, sorted."""
        return sorted(self._scenes)

    def scene(self, scene_id: str) -> Scene:
        """The scene with its ground truth.

        :raises UnknownViewError: for a scene it does not have.
        """
        try:
            return self._scenes[scene_id]
        except KeyError:
            raise UnknownViewError(
                f'unknown scene {scene_id!r}; this source has {", ".join(self.scene_ids())}'
            ) from None

    def n_views(self, scene_id: str) -> int:
        """Number of views of a scene."""
        return self.scene(scene_id).grid.n_views

    def view(self, scene_id: str, index: int) -> ServedView:
        """The image and pose of one view."""
        scene = self.scene(scene_id)
        if not 0 <= int(index) < scene.grid.n_views:
            raise UnknownViewError(
                f'view index {index} is outside 0..{scene.grid.n_views - 1} of scene {scene_id}'
            )
        view = scene.view(int(index))
        return ServedView(
            scene.image(view.index), view.elevation_deg, view.azimuth_deg, view.image_id
        )


# -- run-length masks ------------------------------------------------------------------------
