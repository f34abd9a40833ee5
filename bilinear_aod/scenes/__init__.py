"""Scenes: BOP / T-LESS scene folders on the 7 x 18 view grid, and the synthetic dataset.

- :func:`load_scene` reads one BOP scene folder, :func:`load_scenes` a folder of them;
- :class:`Dataset` adds the seen / unseen splits and the target objects;
- :mod:`bilinear_aod.scenes.synth` generates a T-LESS-like dataset in the same layout.
"""

from bilinear_aod.scenes.bop import (
    Annotation,
    CameraPose,
    ImageCache,
    Scene,
    View,
    load_scene,
    load_scenes,
)
from bilinear_aod.scenes.dataset import SPLITS, Dataset, load_dataset
from bilinear_aod.scenes.errors import SceneError, SceneFileError, SceneFormatError, ViewGridError
from bilinear_aod.scenes.grid import DIRECTIONS, GRID, N_VIEWS, ViewGrid

__all__ = [
    'DIRECTIONS',
    'GRID',
    'N_VIEWS',
    'SPLITS',
    'Annotation',
    'CameraPose',
    'Dataset',
    'ImageCache',
    'Scene',
    'SceneError',
    'SceneFileError',
    'SceneFormatError',
    'View',
    'ViewGrid',
    'ViewGridError',
    'load_dataset',
    'load_scene',
    'load_scenes',
]
