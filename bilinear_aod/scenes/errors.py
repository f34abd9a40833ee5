"""Errors raised while loading or generating scenes."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from bilinear_aod.errors import BilinearAodError


class SceneError(BilinearAodError):
    """Base class of every scene loading or generation error."""


class SceneFileError(SceneError):
    """A file of a scene is missing or cannot be read."""

    def __init__(self, path: Path | str, problem: str, hint: str = '') -> None:
        self.path = Path(path)
        self.problem = problem
        text = f'{self.path}: {problem}'
        if hint:
            text += f' ({hint})'
        super().__init__(text)


class SceneFormatError(SceneFileError):
    """A scene file is malformed or disagrees with another file of the same scene."""


def _ids(ids: Iterable[int], limit: int = 12) -> str:
    ids = sorted(ids)
    shown = ', '.join(str(i) for i in ids[:limit])
    return shown + (f', ... ({len(ids)} in all)' if len(ids) > limit else '')


class ViewGridError(SceneError):
    """The camera poses of a scene do not form the expected grid of views."""

    def __init__(self, scene_dir: Path | str, problem: str, image_ids: Iterable[int] = ()) -> None:
        self.scene_dir = Path(scene_dir)
        self.image_ids = sorted(image_ids)
        text = f'{self.scene_dir / "scene_camera.json"}: {problem}'
        if self.image_ids:
            text += f'; image ids: {_ids(self.image_ids)}'
        super().__init__(text)
