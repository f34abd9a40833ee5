"""DDS types of the graph's messages, derived from the typestore, never declared by hand.

Every message type reachable from :data:`bilinear_aod.interfaces.TOPICS` gets, on first use, a
cyclonedds-python :class:`~cyclonedds.idl.IdlStruct` built from the typestore's field
definitions (:func:`idl_struct`): named :func:`~bilinear_aod.interfaces.codec.dds_typename`,
``final`` extensibility, so XCDR1 with the payload header ``00 01 00 00``, no optional members,
constants left out (they are not struct members in ROS 2's IDL either). The Bus uses it to
create DDS topics, so the type name and the XTypes type information Cyclone announces are those
of the ROS type; the payloads themselves go through the codec of
:mod:`bilinear_aod.interfaces.codec`.

The message objects of the project are the typestore's (rosbags) dataclasses; :func:`to_idl`
and :func:`from_idl` convert between them and IdlStruct instances for code that talks to
cyclonedds-python directly. That path is per element and slow for images: the Bus never
takes it.
"""

from __future__ import annotations

from functools import cache
from typing import Any

from cyclonedds.idl import IdlStruct, make_idl_struct
from cyclonedds.idl import types as idl
import numpy as np

from bilinear_aod.interfaces import typestore
from bilinear_aod.interfaces.codec import (
    NUMPY_DTYPES,
    OCTETS,
    WireField,
    dds_typename,
    wire_fields,
)

__all__ = ['from_idl', 'idl_struct', 'to_idl']

_CYCLONE: dict[str, Any] = {
    'bool': bool,
    'byte': idl.byte,
    'char': idl.uint8,
    'int8': idl.int8,
    'uint8': idl.uint8,
    'int16': idl.int16,
    'uint16': idl.uint16,
    'int32': idl.int32,
    'uint32': idl.uint32,
    'int64': idl.int64,
    'uint64': idl.uint64,
    'float32': idl.float32,
    'float64': idl.float64,
}


def _cyclone_type(field: WireField) -> Any:
    if field.nested:
        element: Any = idl_struct(field.element)
    elif field.element == 'string':
        element = idl.bounded_str[field.string_bound] if field.string_bound else str
    else:
        element = _CYCLONE[field.element]
    if field.container == 'array':
        return idl.array[element, field.length]
    if field.container == 'sequence':
        return idl.sequence[element, field.length] if field.length else idl.sequence[element]
    return element


@cache
def idl_struct(typename: str) -> type[IdlStruct]:
    """The cyclonedds-python struct of a ROS message type, built from the typestore.

    The class's DDS type name is :func:`dds_typename`; it is ``final`` and keyless, like the
    types of the ROS 2 RMWs. Built once per process.

    :param typename: full ROS type name.
    :return: the IdlStruct class (a dataclass with the ``.msg`` member names).
    :raises UnsupportedTypeError: for a member that has no DDS mapping here.
    """
    fields = {f.name: _cyclone_type(f) for f in wire_fields(typename)}
    return make_idl_struct(
        dds_typename(typename).rsplit('::', 1)[1], dds_typename(typename), fields
    )


def _to_idl_value(field: WireField, value: Any) -> Any:
    if field.nested:
        if field.container:
            return [to_idl(v, field.element) for v in value]
        return to_idl(value, field.element)
    if field.element == 'string':
        return list(value) if field.container else str(value)
    if field.container == 'array' and field.element in OCTETS:
        return np.asarray(value, dtype=np.uint8).tobytes()
    if field.container:
        return np.asarray(value, dtype=NUMPY_DTYPES[field.element]).tolist()
    return np.asarray(value, dtype=NUMPY_DTYPES[field.element]).item()


def to_idl(msg: Any, typename: str) -> IdlStruct:
    """Convert a typestore message object into an instance of :func:`idl_struct`.

    This is cyclonedds-python's generic path: arrays become Python lists, so it is slow for
    images; the Bus uses :func:`encode` instead.

    :param msg: an instance of ``typestore().types[typename]``.
    :param typename: its full type name.
    :return: the equivalent IdlStruct instance.
    """
    values = {f.name: _to_idl_value(f, getattr(msg, f.name)) for f in wire_fields(typename)}
    return idl_struct(typename)(**values)


def _from_idl_value(field: WireField, value: Any) -> Any:
    if field.nested:
        if field.container:
            return [from_idl(v, field.element) for v in value]
        return from_idl(value, field.element)
    if field.element == 'string':
        return list(value) if field.container else value
    if field.container == 'array' and field.element in OCTETS:
        return np.frombuffer(bytes(value), dtype=np.uint8).copy()
    if field.container:
        return np.asarray(value, dtype=NUMPY_DTYPES[field.element])
    return value


def from_idl(obj: IdlStruct, typename: str) -> Any:
    """Convert an instance of :func:`idl_struct` into a typestore message object.

    :param obj: the IdlStruct instance.
    :param typename: its full ROS type name.
    :return: an instance of ``typestore().types[typename]``.
    """
    values = {f.name: _from_idl_value(f, getattr(obj, f.name)) for f in wire_fields(typename)}
    return typestore().types[typename](**values)
