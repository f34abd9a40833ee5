"""Observations of the AOD task: the image, and for MOP2 the targets' oriented boxes.

One function builds them for the Gymnasium env, the policy node and the offline trainer, so
that a policy sees the same input wherever it runs: :func:`make_observation`, from the image and
the boxes; the node and the offline trainer, which have the graph's messages rather than the
scene, call it through :func:`message_observation`.

The observation is channel-first ``uint8``, ``(C, S, S)`` for image side ``S``: the RGB image
resized with area interpolation (C = 3); MOP2 adds one channel per target slot holding that
target's oriented box, filled, at 255 while the target is still to be found and at 128 once it
has been identified (all zeros where the target has no visible pixel).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import cv2
import numpy as np

from bilinear_aod.interfaces.messages import box_tuple

__all__ = ['Box', 'box_channel', 'make_observation', 'message_observation', 'observation_shape']

Box = tuple[float, float, float, float, float]
"""An oriented box ``(cx, cy, w, h, angle_deg)`` in source-image pixels (OpenCV)."""

FOUND_LEVEL = 128
"""Box channel value of a target that has already been identified."""
PENDING_LEVEL = 255
"""Box channel value of a target still to be identified."""


def observation_shape(image_size: int, n_box_channels: int = 0) -> tuple[int, int, int]:
    """Shape of an observation.

    :param image_size: side of the resized image.
    :param n_box_channels: number of target box channels (MOP2), else 0.
    :return: ``(3 + n_box_channels, image_size, image_size)``.
    """
    return (3 + n_box_channels, image_size, image_size)


def box_channel(
    box: Box | None, source_shape: tuple[int, int], image_size: int, level: int
) -> np.ndarray:
    """One target's box channel.

    :param box: the box in source pixels, or ``None`` / zero size for nothing visible.
    :param source_shape: ``(height, width)`` of the source image.
    :param image_size: side of the observation.
    :param level: fill value.
    :return: ``(image_size, image_size)`` uint8.
    """
    chan = np.zeros((image_size, image_size), dtype=np.uint8)
    if box is None or box[2] <= 0 or box[3] <= 0:
        return chan
    sy = image_size / source_shape[0]
    sx = image_size / source_shape[1]
    (cx, cy, w, h, angle) = box
    pts = cv2.boxPoints(((cx, cy), (w, h), angle))
    pts[:, 0] *= sx
    pts[:, 1] *= sy
    cv2.fillConvexPoly(chan, np.round(pts).astype(np.int32), int(level))
    return chan


def make_observation(
    image: np.ndarray,
    image_size: int,
    boxes: Sequence[Box | None] | None = None,
    found: Sequence[bool] | None = None,
) -> np.ndarray:
    """Build an observation from an RGB image (and, for MOP2, the target boxes).

    :param image: ``(H, W, 3)`` uint8 RGB.
    :param image_size: side of the observation.
    :param boxes: MOP2: one box per target slot (``None`` where not visible); ``None`` for
        image-only variants.
    :param found: MOP2: per target slot, whether it has been identified already.
    :return: ``(C, image_size, image_size)`` uint8.
    :raises ValueError: for an image that is not ``(H, W, 3)`` uint8.
    """
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ValueError(f'expected an (H, W, 3) uint8 image, got {image.shape} {image.dtype}')
    if image.shape[:2] == (image_size, image_size):
        small = image
    else:
        small = cv2.resize(image, (image_size, image_size), interpolation=cv2.INTER_AREA)
    rgb = np.ascontiguousarray(small.transpose(2, 0, 1))
    if boxes is None:
        return rgb
    found = list(found) if found is not None else [False] * len(boxes)
    if len(found) != len(boxes):
        raise ValueError(f'{len(boxes)} boxes but {len(found)} found flags')
    chans = [
        box_channel(b, image.shape[:2], image_size, FOUND_LEVEL if f else PENDING_LEVEL)
        for b, f in zip(boxes, found)
    ]
    return np.concatenate([rgb, np.stack(chans)], axis=0)


def message_observation(
    image: np.ndarray,
    image_size: int,
    detection: Any = None,
    targets: Sequence[int] = (),
    found: int = 0,
    n_box_channels: int = 0,
) -> np.ndarray:
    """:func:`make_observation` at a view of the graph, the boxes read from its ``Detection``.

    :param image: ``(H, W, 3)`` uint8 RGB (the decoded ``/aod/image``).
    :param image_size: side of the observation.
    :param detection: MOP2: the view's ``Detection`` message (``None``: no box visible).
    :param targets: MOP2: the episode's target ids, one per box channel.
    :param found: MOP2: bit ``i`` set once target ``i`` has been identified in the episode.
    :param n_box_channels: MOP2's box channels; 0 for an image-only variant.
    :return: ``(C, image_size, image_size)`` uint8.
    """
    if not n_box_channels:
        return make_observation(image, image_size)
    by_id: dict[int, Box] = {}
    if detection is not None:
        # the first entry of an id wins, as a list lookup would find it
        for obj, box in zip(detection.object_ids, detection.boxes):
            by_id.setdefault(int(obj), box_tuple(box))
    slots = list(targets)[:n_box_channels]
    boxes = [by_id.get(slots[i]) if i < len(slots) else None for i in range(n_box_channels)]
    flags = [bool(found >> i & 1) for i in range(n_box_channels)]
    return make_observation(image, image_size, boxes, flags)
