"""Where the viewpoint server's images come from: a BOP dataset folder or a scene bag.

A :class:`SceneSource` knows a set of scenes on the 7 x 18 grid and returns, for a scene and a
view index, the image and where the camera is. :class:`BopSceneSource` reads a BOP / T-LESS
dataset folder (the synthetic one included); :class:`BagSceneSource` reads a *scene bag*: a
bag with an ``/aod/image`` + ``/aod/viewpoint`` pair (same stamp) for every view of every
scene, as :func:`write_scene_bag` writes it, so that scenes can be replayed without the BOP
folder. Only the BOP source has ground truth (annotations), which the detector stub and the
policy's schedule need.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from bilinear_aod.scenes.bop import Scene
from bilinear_aod.scenes.dataset import Dataset
from bilinear_aod.scenes.grid import GRID

__all__ = [
    'BagSceneSource',
    'BopSceneSource',
    'SceneSource',
    'ServedView',
    'UnknownViewError',
    'open_source',
    'write_scene_bag',
]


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
    """Scenes of a BOP / T-LESS dataset folder, loaded once, images read lazily and cached.

    :param data: the dataset root (or a :class:`Dataset`).
    :param scene_ids: only these scenes (all when ``None``).
    :raises SceneError: for a folder that is not a dataset.
    """

    def __init__(self, data: str | Path | Dataset, scene_ids: Iterable[str] | None = None) -> None:
        self.dataset = data if isinstance(data, Dataset) else Dataset(data)
        wanted = list(scene_ids) if scene_ids is not None else self.dataset.scene_ids
        missing = [s for s in wanted if s not in self.dataset]
        if missing:
            raise UnknownViewError(
                f'scenes {missing} are not in {self.dataset.split_dir}; '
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


class BagSceneSource:
    """Scenes replayed from a scene bag (every view as ``/aod/image`` + ``/aod/viewpoint``).

    The bag is read once at start; its images are kept in memory (126 x H x W x 3 bytes per
    scene).

    :param path: the bag folder or ``.mcap``.
    :param namespace: the namespace its topics were recorded in.
    :raises UnknownViewError: for a bag without a complete grid of some scene.
    """

    def __init__(self, path: str | Path, namespace: str = '/aod') -> None:
        from bilinear_aod.episodes.reader import BagReader
        from bilinear_aod.nodes.messages import image_array, stamp_ns

        ns = namespace.rstrip('/')
        images: dict[int, np.ndarray] = {}
        poses: dict[int, tuple[str, int, float, float, int]] = {}
        with BagReader(path) as reader:
            for m in reader.messages([f'{ns}/image', f'{ns}/viewpoint']):
                if m.topic.endswith('/image'):
                    images[stamp_ns(m.msg)] = np.array(image_array(m.msg))
                else:
                    v = m.msg
                    poses[stamp_ns(v)] = (
                        v.scene_id,
                        int(v.index),
                        float(v.elevation_deg),
                        float(v.azimuth_deg),
                        int(v.image_id),
                    )
        self._views: dict[tuple[str, int], ServedView] = {}
        for stamp, (sid, index, elevation, azimuth, image_id) in poses.items():
            pixels = images.get(stamp)
            if pixels is not None:
                self._views[(sid, index)] = ServedView(pixels, elevation, azimuth, image_id)
        self._counts: dict[str, int] = {}
        for sid, _ in self._views:
            self._counts[sid] = self._counts.get(sid, 0) + 1
        incomplete = {s: n for s, n in self._counts.items() if n != GRID.n_views}
        if incomplete or not self._counts:
            raise UnknownViewError(
                f'scene bag {path} does not hold {GRID.n_views} views of each scene '
                f'(views per scene: {incomplete or "none"})'
            )

    def scene_ids(self) -> list[str]:
        """Ids of the scenes, sorted."""
        return sorted(self._counts)

    def n_views(self, scene_id: str) -> int:
        """Number of views of a scene."""
        if scene_id not in self._counts:
            raise UnknownViewError(
                f'unknown scene {scene_id!r}; this bag has {", ".join(self.scene_ids())}'
            )
        return self._counts[scene_id]

    def view(self, scene_id: str, index: int) -> ServedView:
        """The image and pose of one view."""
        n = self.n_views(scene_id)
        found = self._views.get((scene_id, int(index)))
        if found is None:
            raise UnknownViewError(f'view index {index} is outside 0..{n - 1} of scene {scene_id}')
        return found


def open_source(source: str, data: str | Path, scene_bag: str | Path = '') -> SceneSource:
    """A scene source by name.

    :param source: ``bop`` or ``bag``.
    :param data: the dataset root (``bop``).
    :param scene_bag: the scene bag (``bag``).
    :return: the source.
    :raises ValueError: for another name, or ``bag`` without a bag.
    """
    if source == 'bop':
        return BopSceneSource(data)
    if source == 'bag':
        if not str(scene_bag):
            raise ValueError("source 'bag' needs the scene_bag parameter (a scene bag folder)")
        return BagSceneSource(scene_bag)
    raise ValueError(f"source must be 'bop' or 'bag', got {source!r}")


def write_scene_bag(
    source: SceneSource, path: str | Path, scene_ids: Iterable[str] | None = None
) -> int:
    """Record every view of some scenes as a scene bag.

    :param source: where the views come from.
    :param path: the new bag folder.
    :param scene_ids: the scenes (all when ``None``).
    :return: the number of views written.
    """
    from bilinear_aod.episodes.writer import BagWriter
    from bilinear_aod.nodes import messages

    stamp = 1_000_000_000
    count = 0
    with BagWriter(path) as bag:
        for sid in scene_ids if scene_ids is not None else source.scene_ids():
            for index in range(source.n_views(sid)):
                v = source.view(sid, index)
                stamp += 1_000_000
                bag.write('/aod/image', messages.image(v.image, stamp), stamp)
                bag.write(
                    '/aod/viewpoint',
                    messages.viewpoint(
                        stamp,
                        episode_id='',
                        step=0,
                        scene_id=sid,
                        index=index,
                        elevation_deg=v.elevation_deg,
                        azimuth_deg=v.azimuth_deg,
                        image_id=v.image_id,
                    ),
                    stamp,
                )
                count += 1
    return count
