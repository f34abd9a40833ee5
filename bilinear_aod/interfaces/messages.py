"""Builders of the graph's messages (typestore objects) and small helpers to read them.

Every node, tool and test builds messages through these functions, so that the fields the
episode assembler relies on (stamps, episode ids, steps) are filled the same way everywhere.
The ``EpisodeEvent`` codes are the constants of ``EpisodeEvent.msg``, read from the typestore.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from bilinear_aod.interfaces.types import OUR_TYPES, typestore

__all__ = [
    'ABORTED',
    'END',
    'EPISODE_EVENT',
    'ERROR',
    'EVENT_CODES',
    'START',
    'STEP',
    'box_tuple',
    'detection',
    'episode_event',
    'header',
    'identified_ids',
    'identified_mask',
    'image',
    'image_array',
    'next_view',
    'oriented_box',
    'stamp_ns',
    'view_request',
    'viewpoint',
]

EPISODE_EVENT = OUR_TYPES + 'EpisodeEvent'
"""Full type name of the ``/aod/episode`` messages."""

EVENT_CODES: dict[str, int] = {
    name: int(value) for name, _, value in typestore().fielddefs[EPISODE_EVENT][0]
}
"""``EpisodeEvent`` event code by name, as ``EpisodeEvent.msg`` declares them."""

START = EVENT_CODES['START']
"""The episode starts (step 0, the start view)."""
STEP = EVENT_CODES['STEP']
"""One action was taken."""
END = EVENT_CODES['END']
"""The episode ended: success, or the step budget ran out."""
ERROR = EVENT_CODES['ERROR']
"""The episode could not go on."""
ABORTED = EVENT_CODES['ABORTED']
"""The episode was cut short."""


def _types() -> dict[str, Any]:
    return typestore().types


def header(stamp: int, frame_id: str = '') -> Any:
    """A ``std_msgs/msg/Header``.

    :param stamp: nanoseconds since the epoch.
    :param frame_id: the frame.
    :return: the header.
    """
    T = _types()
    time = T['builtin_interfaces/msg/Time'](
        sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000
    )
    return T['std_msgs/msg/Header'](stamp=time, frame_id=frame_id)


def stamp_ns(msg: Any) -> int:
    """The header stamp of a message, in nanoseconds.

    :param msg: any message with a ``header``.
    :return: ``sec * 1e9 + nanosec``.
    """
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def image(pixels: np.ndarray, stamp: int, frame_id: str = 'camera') -> Any:
    """A ``sensor_msgs/msg/Image`` (``rgb8``) whose ``data`` is one buffer.

    :param pixels: ``(H, W, 3)`` uint8 RGB.
    :param stamp: header stamp, nanoseconds.
    :param frame_id: header frame.
    :return: the image message.
    :raises ValueError: for an array that is not ``(H, W, 3)`` uint8.
    """
    if pixels.ndim != 3 or pixels.shape[2] != 3 or pixels.dtype != np.uint8:
        raise ValueError(f'expected an (H, W, 3) uint8 image, got {pixels.shape} {pixels.dtype}')
    height, width = int(pixels.shape[0]), int(pixels.shape[1])
    return _types()['sensor_msgs/msg/Image'](
        header=header(stamp, frame_id),
        height=height,
        width=width,
        encoding='rgb8',
        is_bigendian=0,
        step=3 * width,
        data=np.ascontiguousarray(pixels).reshape(-1),
    )


def image_array(msg: Any) -> np.ndarray:
    """An ``sensor_msgs/msg/Image`` as an H x W x 3 uint8 RGB array, without per-byte lists.

    :param msg: the decoded Image (``data`` is a numpy view of the CDR buffer).
    :return: the image; a view where the layout allows, a copy for ``bgr8``/``rgba8``/
        ``mono8``.
    :raises ValueError: for an encoding other than ``rgb8``, ``bgr8``, ``rgba8``, ``bgra8`` or
        ``mono8``, or data too short for its size.
    """
    channels = {'rgb8': 3, 'bgr8': 3, 'rgba8': 4, 'bgra8': 4, 'mono8': 1}.get(msg.encoding)
    if channels is None:
        raise ValueError(f'image encoding {msg.encoding!r} is not supported (use rgb8)')
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    data = (
        np.frombuffer(msg.data, dtype=np.uint8)
        if not isinstance(msg.data, np.ndarray)
        else msg.data
    )
    if step < width * channels or data.size < height * step:
        raise ValueError(
            f'image data of {data.size} bytes is too short for {height} x {width} '
            f'{msg.encoding} with step {step}'
        )
    rows = data[: height * step].reshape(height, step)[:, : width * channels]
    image = rows.reshape(height, width, channels)
    if msg.encoding in ('bgr8', 'bgra8'):
        image = image[:, :, 2::-1]
    elif channels == 4:
        image = image[:, :, :3]
    elif channels == 1:
        image = np.repeat(image, 3, axis=2)
    return np.ascontiguousarray(image)


def viewpoint(
    stamp: int,
    *,
    episode_id: str,
    step: int,
    scene_id: str,
    index: int,
    elevation_deg: float,
    azimuth_deg: float,
    image_id: int,
    frame_id: str = 'camera',
) -> Any:
    """A ``Viewpoint``: where the camera is, with the stamp of its image.

    :return: the message.
    """
    return _types()[OUR_TYPES + 'Viewpoint'](
        header=header(stamp, frame_id),
        episode_id=episode_id,
        step=int(step),
        scene_id=scene_id,
        index=int(index),
        elevation_deg=float(elevation_deg),
        azimuth_deg=float(azimuth_deg),
        image_id=int(image_id),
    )


def view_request(stamp: int, *, episode_id: str, step: int, scene_id: str, index: int) -> Any:
    """A ``ViewRequest`` for one view of one scene.

    :return: the message.
    """
    return _types()[OUR_TYPES + 'ViewRequest'](
        header=header(stamp),
        episode_id=episode_id,
        step=int(step),
        scene_id=scene_id,
        index=int(index),
    )


def next_view(
    stamp: int,
    *,
    episode_id: str,
    step: int,
    scene_id: str,
    current_index: int,
    action_id: int,
    direction: int,
    step_size: int,
    requested_index: int,
    q_values: Sequence[float] | np.ndarray = (),
) -> Any:
    """A ``NextView``: the action taken and the view it leads to.

    :return: the message.
    """
    return _types()[OUR_TYPES + 'NextView'](
        header=header(stamp),
        episode_id=episode_id,
        step=int(step),
        scene_id=scene_id,
        current_index=int(current_index),
        action_id=int(action_id),
        direction=int(direction),
        step_size=int(step_size),
        requested_index=int(requested_index),
        q_values=np.asarray(q_values, dtype=np.float32).reshape(-1),
    )


def oriented_box(box: Sequence[float]) -> Any:
    """An ``OrientedBox`` from ``(cx, cy, w, h, angle_deg)``.

    :param box: the box in pixels.
    :return: the message.
    """
    cx, cy, w, h, angle = (float(v) for v in box)
    return _types()[OUR_TYPES + 'OrientedBox'](
        center_x=cx, center_y=cy, width=w, height=h, angle_deg=angle
    )


def box_tuple(msg: Any) -> tuple[float, float, float, float, float]:
    """An ``OrientedBox`` as ``(cx, cy, w, h, angle_deg)``.

    :param msg: the box message.
    :return: the tuple.
    """
    return (
        float(msg.center_x),
        float(msg.center_y),
        float(msg.width),
        float(msg.height),
        float(msg.angle_deg),
    )


def identified_ids(msg: Any) -> frozenset[int]:
    """The object ids a ``Detection`` flags identified.

    :param msg: the detection message.
    :return: the ids.
    """
    return frozenset(int(obj) for obj, ok in zip(msg.object_ids, msg.identified) if ok)


def identified_mask(msg: Any, targets: Sequence[int]) -> int:
    """The targets a ``Detection`` flags identified, as a bit mask.

    :param msg: the detection message.
    :param targets: the episode's target ids.
    :return: bit ``i`` set where ``targets[i]`` is identified at this view.
    """
    ids = identified_ids(msg)
    return sum(1 << i for i, t in enumerate(targets) if int(t) in ids)


def detection(
    stamp: int,
    *,
    episode_id: str,
    step: int,
    scene_id: str,
    view_index: int,
    object_ids: Sequence[int],
    scores: Sequence[float],
    identified: Sequence[bool],
    boxes: Sequence[Any],
    threshold: float,
    frame_id: str = 'camera',
) -> Any:
    """A ``Detection``: one entry per object annotated at the view.

    :param boxes: per object, ``(cx, cy, w, h, angle_deg)`` or an ``OrientedBox`` message.
    :return: the message.
    """
    box_type = _types()[OUR_TYPES + 'OrientedBox']
    return _types()[OUR_TYPES + 'Detection'](
        header=header(stamp, frame_id),
        episode_id=episode_id,
        step=int(step),
        scene_id=scene_id,
        view_index=int(view_index),
        object_ids=np.asarray(object_ids, dtype=np.uint16).reshape(-1),
        scores=np.asarray(scores, dtype=np.float32).reshape(-1),
        identified=np.asarray(identified, dtype=bool).reshape(-1),
        boxes=[b if isinstance(b, box_type) else oriented_box(b) for b in boxes],
        threshold=float(threshold),
    )


def episode_event(
    stamp: int,
    event: int,
    *,
    episode_id: str,
    scene_id: str = '',
    target_ids: Sequence[int] = (),
    step: int = 0,
    view_index: int = 0,
    action_id: int = 0,
    reward: float = 0.0,
    identified: Sequence[bool] | None = None,
    success: bool = False,
    path_length: int = 0,
    policy: str = '',
    message: str = '',
) -> Any:
    """An ``EpisodeEvent``.

    :param stamp: header stamp, nanoseconds.
    :param event: :data:`START`, :data:`STEP`, :data:`END`, :data:`ERROR` or :data:`ABORTED`.
    :return: the message.
    """
    targets = np.asarray(target_ids, dtype=np.uint16).reshape(-1)
    flags = (
        np.zeros(targets.size, dtype=bool)
        if identified is None
        else np.asarray(identified, dtype=bool).reshape(-1)
    )
    return _types()[EPISODE_EVENT](
        header=header(stamp),
        episode_id=episode_id,
        event=int(event),
        scene_id=scene_id,
        target_ids=targets,
        step=int(step),
        view_index=int(view_index) & 0xFFFF,
        action_id=int(action_id),
        reward=float(reward),
        identified=flags,
        success=bool(success),
        path_length=int(path_length),
        policy=policy,
        message=message,
    )
