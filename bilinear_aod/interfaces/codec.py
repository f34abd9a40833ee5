"""The wire codec of the graph's messages, driven by the typestore's field definitions.

- :func:`wire_fields` lists the members of a type as the wire sees them (constants are not
  members), which is all a transport needs to map typestore objects to its own classes (the
  DDS adapter's IdlStructs, the rclpy adapter's message classes) without naming a type;
- :func:`encode` and :func:`decode` are rosbags' CDR serialiser: XCDR1 little endian, final
  types, every primitive array (``uint8[] data`` of an image included) as one buffer, the same
  bytes as the ROS 2 RMWs put on the wire and rosbag2 writes into bags;
- :func:`messages_equal` compares two message objects member by member.

ROS 2 maps ``.msg`` types to IDL as rosidl does (:data:`ROS_TO_IDL`): ``bool`` -> ``boolean``,
``byte`` -> ``octet``, ``char`` -> ``uint8``, ``float32``/``float64`` -> ``float``/``double``,
``string`` and ``string<=N`` -> ``string``/``string<N>``, ``T[N]`` -> array, ``T[]``/``T[<=N]``
-> ``sequence<T>``/``sequence<T, N>``. ``wstring`` is not supported (rosbags cannot read it).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
import struct
from typing import Any, Literal

import numpy as np
from rosbags.serde import SerdeError
from rosbags.typesys.base import Nodetype

from bilinear_aod.interfaces.errors import UnsupportedTypeError, WireError
from bilinear_aod.interfaces.types import TOPICS, cdr_deserialize, cdr_serialize, typestore

__all__ = [
    'NUMPY_DTYPES',
    'OCTETS',
    'ROS_TO_IDL',
    'WireField',
    'constants',
    'decode',
    'dds_typename',
    'dependencies',
    'encode',
    'graph_typenames',
    'messages_equal',
    'prepare',
    'wire_fields',
]

ROS_TO_IDL: dict[str, str] = {
    'bool': 'boolean',
    'byte': 'octet',
    'char': 'uint8',
    'int8': 'int8',
    'uint8': 'uint8',
    'int16': 'int16',
    'uint16': 'uint16',
    'int32': 'int32',
    'uint32': 'uint32',
    'int64': 'int64',
    'uint64': 'uint64',
    'float32': 'float',
    'float64': 'double',
    'string': 'string',
}
"""IDL name of every ``.msg`` primitive type, as rosidl_adapter translates them."""

NUMPY_DTYPES: dict[str, type] = {
    'bool': np.bool_,
    'byte': np.uint8,
    'char': np.uint8,
    'int8': np.int8,
    'uint8': np.uint8,
    'int16': np.int16,
    'uint16': np.uint16,
    'int32': np.int32,
    'uint32': np.uint32,
    'int64': np.int64,
    'uint64': np.uint64,
    'float32': np.float32,
    'float64': np.float64,
}
"""The numpy dtype of every ``.msg`` primitive type but ``string``."""

OCTETS = frozenset({'uint8', 'byte', 'char'})
"""The primitive types that are one byte on the wire."""


@dataclass(frozen=True)
class WireField:
    """One member of a message type as the wire sees it."""

    name: str
    """Member name, as in the ``.msg`` file."""
    element: str
    """ROS primitive type (``'uint16'``, ``'string'``...) or the full name of a nested type."""
    nested: bool
    """Whether :attr:`element` is a message type."""
    string_bound: int
    """For string elements, the bound of ``string<=N`` (0: unbounded)."""
    container: Literal['', 'array', 'sequence']
    """``''`` for a single value, ``'array'`` for ``T[N]``, ``'sequence'`` for ``T[]``."""
    length: int
    """Array length, or sequence bound (0: unbounded)."""

    @property
    def msg_type(self) -> str:
        """The type as a ``.msg`` file writes it, e.g. ``uint16[]``, ``std_msgs/Header``."""
        if self.nested:
            pkg, _, name = self.element.split('/')
            base = f'{pkg}/{name}'
        elif self.element == 'string' and self.string_bound:
            base = f'string<={self.string_bound}'
        else:
            base = self.element
        if self.container == 'array':
            return f'{base}[{self.length}]'
        if self.container == 'sequence':
            return f'{base}[<={self.length}]' if self.length else f'{base}[]'
        return base


def dds_typename(typename: str) -> str:
    """The DDS type name of a ROS message type.

    :param typename: full ROS name, e.g. ``sensor_msgs/msg/Image``.
    :return: e.g. ``sensor_msgs::msg::dds_::Image_``.
    :raises ValueError: for a name that is not ``pkg/msg/Name``.
    """
    parts = typename.split('/')
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        raise ValueError(f'{typename!r} is not a full message type name (pkg/msg/Name)')
    return f'{parts[0]}::msg::dds_::{parts[2]}_'


def _element(typename: str, field: str, node: tuple[Any, Any]) -> tuple[str, bool, int]:
    kind, detail = node
    if kind == Nodetype.BASE:
        base, bound = detail
        if base == 'string' or base in NUMPY_DTYPES:
            return base, False, int(bound)
        raise UnsupportedTypeError(typename, field, f'primitive type {base!r}')
    if kind == Nodetype.NAME:
        if detail not in typestore().fielddefs:
            what = 'wstring' if detail.endswith('/wstring') else f'unknown type {detail!r}'
            raise UnsupportedTypeError(typename, field, what)
        return detail, True, 0
    raise UnsupportedTypeError(typename, field, 'a nested array')


@cache
def wire_fields(typename: str) -> tuple[WireField, ...]:
    """The members of a type, in wire order.

    :param typename: full ROS type name, registered in the typestore.
    :return: one :class:`WireField` per member (constants are not members).
    :raises KeyError: for a type the typestore does not have.
    :raises UnsupportedTypeError: for a member that has no DDS mapping here.
    """
    _, fields = typestore().fielddefs[typename]
    out = []
    for name, (kind, detail) in fields:
        if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            sub, length = detail
            element, nested, bound = _element(typename, name, sub)
            container: Literal['', 'array', 'sequence'] = (
                'array' if kind == Nodetype.ARRAY else 'sequence'
            )
        else:
            element, nested, bound = _element(typename, name, (kind, detail))
            container, length = '', 0
        out.append(WireField(name, element, nested, bound, container, int(length)))
    return tuple(out)


def constants(typename: str) -> tuple[tuple[str, str, Any], ...]:
    """The constants a type declares.

    :param typename: full ROS type name.
    :return: ``(name, ros_type, value)`` in declaration order.
    """
    consts, _ = typestore().fielddefs[typename]
    return tuple((name, ros_type, value) for name, ros_type, value in consts)


@cache
def dependencies(typename: str) -> tuple[str, ...]:
    """The type and every type nested in it, each after the types it uses.

    :param typename: full ROS type name.
    :return: full type names, ``typename`` last.
    """
    order: list[str] = []
    for field in wire_fields(typename):
        if field.nested:
            order.extend(t for t in dependencies(field.element) if t not in order)
    order.append(typename)
    return tuple(order)


def graph_typenames() -> tuple[str, ...]:
    """Every type reachable from :data:`~bilinear_aod.interfaces.TOPICS`, dependencies first.

    :return: full type names, each once.
    """
    order: list[str] = []
    for spec in TOPICS:
        order.extend(t for t in dependencies(spec.typename) if t not in order)
    return tuple(order)


def prepare(typename: str) -> None:
    """Build the type's serialisers now (rosbags generates and compiles them on first use, tens
    of milliseconds for the graph's types), so that a node's first message does not wait for
    it. Endpoints call it when they are created.

    :param typename: a full type name; one the typestore does not know is left to
        :func:`encode` / :func:`decode` to report.
    """
    if typename in typestore().types:
        typestore().get_msgdef(typename)


def encode(msg: Any, typename: str) -> bytes:
    """Serialise a message object to the payload the Bus writes.

    XCDR1 little endian with the ``00 01 00 00`` header, zero-padded to a multiple of 4 bytes
    as rmw_cyclonedds_cpp and cyclonedds-python pad their samples. Primitive arrays (image data
    included) are copied as one buffer.

    :param msg: an instance of ``typestore().types[typename]``.
    :param typename: its full type name.
    :return: the payload.
    :raises WireError: when ``msg`` does not fit the type.
    """
    try:
        raw = cdr_serialize(msg, typename)
    except (SerdeError, AttributeError, TypeError, ValueError, KeyError, struct.error) as exc:
        raise WireError(typename, f'cannot serialise {type(msg).__name__}: {exc}') from exc
    pad = -len(raw) % 4
    return raw + b'\0' * pad if pad else raw


def decode(payload: bytes | memoryview, typename: str) -> Any:
    """Deserialise a payload into a message object.

    Primitive arrays come back as numpy arrays viewing one copy of ``payload`` (one memcpy,
    never element by element; read-only when ``payload`` is ``bytes``).

    :param payload: an XCDR1 payload with its header (up to 3 bytes of padding allowed).
    :param typename: the full type name it was written as.
    :return: an instance of ``typestore().types[typename]``.
    :raises WireError: for a payload that is not a valid sample of the type.
    """
    if len(payload) < 4 or bytes(payload[:2]) not in (b'\x00\x01', b'\x00\x00'):
        raise WireError(
            typename, f'payload does not start with a plain CDR header: {payload[:4]!r}'
        )
    try:
        return cdr_deserialize(payload, typename)
    except (SerdeError, IndexError, ValueError, UnicodeDecodeError) as exc:
        raise WireError(
            typename, f'cannot deserialise a {len(payload)}-byte payload: {exc}'
        ) from exc


def messages_equal(a: Any, b: Any, typename: str) -> bool:
    """Whether two message objects of one type hold the same values.

    Dataclass equality does not work on messages with numpy arrays; this compares member by
    member, arrays element-wise (NaN equal to NaN).

    :param a: a message object.
    :param b: another one.
    :param typename: their full type name.
    :return: ``True`` when every member is equal.
    """
    for field in wire_fields(typename):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if field.nested:
            xs, ys = (x, y) if field.container else ([x], [y])
            if len(xs) != len(ys) or not all(
                messages_equal(p, q, field.element) for p, q in zip(xs, ys)
            ):
                return False
        elif field.container and field.element != 'string':
            if not np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True):
                return False
        elif isinstance(x, float) and isinstance(y, float) and x != x and y != y:
            continue
        elif (list(x) if field.container else x) != (list(y) if field.container else y):
            return False
    return True
