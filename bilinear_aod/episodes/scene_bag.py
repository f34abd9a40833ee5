"""The scene-bag format: every view of some scenes, with their ground truth, in one bag.

A *scene bag* holds an ``/aod/image`` + ``/aod/viewpoint`` pair (same stamp) for every view of
every scene, as :func:`write_scene_bag` writes it, so that scenes can be replayed without the
BOP folder (:class:`BagSceneSource`).

A scene bag made from a dataset also carries each view's ground truth on
``/aod/ground_truth`` (``std_msgs/msg/String``, one JSON document per view, logged at the
view's stamp; see :data:`GROUND_TRUTH_FORMAT`): the scene's split and targets, the camera,
and every annotated instance (``visib_fract``, ``px_count_visib``, ``bbox_visib`` and its
visible mask, run-length encoded). :class:`SceneBagDataset` rebuilds a
:class:`~bilinear_aod.scenes.Dataset` from it whose scenes (:class:`BagScene`) answer
everything the detector stub, the task, the oracle and the env ask of a BOP scene, so the
detector (with every one of its settings), the policy's schedule and oracle, and in-process
evaluation run from the bag exactly as from the folder.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm.auto import tqdm

from bilinear_aod.episodes.errors import BagError
from bilinear_aod.episodes.reader import BagReader
from bilinear_aod.episodes.writer import BagWriter
from bilinear_aod.interfaces import NAMESPACE, messages, typestore
from bilinear_aod.interfaces.messages import image_array, stamp_ns
from bilinear_aod.scenes.bop import Annotation, CameraPose, Scene, View
from bilinear_aod.scenes.dataset import Dataset
from bilinear_aod.scenes.errors import SceneFileError
from bilinear_aod.scenes.grid import GRID
from bilinear_aod.scenes.source import SceneSource, ServedView, UnknownViewError

__all__ = [
    'GROUND_TRUTH_FORMAT',
    'GROUND_TRUTH_TOPIC',
    'BagScene',
    'BagSceneSource',
    'SceneBagDataset',
    'SceneBagError',
    'mask_from_rle',
    'rle_from_mask',
    'write_scene_bag',
]

GROUND_TRUTH_TOPIC = 'ground_truth'
"""Relative topic of the per-view ground truth in a scene bag (``std_msgs/msg/String``)."""

GROUND_TRUTH_FORMAT = 'bilinear_aod/scene_view/1'
"""The ``format`` field of each ground-truth document (bumped on an incompatible change)."""

_STRING = 'std_msgs/msg/String'


class SceneBagError(BagError):
    """A scene bag lacks what is asked of it, or holds something malformed.

    :param path: the bag.
    :param problem: what is wrong, and what to do.
    """

    def __init__(self, path: object, problem: str) -> None:
        super().__init__(f'scene bag {path}: {problem}')
        self.path = path


def rle_from_mask(mask: np.ndarray) -> list[int]:
    """Run lengths of a bool mask in row-major order, starting with a run of ``False``.

    :param mask: ``(H, W)`` bool array.
    :return: the run lengths (they sum to ``H * W``; the first may be 0).
    """
    flat = np.ascontiguousarray(mask, dtype=bool).reshape(-1)
    if flat.size == 0:
        return []
    edges = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    runs = np.diff(np.concatenate(([0], edges, [flat.size])))
    if flat[0]:
        runs = np.concatenate(([0], runs))
    return [int(r) for r in runs]


def mask_from_rle(runs: Sequence[int], shape: tuple[int, int]) -> np.ndarray:
    """The bool mask of :func:`rle_from_mask`'s run lengths.

    :param runs: the run lengths.
    :param shape: ``(H, W)``.
    :return: the mask.
    :raises ValueError: when the runs do not cover ``H * W`` pixels.
    """
    counts = np.asarray(runs, dtype=np.int64)
    if (counts < 0).any() or int(counts.sum()) != shape[0] * shape[1]:
        raise ValueError(
            f'run lengths sum to {int(counts.sum())}, not {shape[0]} x {shape[1]} pixels'
        )
    values = np.arange(counts.size) % 2 == 1
    return np.repeat(values, counts).reshape(shape)


# -- ground truth in a scene bag -------------------------------------------------------------


def _truth_document(scene: Scene, index: int, split: str, targets: Sequence[int]) -> str:
    view = scene.view(index)
    camera = scene.cameras[view.image_id]
    height, width = scene.image_shape
    objects = []
    for ann in scene.annotations[view.image_id]:
        mask = scene.visible_mask(index, ann.obj_id) if ann.px_count_visib else None
        if mask is not None and scene.annotation(index, ann.obj_id) is not ann:
            # visible_mask serves the best-visible instance of an object; read this one's own
            mask = _instance_mask(scene, view, ann)
        objects.append(
            {
                'obj_id': ann.obj_id,
                'instance': ann.instance,
                'visib_fract': ann.visib_fract,
                'px_count_visib': ann.px_count_visib,
                'bbox_visib': list(ann.bbox_visib),
                'mask_rle': [] if mask is None else rle_from_mask(mask),
            }
        )
    doc = {
        'format': GROUND_TRUTH_FORMAT,
        'scene_id': scene.scene_id,
        'index': index,
        'row': view.row,
        'col': view.col,
        'elevation_deg': view.elevation_deg,
        'azimuth_deg': view.azimuth_deg,
        'image_id': view.image_id,
        'height': height,
        'width': width,
        'split': split,
        'targets': [int(t) for t in targets],
        'up_axis': [float(v) for v in scene.up_axis],
        'camera': {
            'cam_K': camera.K.reshape(-1).tolist(),
            'cam_R_w2c': camera.R_w2c.reshape(-1).tolist(),
            'cam_t_w2c': camera.t_w2c.reshape(-1).tolist(),
            'depth_scale': camera.depth_scale,
        },
        'objects': objects,
    }
    return json.dumps(doc, separators=(',', ':'))


def _instance_mask(scene: Scene, view: View, ann: Annotation) -> np.ndarray:
    path = scene.path / 'mask_visib' / f'{view.image_id:06d}_{ann.instance:06d}.png'
    raw = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if raw is None:
        raise SceneFileError(path, 'mask file is missing or unreadable')
    return raw > 127


@dataclass(eq=False, repr=False)
class BagScene(Scene):
    """A scene rebuilt from a scene bag's ground truth: a :class:`Scene` without files.

    Images come from the bag (when it was read with images), visible masks from the bag's
    run-length encoding; depth is not in a scene bag.
    """

    shape: tuple[int, int] = (0, 0)
    """Height and width of its images."""
    images: dict[int, np.ndarray] = field(default_factory=dict)
    """View index -> ``(H, W, 3)`` uint8 RGB (empty where read without images)."""
    masks: dict[tuple[int, int], list[int]] = field(default_factory=dict)
    """``(image_id, instance)`` -> run lengths of the visible mask."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self._image_shape = self.shape
        self._mask_cache: dict[tuple[int, int], np.ndarray] = {}

    def __repr__(self) -> str:
        return (
            f'BagScene({self.scene_id!r} from {self.path}, {len(self.views)} views, objects '
            f'{list(self.object_ids)})'
        )

    def rgb_path(self, index: int) -> Path:
        """Not available: a scene bag has no image files.

        :raises SceneFileError: always.
        """
        raise SceneFileError(self.path, f'scene {self.scene_id} comes from a bag: no image files')

    def image(self, index: int) -> np.ndarray:
        """A view's RGB image, from the bag.

        :param index: view index.
        :return: ``(H, W, 3)`` uint8 RGB (read-only).
        :raises SceneFileError: when the bag was read without images.
        """
        index = self.grid.check(index)
        found = self.images.get(index)
        if found is None:
            raise SceneFileError(
                self.path,
                f'scene {self.scene_id} was read without images',
                'open it with SceneBagDataset(path, images=True)',
            )
        return found

    def depth(self, index: int) -> np.ndarray:
        """Not available: a scene bag has no depth.

        :raises SceneFileError: always.
        """
        raise SceneFileError(self.path, f'scene {self.scene_id} comes from a bag: no depth')

    def visible_mask(self, index: int, obj_id: int) -> np.ndarray:
        """The visible-pixel mask of an object at a view (its best-visible instance).

        :param index: view index.
        :param obj_id: BOP object id.
        :return: ``(H, W)`` bool array (read-only).
        """
        view = self.view(index)
        ann = self.annotation(index, obj_id)
        if ann is None or ann.px_count_visib == 0:
            return np.zeros(self.shape, dtype=bool)
        key = (view.image_id, ann.instance)
        mask = self._mask_cache.get(key)
        if mask is None:
            runs = self.masks.get(key) or [self.shape[0] * self.shape[1]]
            mask = mask_from_rle(runs, self.shape)
            mask.setflags(write=False)
            self._mask_cache[key] = mask
        return mask


class SceneBagDataset(Dataset):
    """A :class:`Dataset` rebuilt from the ground truth of a scene bag.

    Its splits and targets are the ones the bag was made with (scenes the bag does not hold
    are in no split).

    :param path: the scene bag (folder or ``.mcap``).
    :param images: also read every view's image (the env needs them; the detector and the
        policy do not).
    :param namespace: the namespace its topics were recorded in.
    :raises SceneBagError: for a bag without ground truth, or an incomplete grid.
    """

    def __init__(
        self, path: str | Path, *, images: bool = True, namespace: str = NAMESPACE
    ) -> None:
        self.root = Path(path)
        self.split_dir = self.root
        self._load_kwargs: dict[str, Any] = {}
        docs, pixels = _read_scene_bag(self.root, namespace, images=images, truth=True)
        if not docs:
            raise SceneBagError(
                path,
                f'holds no {namespace.rstrip("/")}/{GROUND_TRUTH_TOPIC} (ground truth): remake '
                'it from the dataset with `bilinear-aod scenes to-bag`',
            )
        by_scene: dict[str, dict[int, dict[str, Any]]] = {}
        for doc in docs.values():
            by_scene.setdefault(str(doc['scene_id']), {})[int(doc['index'])] = doc
        self._scenes: dict[str, Scene] = {}
        self._targets: dict[str, tuple[int, ...]] | None = {}
        splits: dict[str, list[str]] = {'seen': [], 'unseen': []}
        for sid, views in sorted(by_scene.items()):
            if sorted(views) != list(range(GRID.n_views)):
                raise SceneBagError(
                    path,
                    f'scene {sid} has ground truth for {len(views)} of the {GRID.n_views} views',
                )
            self._scenes[sid] = _bag_scene(self.root, sid, views, pixels)
            first = views[0]
            self._targets[sid] = tuple(int(t) for t in first['targets'])
            if first['split'] in splits:
                splits[first['split']].append(sid)
        self._dirs = {sid: self.root for sid in self._scenes}
        self.splits = splits

    def scene(self, scene_id: str) -> Scene:
        """A scene by id.

        :param scene_id: e.g. ``000001``.
        :return: the scene (a :class:`BagScene`).
        :raises KeyError: for an id the bag does not have.
        """
        try:
            return self._scenes[scene_id]
        except KeyError:
            raise KeyError(
                f'no scene {scene_id!r} in scene bag {self.root}; it has '
                f'{", ".join(self.scene_ids)}'
            ) from None


def _bag_scene(
    path: Path,
    scene_id: str,
    docs: Mapping[int, Mapping[str, Any]],
    pixels: Mapping[tuple[str, int], np.ndarray],
) -> BagScene:
    views = []
    cameras: dict[int, CameraPose] = {}
    annotations: dict[int, tuple[Annotation, ...]] = {}
    masks: dict[tuple[int, int], list[int]] = {}
    images: dict[int, np.ndarray] = {}
    try:
        for index in range(GRID.n_views):
            d = docs[index]
            image_id = int(d['image_id'])
            views.append(
                View(
                    index,
                    int(d['row']),
                    int(d['col']),
                    float(d['elevation_deg']),
                    float(d['azimuth_deg']),
                    image_id,
                )
            )
            cam = d['camera']
            cameras[image_id] = CameraPose(
                K=np.asarray(cam['cam_K'], dtype=np.float64).reshape(3, 3),
                R_w2c=np.asarray(cam['cam_R_w2c'], dtype=np.float64).reshape(3, 3),
                t_w2c=np.asarray(cam['cam_t_w2c'], dtype=np.float64).reshape(3),
                depth_scale=float(cam['depth_scale']),
            )
            anns = []
            for o in d['objects']:
                ann = Annotation(
                    int(o['obj_id']),
                    int(o['instance']),
                    float(o['visib_fract']),
                    int(o['px_count_visib']),
                    tuple(int(v) for v in o['bbox_visib']),  # type: ignore[arg-type]
                )
                anns.append(ann)
                if o['mask_rle']:
                    masks[(image_id, ann.instance)] = [int(r) for r in o['mask_rle']]
            annotations[image_id] = tuple(anns)
            found = pixels.get((scene_id, index))
            if found is not None:
                images[index] = found
        first = docs[0]
        shape = (int(first['height']), int(first['width']))
        up = np.asarray(first['up_axis'], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise SceneBagError(
            path, f'scene {scene_id}: malformed ground truth ({type(exc).__name__}: {exc})'
        ) from None
    return BagScene(
        scene_id=scene_id,
        path=path,
        views=tuple(views),
        cameras=cameras,
        annotations=annotations,
        up_axis=up,
        shape=shape,
        images=images,
        masks=masks,
    )


def _read_scene_bag(
    path: Path, namespace: str, *, images: bool, truth: bool
) -> tuple[dict[tuple[str, int], dict[str, Any]], dict[tuple[str, int], np.ndarray]]:
    """Ground-truth documents and images of a scene bag, both by (scene, index)."""
    ns = namespace.rstrip('/')
    topics = [f'{ns}/viewpoint']
    if images:
        topics.append(f'{ns}/image')
    if truth:
        topics.append(f'{ns}/{GROUND_TRUTH_TOPIC}')
    by_stamp: dict[int, np.ndarray] = {}
    poses: dict[int, tuple[str, int]] = {}
    docs: dict[tuple[str, int], dict[str, Any]] = {}
    with BagReader(path) as reader:
        present = set(reader.topics)
        for m in reader.messages([t for t in topics if t in present]):
            if m.topic.endswith('/image'):
                by_stamp[stamp_ns(m.msg)] = np.array(image_array(m.msg))
            elif m.topic.endswith('/viewpoint'):
                poses[stamp_ns(m.msg)] = (str(m.msg.scene_id), int(m.msg.index))
            else:
                try:
                    doc = json.loads(m.msg.data)
                except (TypeError, ValueError) as exc:
                    raise SceneBagError(path, f'{m.topic}: a message is not JSON: {exc}') from None
                if not isinstance(doc, dict) or doc.get('format') != GROUND_TRUTH_FORMAT:
                    got = doc.get('format') if isinstance(doc, dict) else type(doc).__name__
                    raise SceneBagError(
                        path,
                        f'{m.topic}: format {got!r}, this version reads {GROUND_TRUTH_FORMAT!r}',
                    )
                docs[(str(doc.get('scene_id')), int(doc.get('index', -1)))] = doc
    pixels = {key: by_stamp[s] for s, key in poses.items() if s in by_stamp}
    return docs, pixels


class BagSceneSource:
    """Scenes replayed from a scene bag (every view as ``/aod/image`` + ``/aod/viewpoint``).

    The bag is read once at start; its images are kept in memory (126 x H x W x 3 bytes per
    scene).

    :param path: the bag folder or ``.mcap``.
    :param namespace: the namespace its topics were recorded in.
    :raises UnknownViewError: for a bag without a complete grid of some scene.
    """

    def __init__(self, path: str | Path, namespace: str = NAMESPACE) -> None:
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


def write_scene_bag(
    source: SceneSource,
    path: str | Path,
    scene_ids: Iterable[str] | None = None,
    *,
    dataset: Dataset | None = None,
    progress: bool = False,
) -> int:
    """Record every view of some scenes as a scene bag.

    :param source: where the views come from.
    :param path: the new bag folder.
    :param scene_ids: the scenes (all when ``None``).
    :param dataset: the ground truth to record with each view on ``/aod/ground_truth``;
        default: the source's own dataset where it has one (:class:`BopSceneSource`), else
        none (a bag that serves images but cannot run the detector or the policy).
    :param progress: show a progress bar.
    :return: the number of views written.
    """

    truth = dataset if dataset is not None else getattr(source, 'dataset', None)
    ids = list(scene_ids) if scene_ids is not None else source.scene_ids()
    split_of = {}
    if truth is not None:
        split_of = {sid: name for name in ('seen', 'unseen') for sid in truth.splits[name]}
    string = typestore().types[_STRING]
    stamp = 1_000_000_000
    count = 0
    custom = {'bilinear_aod.kind': 'scene_bag', 'bilinear_aod.scenes': ','.join(ids)}
    jobs = [(sid, index) for sid in ids for index in range(source.n_views(sid))]
    with BagWriter(path, custom_data=custom) as bag:
        for sid, index in tqdm(jobs, desc='scene bag', unit='view', disable=not progress):
            v = source.view(sid, index)
            stamp += 1_000_000
            bag.write(f'{NAMESPACE}/image', messages.image(v.image, stamp), stamp)
            bag.write(
                f'{NAMESPACE}/viewpoint',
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
            if truth is not None:
                doc = _truth_document(
                    truth.scene(sid), index, split_of.get(sid, ''), truth.targets(sid)
                )
                bag.write(f'{NAMESPACE}/{GROUND_TRUTH_TOPIC}', string(data=doc), stamp)
            count += 1
    return count
