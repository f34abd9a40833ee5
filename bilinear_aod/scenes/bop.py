"""BOP scene folders (T-LESS ``test_primesense/0000NN`` layout) as grids of views.

A scene folder holds ``scene_camera.json`` (``cam_K``, ``cam_R_w2c``, ``cam_t_w2c``,
``depth_scale`` per image id), ``scene_gt.json`` (``obj_id``, ``cam_R_m2c``, ``cam_t_m2c`` per
annotated object instance), ``scene_gt_info.json`` (``visib_fract``, ``px_count_visib``,
``bbox_visib`` parallel to ``scene_gt.json``), and the folders ``rgb/``, ``depth/`` and
``mask_visib/`` (``{image_id:06d}_{instance:06d}.png``).

The grid is derived from the camera poses alone, never from file order or image ids: each
camera centre ``C = -R^T t`` gives an elevation and an azimuth about the scene's up axis, the
elevation is snapped to one of the seven rings (15..75 degrees) and, in each ring, the image
nearest azimuth ``20 k`` degrees becomes column ``k``. A T-LESS scene (72 images per ring,
5 degrees apart) thus gives 126 views; a scene recorded on the 7 x 18 grid is taken as it is.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
import json
import math
from pathlib import Path
import threading
from typing import Any, Literal

import cv2
import numpy as np

from bilinear_aod.scenes.errors import SceneFileError, SceneFormatError, ViewGridError
from bilinear_aod.scenes.grid import (
    AZIMUTH_STEP_DEG,
    ELEVATIONS_DEG,
    GRID,
    N_AZIMUTHS,
    ViewGrid,
)

__all__ = [
    'Annotation',
    'CameraPose',
    'ImageCache',
    'Scene',
    'View',
    'is_scene_dir',
    'load_scene',
    'load_scenes',
]

UpAxis = Literal['auto', 'x', 'y', 'z', '-x', '-y', '-z']

_IMAGE_SUFFIXES = ('.png', '.jpg', '.jpeg', '.tif')


@dataclass(frozen=True)
class View:
    """One view of the grid."""

    index: int
    """View index, ``row * 18 + col``."""
    row: int
    """Elevation row, 0 at the bottom (15 degrees)."""
    col: int
    """Azimuth column, 0 nearest azimuth 0."""
    elevation_deg: float
    """Camera elevation above the table plane measured from the pose, degrees."""
    azimuth_deg: float
    """Camera azimuth about the up axis measured from the pose, degrees in [0, 360)."""
    image_id: int
    """Id of the BOP image this view comes from."""


@dataclass(frozen=True)
class Annotation:
    """One annotated object instance in one image (``scene_gt`` + ``scene_gt_info``)."""

    obj_id: int
    """BOP object id."""
    instance: int
    """Position in the image's ``scene_gt.json`` list (names the mask file)."""
    visib_fract: float
    """Fraction of the object's projected silhouette that is visible, 0..1."""
    px_count_visib: int
    """Number of visible pixels."""
    bbox_visib: tuple[int, int, int, int]
    """Visible bounding box ``(x, y, width, height)``; all -1 when nothing is visible."""


@dataclass(frozen=True)
class CameraPose:
    """Intrinsics and world-to-camera pose of one image (BOP units: millimetres)."""

    K: np.ndarray
    """3 x 3 intrinsic matrix."""
    R_w2c: np.ndarray
    """3 x 3 rotation, world to camera."""
    t_w2c: np.ndarray
    """Translation, world to camera, mm."""
    depth_scale: float
    """Multiply depth PNG values by this to get millimetres."""

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates, ``C = -R^T t``."""
        return -self.R_w2c.T @ self.t_w2c


class ImageCache:
    """A least-recently-used cache of decoded images with a bound on the bytes it holds.

    Thread-safe; shared by every scene loaded with it.
    """

    def __init__(self, max_bytes: int = 256 * 2**20) -> None:
        """Create an empty cache.

        :param max_bytes: largest total size of the cached arrays.
        """
        if max_bytes < 0:
            raise ValueError(f'max_bytes must be >= 0, got {max_bytes}')
        self.max_bytes = max_bytes
        self._items: OrderedDict[tuple[str, str], np.ndarray] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()

    @property
    def nbytes(self) -> int:
        """Bytes held now."""
        return self._bytes

    def get(self, key: tuple[str, str], load: Any) -> np.ndarray:
        """The cached array for ``key``, loading it with ``load()`` on a miss.

        :param key: a hashable key.
        :param load: a callable returning the array.
        :return: the array (read-only: do not modify it).
        """
        with self._lock:
            arr = self._items.get(key)
            if arr is not None:
                self._items.move_to_end(key)
                return arr
        arr = load()
        arr.setflags(write=False)
        with self._lock:
            if key not in self._items and arr.nbytes <= self.max_bytes:
                self._items[key] = arr
                self._bytes += arr.nbytes
                while self._bytes > self.max_bytes:
                    _, old = self._items.popitem(last=False)
                    self._bytes -= old.nbytes
        return arr


_DEFAULT_CACHE = ImageCache()


@dataclass(eq=False)
class Scene:
    """A scene on the 7 x 18 view grid.

    Use :func:`load_scene` to make one. Images, depth and masks are read lazily and cached
    within the memory bound of the scene's :class:`ImageCache`.
    """

    scene_id: str
    """Scene id: the folder name, e.g. ``000001``."""
    path: Path
    """The scene folder."""
    views: tuple[View, ...]
    """The 126 views in grid (index) order."""
    cameras: Mapping[int, CameraPose]
    """Camera of every image id of the scene (also those not on the grid)."""
    annotations: Mapping[int, tuple[Annotation, ...]]
    """Annotated object instances of every image id."""
    up_axis: np.ndarray
    """Unit up axis in world coordinates the grid was derived with."""
    grid: ViewGrid = GRID
    """The grid and its moves."""
    cache: ImageCache = field(default=_DEFAULT_CACHE, repr=False)
    """Where decoded images are kept."""

    def __post_init__(self) -> None:
        self._image_shape: tuple[int, int] | None = None
        self._object_ids = tuple(
            sorted({a.obj_id for v in self.views for a in self.annotations[v.image_id]})
        )

    def __repr__(self) -> str:
        return (
            f'Scene({self.scene_id!r}, {len(self.views)} views, objects {list(self.object_ids)})'
        )

    @property
    def image_shape(self) -> tuple[int, int]:
        """Height and width of the scene's images (read from its first view once)."""
        if self._image_shape is None:
            height, width = self.image(0).shape[:2]
            self._image_shape = (int(height), int(width))
        return self._image_shape

    @property
    def object_ids(self) -> tuple[int, ...]:
        """Ids of the objects annotated in any grid view, sorted."""
        return self._object_ids

    def view(self, index: int) -> View:
        """The view at a grid index.

        :param index: view index.
        :return: its :class:`View`.
        :raises IndexError: outside the grid.
        """
        return self.views[self.grid.check(index)]

    def move(self, index: int, direction: str, steps: int = 1) -> int:
        """The view reached from ``index`` by a move; see :meth:`ViewGrid.move`.

        :param index: start view.
        :param direction: ``left``, ``right``, ``up`` or ``down``.
        :param steps: cells to move.
        :return: the view index after the move.
        """
        return self.grid.move(index, direction, steps)

    def camera(self, index: int) -> CameraPose:
        """The camera of a view.

        :param index: view index.
        :return: its :class:`CameraPose`.
        """
        return self.cameras[self.view(index).image_id]

    def rgb_path(self, index: int) -> Path:
        """Path of a view's RGB image file.

        :param index: view index.
        :return: the path.
        :raises SceneFileError: when no image file exists for the view.
        """
        image_id = self.view(index).image_id
        return _find_image(self.path / 'rgb', image_id)

    def image(self, index: int) -> np.ndarray:
        """A view's RGB image.

        :param index: view index.
        :return: ``(H, W, 3)`` uint8 RGB array (read-only, cached).
        :raises SceneFileError: when the file is missing or unreadable.
        """
        path = self.rgb_path(index)
        return self.cache.get((str(path), 'rgb'), lambda: _read_rgb(path))

    def depth(self, index: int) -> np.ndarray:
        """A view's depth map in millimetres.

        :param index: view index.
        :return: ``(H, W)`` float32 array, 0 where there is no depth.
        :raises SceneFileError: when the file is missing or unreadable.
        """
        view = self.view(index)
        path = _find_image(self.path / 'depth', view.image_id)
        scale = self.cameras[view.image_id].depth_scale

        def load() -> np.ndarray:
            raw = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH)
            if raw is None:
                raise SceneFileError(path, 'cannot be decoded as a depth image')
            return raw.astype(np.float32) * np.float32(scale)

        return self.cache.get((str(path), 'depth'), load)

    def annotation(self, index: int, obj_id: int) -> Annotation | None:
        """The best-visible annotated instance of an object at a view.

        :param index: view index.
        :param obj_id: BOP object id.
        :return: the instance with the largest visible fraction, or ``None`` when the object
            is not annotated in that view.
        """
        best: Annotation | None = None
        for ann in self.annotations[self.view(index).image_id]:
            if ann.obj_id == obj_id and (best is None or ann.visib_fract > best.visib_fract):
                best = ann
        return best

    def visib_fract(self, index: int, obj_id: int) -> float:
        """Visible fraction of an object at a view.

        :param index: view index.
        :param obj_id: BOP object id.
        :return: ``visib_fract`` of its best-visible instance; 0.0 where it is not annotated.
        """
        ann = self.annotation(index, obj_id)
        return 0.0 if ann is None else ann.visib_fract

    def px_count_visib(self, index: int, obj_id: int) -> int:
        """Visible pixel count of an object at a view (0 where it is not annotated).

        :param index: view index.
        :param obj_id: BOP object id.
        :return: ``px_count_visib`` of its best-visible instance.
        """
        ann = self.annotation(index, obj_id)
        return 0 if ann is None else ann.px_count_visib

    def visible_mask(self, index: int, obj_id: int) -> np.ndarray:
        """The visible-pixel mask of an object at a view.

        :param index: view index.
        :param obj_id: BOP object id.
        :return: ``(H, W)`` bool array; all False where the object is not annotated or has
            no visible pixel.
        :raises SceneFileError: when the mask file of an annotated instance is missing.
        """
        view = self.view(index)
        ann = self.annotation(index, obj_id)
        if ann is None or ann.px_count_visib == 0:
            # Nothing visible: no mask file is needed (the synthetic set writes none).
            return np.zeros(self.image_shape, dtype=bool)
        path = self.path / 'mask_visib' / f'{view.image_id:06d}_{ann.instance:06d}.png'

        def load() -> np.ndarray:
            if not path.is_file():
                raise SceneFileError(
                    path, 'mask file is missing', f'scene_gt.json annotates obj_id {obj_id} here'
                )
            raw = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if raw is None:
                raise SceneFileError(path, 'cannot be decoded as a mask image')
            return raw > 127

        return self.cache.get((str(path), 'mask'), load)


def _read_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise SceneFileError(path, 'cannot be decoded as an image')
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _find_image(folder: Path, image_id: int) -> Path:
    stem = f'{image_id:06d}'
    for suffix in _IMAGE_SUFFIXES:
        path = folder / (stem + suffix)
        if path.is_file():
            return path
    raise SceneFileError(
        folder / (stem + '.png'),
        f'no image file for image id {image_id}',
        f'expected {stem} with one of {", ".join(_IMAGE_SUFFIXES)}',
    )


def is_scene_dir(path: Path) -> bool:
    """Whether a folder looks like a BOP scene folder (has ``scene_camera.json``).

    :param path: a folder.
    :return: True for a scene folder.
    """
    return (path / 'scene_camera.json').is_file()


def read_json(path: Path) -> Any:
    """Parse a JSON file of a dataset.

    :param path: the file.
    :return: the parsed value.
    :raises SceneFileError: when it is missing or unreadable.
    :raises SceneFormatError: when it is not valid JSON (with line and column).
    """
    if not path.is_file():
        raise SceneFileError(path, 'file is missing', 'a BOP scene folder needs it')
    try:
        return json.loads(path.read_text(encoding='utf-8'))
    except json.JSONDecodeError as exc:
        raise SceneFormatError(
            path, f'malformed JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}'
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneFileError(path, f'cannot be read: {exc}') from None


def _image_id(path: Path, key: str) -> int:
    try:
        return int(key)
    except ValueError:
        raise SceneFormatError(path, f'key {key!r} is not an image id (an integer)') from None


def _floats(path: Path, image_id: int, entry: Mapping[str, Any], name: str, n: int) -> np.ndarray:
    value = entry.get(name)
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.size != n or not np.all(np.isfinite(arr)):
        raise SceneFormatError(
            path, f'image {image_id}: {name!r} must be a list of {n} finite numbers, got {value!r}'
        )
    return arr


def _parse_cameras(path: Path) -> dict[int, CameraPose]:
    raw = read_json(path)
    if not isinstance(raw, dict) or not raw:
        raise SceneFormatError(path, 'expected a non-empty object mapping image ids to cameras')
    cameras: dict[int, CameraPose] = {}
    for key, entry in raw.items():
        image_id = _image_id(path, key)
        if not isinstance(entry, dict):
            raise SceneFormatError(path, f'image {image_id}: expected an object, got {entry!r}')
        if 'cam_R_w2c' not in entry or 'cam_t_w2c' not in entry:
            raise SceneFormatError(
                path,
                f'image {image_id} has no cam_R_w2c / cam_t_w2c',
                'the view grid is derived from the camera poses; BOP test scenes have them',
            )
        K = _floats(path, image_id, entry, 'cam_K', 9).reshape(3, 3)
        R = _floats(path, image_id, entry, 'cam_R_w2c', 9).reshape(3, 3)
        t = _floats(path, image_id, entry, 'cam_t_w2c', 3)
        if abs(np.linalg.det(R) - 1.0) > 1e-2 or not np.allclose(R @ R.T, np.eye(3), atol=1e-2):
            raise SceneFormatError(path, f'image {image_id}: cam_R_w2c is not a rotation')
        scale = float(entry.get('depth_scale', 1.0))
        cameras[image_id] = CameraPose(K=K, R_w2c=R, t_w2c=t, depth_scale=scale)
    return cameras


def _parse_annotations(
    gt_path: Path, info_path: Path, image_ids: Sequence[int]
) -> dict[int, tuple[Annotation, ...]]:
    gt = read_json(gt_path)
    info = read_json(info_path)
    for path, data in ((gt_path, gt), (info_path, info)):
        if not isinstance(data, dict):
            raise SceneFormatError(path, 'expected an object mapping image ids to lists')
    wanted = set(image_ids)
    for path, data in ((gt_path, gt), (info_path, info)):
        have = {_image_id(path, k) for k in data}
        if have != wanted:
            missing, extra = sorted(wanted - have), sorted(have - wanted)
            raise SceneFormatError(
                path,
                'image ids disagree with scene_camera.json'
                + (f'; missing {missing[:10]}' if missing else '')
                + (f'; not in scene_camera.json {extra[:10]}' if extra else ''),
            )
    result: dict[int, tuple[Annotation, ...]] = {}
    for key, objs in gt.items():
        image_id = int(key)
        infos = info[key]
        if not isinstance(objs, list) or not isinstance(infos, list):
            raise SceneFormatError(gt_path, f'image {image_id}: expected lists of annotations')
        if len(objs) != len(infos):
            raise SceneFormatError(
                info_path,
                f'image {image_id} has {len(infos)} entries but scene_gt.json has {len(objs)}',
                'the two lists are parallel',
            )
        anns = []
        for inst, (obj, inf) in enumerate(zip(objs, infos)):
            try:
                obj_id = int(obj['obj_id'])
                visib = float(inf['visib_fract'])
                px = int(inf['px_count_visib'])
                bbox = tuple(int(v) for v in inf.get('bbox_visib', (-1, -1, -1, -1)))
            except (KeyError, TypeError, ValueError) as exc:
                where = gt_path if 'obj_id' in str(exc) else info_path
                raise SceneFormatError(
                    where,
                    f'image {image_id}, instance {inst}: missing or malformed field {exc}',
                    'need obj_id in scene_gt.json; visib_fract, px_count_visib in '
                    'scene_gt_info.json',
                ) from None
            if not 0.0 <= visib <= 1.0 or px < 0 or len(bbox) != 4:
                raise SceneFormatError(
                    info_path,
                    f'image {image_id}, instance {inst}: visib_fract {visib} / px_count_visib '
                    f'{px} / bbox_visib {bbox} out of range',
                )
            anns.append(Annotation(obj_id, inst, visib, px, bbox))  # type: ignore[arg-type]
        result[image_id] = tuple(anns)
    return result


def _up_axis(centers: np.ndarray, axes: np.ndarray, up: UpAxis) -> tuple[np.ndarray, np.ndarray]:
    """Up axis and the point the cameras look at (the sphere centre)."""
    # The point nearest to every optical axis in the least-squares sense: sum (I - d d^T).
    proj = np.eye(3)[None] - axes[:, :, None] * axes[:, None, :]
    lhs = proj.sum(axis=0)
    rhs = np.einsum('nij,nj->i', proj, centers)
    target = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
    if up == 'auto':
        # Cameras cover every azimuth of each ring, so their mean lies on the up axis.
        vec = (centers - target).mean(axis=0)
        norm = np.linalg.norm(vec)
        vec = np.array([0.0, 0.0, 1.0]) if norm < 1e-9 else vec / norm
    else:
        sign = -1.0 if up.startswith('-') else 1.0
        vec = sign * np.eye(3)['xyz'.index(up[-1])]
    return vec, target


def _elevations_azimuths(
    centers: np.ndarray, up: np.ndarray, target: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    ref = np.array([1.0, 0.0, 0.0])
    if abs(ref @ up) > 0.9:
        ref = np.array([0.0, 1.0, 0.0])
    x_axis = ref - (ref @ up) * up
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(up, x_axis)
    d = centers - target
    dist = np.linalg.norm(d, axis=1)
    elev = np.degrees(np.arcsin(np.clip((d @ up) / np.maximum(dist, 1e-12), -1.0, 1.0)))
    azim = np.degrees(np.arctan2(d @ y_axis, d @ x_axis)) % 360.0
    return elev, azim


def _circular_phase(angles: np.ndarray, period: float) -> float:
    theta = np.radians(angles) * (360.0 / period)
    mean = math.atan2(np.sin(theta).mean(), np.cos(theta).mean())
    return math.degrees(mean) * period / 360.0


def _wrap(x: np.ndarray | float, period: float) -> np.ndarray:
    """Signed difference wrapped to ``[-period/2, period/2)``."""
    return (np.asarray(x) + period / 2) % period - period / 2


def derive_views(
    scene_dir: Path,
    cameras: Mapping[int, CameraPose],
    up: UpAxis = 'auto',
    tolerance_deg: float = 2.0,
) -> tuple[tuple[View, ...], np.ndarray]:
    """Derive the 7 x 18 grid of views from camera poses.

    :param scene_dir: the scene folder (for error messages).
    :param cameras: camera of every image id.
    :param up: up axis of the world frame, or ``auto`` to infer it from the cameras.
    :param tolerance_deg: largest pose deviation from a grid position, degrees.
    :return: the views in index order and the unit up axis.
    :raises ViewGridError: when the poses do not form the grid.
    """
    ids = np.array(sorted(cameras))
    centers = np.stack([cameras[i].center for i in ids])
    axes = np.stack([cameras[i].R_w2c.T @ np.array([0.0, 0.0, 1.0]) for i in ids])
    up_vec, target = _up_axis(centers, axes, up)
    elev, azim = _elevations_azimuths(centers, up_vec, target)

    rings = np.asarray(ELEVATIONS_DEG)
    ring_of = np.abs(elev[:, None] - rings[None]).argmin(axis=1)
    elev_err = np.abs(elev - rings[ring_of])
    off_ring = ids[elev_err > max(tolerance_deg, 1e-9) * 1.5]
    if off_ring.size:
        raise ViewGridError(
            scene_dir,
            f'camera elevations fit none of the rings {list(ELEVATIONS_DEG)} degrees '
            f'(within {tolerance_deg * 1.5:g}); measured '
            f'{", ".join(f"{e:.1f}" for e in elev[elev_err > tolerance_deg * 1.5][:6])}',
            off_ring.tolist(),
        )
    views: list[View] = []
    for row in range(len(rings)):
        members = np.flatnonzero(ring_of == row)
        n = members.size
        if n == 0 or n % N_AZIMUTHS:
            raise ViewGridError(
                scene_dir,
                f'the ring at {rings[row]:g} degrees has {n} images; expected a multiple of '
                f'{N_AZIMUTHS} evenly spaced in azimuth (T-LESS has 72)',
                ids[members].tolist(),
            )
        spacing = 360.0 / n
        tol = min(tolerance_deg, 0.4 * spacing)
        ring_az = azim[members]
        phase = _circular_phase(ring_az, spacing)
        # Of the equivalent phases phase + j * spacing, take the one nearest azimuth 0.
        candidates = phase + spacing * np.arange(round(AZIMUTH_STEP_DEG / spacing))
        phase = float(candidates[np.abs(_wrap(candidates, AZIMUTH_STEP_DEG)).argmin()])
        phase = float(_wrap(phase, AZIMUTH_STEP_DEG))
        slot_err = np.abs(_wrap(ring_az - phase, spacing))
        bad = slot_err > tol
        if bad.any():
            raise ViewGridError(
                scene_dir,
                f'in the ring at {rings[row]:g} degrees, azimuths are not {spacing:g} degrees '
                f'apart within {tol:g} degrees',
                ids[members[bad]].tolist(),
            )
        col_err = _wrap(ring_az - phase, AZIMUTH_STEP_DEG)
        on_grid = np.abs(col_err) <= tol
        cols = np.round((ring_az - phase) / AZIMUTH_STEP_DEG).astype(int) % N_AZIMUTHS
        chosen: dict[int, int] = {}
        for m, c, ok in zip(members, cols, on_grid):
            if not ok:
                continue
            if c in chosen:
                raise ViewGridError(
                    scene_dir,
                    f'two images at the same grid cell (elevation {rings[row]:g}, azimuth '
                    f'{(phase + c * AZIMUTH_STEP_DEG) % 360:.0f})',
                    [int(ids[chosen[c]]), int(ids[m])],
                )
            chosen[int(c)] = int(m)
        missing = sorted(set(range(N_AZIMUTHS)) - set(chosen))
        if missing:
            raise ViewGridError(
                scene_dir,
                f'the ring at {rings[row]:g} degrees has no image near azimuths '
                f'{[round((phase + c * AZIMUTH_STEP_DEG) % 360) for c in missing]}',
                ids[members].tolist(),
            )
        for col in range(N_AZIMUTHS):
            m = chosen[col]
            views.append(
                View(
                    index=row * N_AZIMUTHS + col,
                    row=row,
                    col=col,
                    elevation_deg=float(elev[m]),
                    azimuth_deg=float(azim[m]),
                    image_id=int(ids[m]),
                )
            )
    return tuple(views), up_vec


def load_scene(
    path: str | Path,
    *,
    up: UpAxis = 'auto',
    tolerance_deg: float = 2.0,
    cache: ImageCache | None = None,
    check_files: bool = True,
) -> Scene:
    """Load one BOP scene folder as a grid of 126 views.

    :param path: the scene folder, e.g. ``tless/test_primesense/000001``.
    :param up: up axis of the scene's world frame, or ``auto`` (inferred from the cameras).
    :param tolerance_deg: pose noise tolerated around a grid position, degrees.
    :param cache: image cache to use (a process-wide 256 MiB cache by default).
    :param check_files: check now that every grid view has its RGB file.
    :return: the scene.
    :raises SceneError: for missing files, malformed or inconsistent JSON, or poses that do
        not form the grid; the message names the file and the image ids.
    """
    scene_dir = Path(path)
    if not scene_dir.is_dir():
        raise SceneFileError(scene_dir, 'scene folder does not exist')
    cameras = _parse_cameras(scene_dir / 'scene_camera.json')
    annotations = _parse_annotations(
        scene_dir / 'scene_gt.json', scene_dir / 'scene_gt_info.json', list(cameras)
    )
    views, up_vec = derive_views(scene_dir, cameras, up=up, tolerance_deg=tolerance_deg)
    if check_files:
        for view in views:
            _find_image(scene_dir / 'rgb', view.image_id)
    return Scene(
        scene_id=scene_dir.name,
        path=scene_dir,
        views=views,
        cameras=cameras,
        annotations=annotations,
        up_axis=up_vec,
        cache=cache or _DEFAULT_CACHE,
    )


def iter_scene_dirs(path: str | Path) -> Iterator[Path]:
    """Scene folders inside a split folder, sorted by name.

    :param path: a split folder (e.g. ``tless/test_primesense``).
    :return: an iterator over the scene folders.
    """
    root = Path(path)
    return iter(sorted(p for p in root.iterdir() if p.is_dir() and is_scene_dir(p)))


def load_scenes(path: str | Path, **kwargs: Any) -> list[Scene]:
    """Load every scene folder of a split folder.

    :param path: a folder of scene folders (e.g. ``tless/test_primesense``).
    :param kwargs: passed to :func:`load_scene`.
    :return: the scenes sorted by id.
    :raises SceneError: when the folder holds no scene or a scene is broken.
    """
    root = Path(path)
    if not root.is_dir():
        raise SceneFileError(root, 'folder does not exist')
    scenes = [load_scene(p, **kwargs) for p in iter_scene_dirs(root)]
    if not scenes:
        raise SceneFileError(
            root, 'holds no scene folder', 'expected folders with scene_camera.json inside'
        )
    return scenes
