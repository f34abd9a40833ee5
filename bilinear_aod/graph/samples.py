"""Deterministic example messages of any graph type, for tests, probes and benchmarks.

:func:`example_message` fills every member of a type from a seed, generically from the
typestore's definition, so that two processes (or a process and a recording) can build the
same message independently and compare it with what travelled. :func:`summary` turns a
message into plain JSON values, image data as a size and a CRC-32 (the format the Fast DDS
interop program prints).
"""

from __future__ import annotations

from typing import Any
import zlib

import numpy as np

from bilinear_aod.interfaces import typestore
from bilinear_aod.interfaces.codec import WireField, wire_fields

__all__ = ['example_image', 'example_message', 'summary']

_INT_RANGES: dict[str, tuple[int, int]] = {
    'int8': (-(2**7), 2**7 - 1),
    'uint8': (0, 2**8 - 1),
    'byte': (0, 2**8 - 1),
    'char': (0, 2**8 - 1),
    'int16': (-(2**15), 2**15 - 1),
    'uint16': (0, 2**16 - 1),
    'int32': (-(2**31), 2**31 - 1),
    'uint32': (0, 2**32 - 1),
    'int64': (-(2**63), 2**63 - 1),
    'uint64': (0, 2**64 - 1),
}
_DTYPES: dict[str, Any] = {
    'bool': np.bool_,
    'float32': np.float32,
    'float64': np.float64,
    **{name: np.dtype(name if name not in ('byte', 'char') else 'uint8') for name in _INT_RANGES},
}


def _scalar(rng: np.random.Generator, element: str, string_bound: int) -> Any:
    if element == 'string':
        length = int(rng.integers(0, min(string_bound or 12, 12) + 1))
        alphabet = 'abcdefghijklmnopqrstuvwxyz0123456789_-é'
        return ''.join(alphabet[int(i)] for i in rng.integers(0, len(alphabet), length))
    if element == 'bool':
        return bool(rng.integers(0, 2))
    if element in ('float32', 'float64'):
        value = float(rng.uniform(-1000.0, 1000.0))
        return float(np.float32(value)) if element == 'float32' else value
    low, high = _INT_RANGES[element]
    return int(rng.integers(low, high, endpoint=True, dtype=np.uint64 if low == 0 else np.int64))


def _value(rng: np.random.Generator, field: WireField, max_items: int) -> Any:
    if field.container == 'array':
        count = field.length
    elif field.container == 'sequence':
        limit = min(field.length, max_items) if field.length else max_items
        count = int(rng.integers(0, limit + 1))
    else:
        if field.nested:
            return _build(rng, field.element, max_items)
        return _scalar(rng, field.element, field.string_bound)
    if field.nested:
        return [_build(rng, field.element, max_items) for _ in range(count)]
    if field.element == 'string':
        return [_scalar(rng, 'string', field.string_bound) for _ in range(count)]
    values = [_scalar(rng, field.element, 0) for _ in range(count)]
    return np.array(values, dtype=_DTYPES[field.element])


def _build(rng: np.random.Generator, typename: str, max_items: int) -> Any:
    values = {f.name: _value(rng, f, max_items) for f in wire_fields(typename)}
    if typename == 'builtin_interfaces/msg/Time':
        values['nanosec'] %= 10**9  # a valid stamp, so that tools that check it accept it
    return typestore().types[typename](**values)


def example_message(typename: str, seed: int = 0, *, max_items: int = 6) -> Any:
    """A message of any type with every member filled from ``seed``.

    :param typename: full ROS type name.
    :param seed: the same seed gives the same message, in any process.
    :param max_items: longest unbounded sequence.
    :return: an instance of ``typestore().types[typename]``.
    """
    if typename == 'sensor_msgs/msg/Image':
        return example_image(8, 6, seed)
    return _build(np.random.default_rng(seed), typename, max_items)


def example_image(width: int, height: int, seed: int = 0, *, frame_id: str = 'camera') -> Any:
    """An ``rgb8`` image of random pixels, as the viewpoint server publishes them.

    :param width: pixels.
    :param height: pixels.
    :param seed: the same seed gives the same image.
    :param frame_id: header frame id.
    :return: a ``sensor_msgs/msg/Image``.
    """
    if width < 1 or height < 1:
        raise ValueError(f'image size must be positive, not {width}x{height}')
    rng = np.random.default_rng(seed)
    types = typestore().types
    stamp = types['builtin_interfaces/msg/Time'](
        sec=int(rng.integers(0, 2**31)), nanosec=int(rng.integers(0, 10**9))
    )
    return types['sensor_msgs/msg/Image'](
        header=types['std_msgs/msg/Header'](stamp=stamp, frame_id=frame_id),
        height=height,
        width=width,
        encoding='rgb8',
        is_bigendian=0,
        step=3 * width,
        data=rng.integers(0, 256, 3 * width * height, dtype=np.uint8),
    )


def summary(msg: Any, typename: str) -> dict[str, Any]:
    """A message as plain JSON values.

    ``uint8``/``byte``/``char`` arrays become ``<name>_size`` and ``<name>_crc32`` (zlib's
    CRC-32), other arrays lists; nested messages are flattened only for ``std_msgs/Header``
    (``stamp`` and ``frame_id`` at top level), as the Fast DDS interop program prints them.

    :param msg: a message object.
    :param typename: its full type name.
    :return: a dict of member names to JSON values.
    """
    out: dict[str, Any] = {}
    for field in wire_fields(typename):
        value = getattr(msg, field.name)
        if field.nested and field.element == 'std_msgs/msg/Header' and not field.container:
            out['stamp'] = {'sec': value.stamp.sec, 'nanosec': value.stamp.nanosec}
            out['frame_id'] = value.frame_id
        elif field.nested:
            items = value if field.container else [value]
            flat = [summary(v, field.element) for v in items]
            out[field.name] = flat if field.container else flat[0]
        elif field.container and field.element in ('uint8', 'byte', 'char'):
            data = np.asarray(value, dtype=np.uint8)
            out[f'{field.name}_size'] = int(data.size)
            out[f'{field.name}_crc32'] = zlib.crc32(data.tobytes())
        elif field.container and field.element != 'string':
            out[field.name] = np.asarray(value).tolist()
        else:
            out[field.name] = list(value) if field.container else value
    return out
