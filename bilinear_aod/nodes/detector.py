"""The detector stub node: identification scores for every image the viewpoint server serves.

For each ``/aod/image`` and ``/aod/viewpoint`` pair (tied by their header stamp; either may
arrive first) it scores every object annotated at that view of that scene with
:class:`bilinear_aod.detection.DetectorStub`, from the scene's ground truth, and publishes one
``/aod/detection`` with the same stamp, episode id, step, scene and view index: object ids,
scores, identified flags, oriented boxes of the visible pixels and the threshold.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from bilinear_aod.detection import DetectorConfig, DetectorStub, ObjectDetection
from bilinear_aod.interfaces import messages
from bilinear_aod.nodes.base import NodeLogic, Ports
from bilinear_aod.nodes.guard import InputGuard, InputLimits, clip
from bilinear_aod.nodes.sources import check_source, open_dataset
from bilinear_aod.paths import default_data_dir
from bilinear_aod.scenes.source import BopSceneSource, UnknownViewError

__all__ = ['DetectorNode', 'DetectorParams']

_DEFAULT = DetectorConfig()


@dataclass(frozen=True)
class DetectorParams(InputLimits):
    """Parameters of the detector stub node (the scoring ones are ``DetectorConfig``'s, the
    bounds :class:`InputLimits`')."""

    source: str = 'bop'
    """Where the scenes' ground truth comes from: ``bop`` (the dataset folder ``data``) or
    ``bag`` (the ground truth recorded in the scene bag ``scene_bag``)."""
    data: str = ''
    """Dataset root with the scenes' ground truth; empty: the project's default data folder."""
    scene_bag: str = ''
    """Scene bag folder for ``source=bag`` (made by ``bilinear-aod scenes to-bag``)."""
    threshold: float = _DEFAULT.threshold
    """Score at and above which an object counts as identified (default 0.9)."""
    visib_low: float = _DEFAULT.visib_low
    """Visible fraction where the visibility term starts to rise from 0."""
    visib_high: float = _DEFAULT.visib_high
    """Visible fraction where the visibility term reaches 1."""
    area_scale: float = _DEFAULT.area_scale
    """Visible area, as a fraction of the image, where the size term is 63 %."""
    noise_std: float = _DEFAULT.noise_std
    """Standard deviation of the reproducible score noise."""
    seed: int = _DEFAULT.seed
    """Seed of the score noise."""
    boxes: bool = True
    """Compute the oriented boxes (MOP2 needs them); ``false`` sends zero boxes."""
    max_pending: int = 64
    """Images or viewpoints kept while waiting for their partner; the oldest are dropped."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.max_pending < 1:
            raise ValueError(f'max_pending must be >= 1, got {self.max_pending}')
        check_source(self.source, self.scene_bag)
        self.detector_config()  # its own checks

    def detector_config(self) -> DetectorConfig:
        """The stub's settings."""
        return DetectorConfig(
            threshold=self.threshold,
            visib_low=self.visib_low,
            visib_high=self.visib_high,
            area_scale=self.area_scale,
            noise_std=self.noise_std,
            seed=self.seed,
        )


class DetectorNode(NodeLogic):
    """Scores identification of every annotated object of each served view.

    :param params: its parameters.
    :param ports: its ports.
    :param source: the scenes with ground truth (default: the dataset ``params.data``).
    """

    NAME = 'detector_stub'
    PARAMS = DetectorParams
    PUBLISHES = ('detection',)
    tick_period_s = 1.0

    def __init__(
        self, params: DetectorParams, ports: Ports, source: BopSceneSource | None = None
    ) -> None:
        super().__init__(params, ports)
        self.source = source or BopSceneSource(
            open_dataset(params.source, params.data or default_data_dir(), params.scene_bag)
        )
        self.stub = DetectorStub(params.detector_config())
        # Detections are a function of (scene, view): computed once (boxes read masks, ~40 ms at
        # 640 px), then served from here.
        self._known: dict[tuple[str, int], dict[str, Any]] = {}
        self._images: OrderedDict[int, Any] = OrderedDict()
        self._viewpoints: OrderedDict[int, Any] = OrderedDict()
        self.detections = 0
        """Detections published so far."""
        self.dropped = 0
        """Images or viewpoints dropped without a partner, or for an unknown view."""

    def subscriptions(self) -> dict[str, Callable[[Any], None]]:
        """``image`` and ``viewpoint``."""
        return {'image': self.on_image, 'viewpoint': self.on_viewpoint}

    @property
    def checks(self) -> InputGuard:
        """The checks of incoming messages and their counts."""
        assert self.guard is not None  # DetectorParams are InputLimits
        return self.guard

    def tick(self) -> None:
        """Log the rejections held back by the rate limit."""
        self.checks.log.flush()

    def close(self) -> None:
        """Log what was held back by the rate limit, and the counts."""
        self.checks.log.flush(everything=True)
        self.log.info(
            f'published {self.detections} detections, dropped {self.dropped}; '
            f'rejected: {dict(sorted(self.checks.rejected.items()))}'
        )

    def on_image(self, msg: Any) -> None:
        """Take an image; detect if its viewpoint is already here."""
        stamp = messages.stamp_ns(msg)
        vp = self._viewpoints.pop(stamp, None)
        if vp is None:
            self._keep(self._images, stamp, msg)
        else:
            self._detect(msg, vp)

    def on_viewpoint(self, msg: Any) -> None:
        """Take a viewpoint; detect if its image is already here."""
        stamp = messages.stamp_ns(msg)
        img = self._images.pop(stamp, None)
        if img is None:
            self._keep(self._viewpoints, stamp, msg)
        else:
            self._detect(img, msg)

    def _keep(self, pending: OrderedDict[int, Any], stamp: int, msg: Any) -> None:
        pending[stamp] = msg
        while len(pending) > self.params.max_pending:
            pending.popitem(last=False)
            self.dropped += 1
            self.checks.log.warning(
                'unpaired',
                f'dropped a message without its partner (more than {self.params.max_pending} '
                'waiting)',
            )

    def _detect(self, img: Any, vp: Any) -> None:
        try:
            scene = self.source.scene(vp.scene_id)
            index = int(vp.index)
            if not 0 <= index < scene.grid.n_views:
                raise UnknownViewError(f'view index {index} is outside the grid')
            fields = self._known.get((scene.scene_id, index))
            if fields is None:
                fields = self._fields(self.stub.detect(scene, index, boxes=self.params.boxes))
                self._known[(scene.scene_id, index)] = fields
        except UnknownViewError as exc:
            self.dropped += 1
            self.checks.log.error(
                'unknown view',
                f'no detection for episode {clip(vp.episode_id, 40)} step {vp.step}: '
                f'{clip(exc, 200, quote=False)} (the detector and the viewpoint server must '
                'read the same scenes)',
            )
            return
        height, width = int(img.height), int(img.width)
        if (height, width) != scene.image_shape:
            self.checks.log.warning(
                'image size',
                f'image {width}x{height} does not have the size of scene {scene.scene_id} '
                f'({scene.image_shape[1]}x{scene.image_shape[0]}); boxes are in scene pixels',
            )
        self.publish(
            'detection',
            messages.detection(
                messages.stamp_ns(vp),
                episode_id=vp.episode_id,
                step=int(vp.step),
                scene_id=vp.scene_id,
                view_index=index,
                threshold=self.stub.config.threshold,
                frame_id=vp.header.frame_id,
                **fields,
            ),
        )
        self.detections += 1

    @staticmethod
    def _fields(found: list[ObjectDetection]) -> dict[str, Any]:
        """The per-object fields of a view's detection messages, made once per view (the
        messages of one view share them; no handler changes a message)."""
        return {
            'object_ids': np.asarray([d.obj_id for d in found], dtype=np.uint16),
            'scores': np.asarray([d.score for d in found], dtype=np.float32),
            'identified': np.asarray([d.identified for d in found], dtype=bool),
            'boxes': [messages.oriented_box(d.box) for d in found],
        }
