"""A dataset: scene folders plus which scenes are seen or unseen and which objects are targets.

The root is a folder with a split folder of scenes (``test_primesense/`` as in T-LESS, or
``test/``) or the split folder itself, and optionally:

- ``splits.json``: ``{"seen": ["000001", ...], "unseen": [...]}``. Without it the first
  three quarters of the scenes (by id) are seen and the rest unseen; for T-LESS's 20 test
  scenes that is 15 / 5.
- ``targets.json``: ``{"000001": [1, 2, 3], ...}``: the target object ids of each scene,
  the MAP target first. Without it every object annotated in a scene is a target.

The synthetic generator writes both.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from bilinear_aod.scenes.bop import Scene, is_scene_dir, iter_scene_dirs, load_scene, read_json
from bilinear_aod.scenes.errors import SceneFileError, SceneFormatError

__all__ = ['SPLITS', 'Dataset', 'find_split_dir', 'load_dataset']

SPLITS = ('seen', 'unseen', 'all')
"""Names a split can be asked for; ``all`` is every scene."""

_SPLIT_DIR_NAMES = ('test_primesense', 'test', 'val', 'train_primesense')


def find_split_dir(root: Path) -> Path:
    """The folder holding the scene folders of a dataset root.

    :param root: a dataset root or a split folder.
    :return: the split folder.
    :raises SceneFileError: when no scene folder is found.
    """
    if not root.is_dir():
        raise SceneFileError(
            root, 'dataset folder does not exist', 'make one with: bilinear-aod scenes synth'
        )
    if any(is_scene_dir(p) for p in root.iterdir() if p.is_dir()):
        return root
    for name in _SPLIT_DIR_NAMES:
        cand = root / name
        if cand.is_dir() and any(is_scene_dir(p) for p in cand.iterdir() if p.is_dir()):
            return cand
    raise SceneFileError(
        root,
        'holds no BOP scene folders',
        f'expected folders with scene_camera.json in it or in {", ".join(_SPLIT_DIR_NAMES)}/',
    )


class Dataset:
    """Scenes of a dataset root, loaded on first use, with their splits and targets."""

    def __init__(self, root: str | Path, **load_kwargs: Any) -> None:
        """Index a dataset root (scenes are loaded lazily).

        :param root: dataset root or split folder.
        :param load_kwargs: passed to :func:`load_scene`.
        :raises SceneError: when the folder or its ``splits.json`` / ``targets.json`` is bad.
        """
        self.root = Path(root)
        self.split_dir = find_split_dir(self.root)
        self._dirs = {p.name: p for p in iter_scene_dirs(self.split_dir)}
        self._load_kwargs = load_kwargs
        self._scenes: dict[str, Scene] = {}
        meta_root = self.root if self.split_dir != self.root else self.root.parent
        self.splits = self._read_splits(meta_root / 'splits.json')
        self._targets = self._read_targets(meta_root / 'targets.json')

    @property
    def scene_ids(self) -> list[str]:
        """Ids of every scene, sorted."""
        return sorted(self._dirs)

    def __len__(self) -> int:
        return len(self._dirs)

    def __contains__(self, scene_id: object) -> bool:
        return scene_id in self._dirs

    def __iter__(self) -> Iterator[Scene]:
        return (self.scene(sid) for sid in self.scene_ids)

    def __repr__(self) -> str:
        sizes = ', '.join(f'{k} {len(v)}' for k, v in self.splits.items())
        return f'Dataset({str(self.root)!r}, {len(self)} scenes: {sizes})'

    def scene(self, scene_id: str) -> Scene:
        """A scene by id, loaded on first use.

        :param scene_id: e.g. ``000001``.
        :return: the scene.
        :raises KeyError: for an id the dataset does not have.
        """
        if scene_id not in self._dirs:
            raise KeyError(
                f'no scene {scene_id!r} in {self.split_dir}; known: {", ".join(self.scene_ids)}'
            )
        if scene_id not in self._scenes:
            self._scenes[scene_id] = load_scene(self._dirs[scene_id], **self._load_kwargs)
        return self._scenes[scene_id]

    def split(self, name: str) -> list[Scene]:
        """The scenes of a split.

        :param name: ``seen``, ``unseen`` or ``all``.
        :return: the scenes, sorted by id.
        :raises ValueError: for another name.
        """
        if name not in SPLITS:
            raise ValueError(f'unknown split {name!r}; expected one of {", ".join(SPLITS)}')
        ids = self.scene_ids if name == 'all' else self.splits[name]
        return [self.scene(sid) for sid in ids]

    def targets(self, scene_id: str) -> tuple[int, ...]:
        """Target object ids of a scene, the MAP target first.

        :param scene_id: scene id.
        :return: the ids.
        """
        if self._targets is not None and scene_id in self._targets:
            return self._targets[scene_id]
        return self.scene(scene_id).object_ids

    def _read_splits(self, path: Path) -> dict[str, list[str]]:
        ids = self.scene_ids
        if not path.is_file():
            n_seen = max(1, round(len(ids) * 0.75)) if len(ids) > 1 else len(ids)
            return {'seen': ids[:n_seen], 'unseen': ids[n_seen:]}
        data = read_json(path)
        if not isinstance(data, Mapping) or not {'seen', 'unseen'} <= set(data):
            raise SceneFormatError(path, 'expected {"seen": [scene ids], "unseen": [scene ids]}')
        splits: dict[str, list[str]] = {}
        for name in ('seen', 'unseen'):
            values = data[name]
            if not isinstance(values, list) or not all(isinstance(v, str) for v in values):
                raise SceneFormatError(path, f'"{name}" must be a list of scene id strings')
            unknown = [v for v in values if v not in self._dirs]
            if unknown:
                raise SceneFormatError(
                    path, f'"{name}" names scenes not in {self.split_dir}: {unknown[:10]}'
                )
            splits[name] = sorted(values)
        both = set(splits['seen']) & set(splits['unseen'])
        if both:
            raise SceneFormatError(path, f'scenes in both seen and unseen: {sorted(both)[:10]}')
        return splits

    def _read_targets(self, path: Path) -> dict[str, tuple[int, ...]] | None:
        if not path.is_file():
            return None
        data = read_json(path)
        if not isinstance(data, Mapping):
            raise SceneFormatError(path, 'expected {"<scene id>": [object ids], ...}')
        targets: dict[str, tuple[int, ...]] = {}
        for sid, values in data.items():
            if sid not in self._dirs:
                raise SceneFormatError(path, f'names scene {sid!r}, not in {self.split_dir}')
            if (
                not isinstance(values, list)
                or not values
                or not all(isinstance(v, int) and v > 0 for v in values)
            ):
                raise SceneFormatError(
                    path, f'scene {sid}: expected a non-empty list of object ids, got {values!r}'
                )
            targets[sid] = tuple(values)
        return targets


def load_dataset(root: str | Path, **load_kwargs: Any) -> Dataset:
    """Open a dataset root.

    :param root: dataset root (with ``test_primesense/``) or split folder.
    :param load_kwargs: passed to :func:`load_scene`.
    :return: the dataset.
    """
    return Dataset(root, **load_kwargs)
