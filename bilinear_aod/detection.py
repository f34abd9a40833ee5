"""The detector stub: identification scores from ground-truth visibility.

The stub stands in for a trained detector so that the active-perception loop can be studied
apart from detection quality. For an object at a view it computes

.. math::

    s = \\operatorname{clip}\\big(g_v(v) \\, g_a(a) + \\sigma \\, \\epsilon, \\; 0, \\; 1\\big)

where

- :math:`v` is the object's visible fraction (BOP ``visib_fract``) and
  :math:`g_v(v) = \\operatorname{smoothstep}\\big((v - v_0) / (v_1 - v_0)\\big)` rises from 0
  at :math:`v_0` to 1 at :math:`v_1` (defaults 0.3 and 0.8);
- :math:`a` is the visible pixel count (BOP ``px_count_visib``) as a fraction of the image
  area, and :math:`g_a(a) = 1 - \\exp(-a / a_0)` saturates above :math:`a_0` (default 0.004,
  0.4 % of the image), so the same settings hold for 128 x 128 synthetic images and
  720 x 540 T-LESS images;
- :math:`\\epsilon \\sim N(0, 1)` is drawn from a generator seeded by a hash of
  ``(seed, scene_id, view_index, obj_id)``: the same inputs always give the same score.

The object is *identified* when :math:`s \\ge` ``threshold`` (default 0.9). Only BOP
annotations enter the formula, so the stub works the same on real T-LESS scenes.
"""

from __future__ import annotations

from dataclasses import dataclass
import hashlib
import math
from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:
    from bilinear_aod.scenes.bop import Scene

__all__ = ['DetectorConfig', 'DetectorStub', 'ObjectDetection', 'oriented_box']


@dataclass(frozen=True)
class DetectorConfig:
    """Settings of the detector stub."""

    threshold: float = 0.9
    """Score at and above which an object counts as identified."""
    visib_low: float = 0.3
    """Visible fraction :math:`v_0` at which the visibility term starts to rise from 0."""
    visib_high: float = 0.8
    """Visible fraction :math:`v_1` at which the visibility term reaches 1."""
    area_scale: float = 0.004
    """Visible area :math:`a_0`, as a fraction of the image, where the size term is 63 %."""
    noise_std: float = 0.03
    """Standard deviation :math:`\\sigma` of the reproducible score noise."""
    seed: int = 0
    """Seed of the score noise."""

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold <= 1.0:
            raise ValueError(f'threshold must be in (0, 1], got {self.threshold}')
        if not 0.0 <= self.visib_low < self.visib_high <= 1.0:
            raise ValueError(
                f'need 0 <= visib_low < visib_high <= 1, got {self.visib_low}, {self.visib_high}'
            )
        if self.area_scale <= 0.0 or self.noise_std < 0.0:
            raise ValueError('area_scale must be > 0 and noise_std >= 0')


@dataclass(frozen=True)
class ObjectDetection:
    """The stub's verdict on one object at one view."""

    obj_id: int
    """BOP object id."""
    score: float
    """Identification score in [0, 1]."""
    identified: bool
    """Whether ``score >= threshold``."""
    box: tuple[float, float, float, float, float]
    """Oriented box of the visible pixels ``(cx, cy, w, h, angle_deg)``; zeros if none."""


def _noise(seed: int, scene_id: str, view_index: int, obj_id: int) -> float:
    digest = hashlib.blake2b(
        f'{seed}/{scene_id}/{view_index}/{obj_id}'.encode(), digest_size=8
    ).digest()
    return float(np.random.default_rng(int.from_bytes(digest, 'little')).standard_normal())


def _smoothstep(x: float) -> float:
    x = min(max(x, 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


def oriented_box(mask: np.ndarray) -> tuple[float, float, float, float, float]:
    """The minimum-area rotated rectangle around a mask's pixels (OpenCV ``minAreaRect``).

    :param mask: ``(H, W)`` bool array.
    :return: ``(cx, cy, w, h, angle_deg)`` in pixels; all zeros for an empty mask.
    """
    points = cv2.findNonZero(mask.astype(np.uint8))
    if points is None:
        return (0.0, 0.0, 0.0, 0.0, 0.0)
    (cx, cy), (w, h), angle = cv2.minAreaRect(points)
    return (float(cx), float(cy), float(w), float(h), float(angle))


class DetectorStub:
    """Scores identification of every annotated object of a view from ground truth."""

    def __init__(self, config: DetectorConfig | None = None) -> None:
        """Create the stub.

        :param config: its settings (the defaults when ``None``).
        """
        self.config = config or DetectorConfig()

    def clean_score(self, visib_fract: float, area_fraction: float) -> float:
        """The score without noise.

        :param visib_fract: visible fraction of the object, 0..1.
        :param area_fraction: visible pixels over image pixels, 0..1.
        :return: :math:`g_v(v) g_a(a)`.
        """
        cfg = self.config
        g_v = _smoothstep((visib_fract - cfg.visib_low) / (cfg.visib_high - cfg.visib_low))
        g_a = 1.0 - math.exp(-max(area_fraction, 0.0) / cfg.area_scale)
        return g_v * g_a

    def score(
        self,
        scene_id: str,
        view_index: int,
        obj_id: int,
        visib_fract: float,
        area_fraction: float,
    ) -> float:
        """The identification score of one object at one view.

        :param scene_id: scene id (seeds the noise).
        :param view_index: view index (seeds the noise).
        :param obj_id: object id (seeds the noise).
        :param visib_fract: visible fraction, 0..1.
        :param area_fraction: visible pixels over image pixels.
        :return: the score in [0, 1]; exactly 0 for an object with no visible pixel.
        """
        if visib_fract <= 0.0 or area_fraction <= 0.0:
            return 0.0
        clean = self.clean_score(visib_fract, area_fraction)
        noisy = clean + self.config.noise_std * _noise(
            self.config.seed, scene_id, view_index, obj_id
        )
        return min(max(noisy, 0.0), 1.0)

    def object_score(self, scene: Scene, view_index: int, obj_id: int) -> float:
        """The score of one object at one view of a scene.

        :param scene: the scene.
        :param view_index: view index.
        :param obj_id: object id (0 score when not annotated there).
        :return: the score.
        """
        height, width = scene.image_shape
        area = float(height * width)
        return self.score(
            scene.scene_id,
            view_index,
            obj_id,
            scene.visib_fract(view_index, obj_id),
            scene.px_count_visib(view_index, obj_id) / area,
        )

    def identified(self, scene: Scene, view_index: int, obj_id: int) -> bool:
        """Whether an object is identified at a view.

        :param scene: the scene.
        :param view_index: view index.
        :param obj_id: object id.
        :return: ``score >= threshold``.
        """
        return self.object_score(scene, view_index, obj_id) >= self.config.threshold

    def identifiable_mask(self, scene: Scene, obj_id: int) -> np.ndarray:
        """Where on the grid an object is identified.

        :param scene: the scene.
        :param obj_id: object id.
        :return: bool array over the view indices.
        """
        return np.array([self.identified(scene, v.index, obj_id) for v in scene.views], dtype=bool)

    def detect(self, scene: Scene, view_index: int, boxes: bool = True) -> list[ObjectDetection]:
        """Score every object annotated at a view.

        :param scene: the scene.
        :param view_index: view index.
        :param boxes: also compute the oriented boxes from the visible masks.
        :return: one detection per object id, sorted by id.
        """
        result = []
        for obj_id in sorted(
            {a.obj_id for a in scene.annotations[scene.view(view_index).image_id]}
        ):
            s = self.object_score(scene, view_index, obj_id)
            box = (
                oriented_box(scene.visible_mask(view_index, obj_id))
                if boxes
                else (0.0, 0.0, 0.0, 0.0, 0.0)
            )
            result.append(ObjectDetection(obj_id, s, s >= self.config.threshold, box))
        return result
