# Copyright 2026 bilinear_aod developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
Convert between rclpy messages and the typestore messages of ``bilinear_aod``.

One generic converter, by field names, driven by the typestore's field definitions
(``bilinear_aod.interfaces.codec.wire_fields``), so nothing here names a message type. Primitive
arrays travel as one buffer both ways: an rclpy ``uint8[]`` sequence (``array.array('B')``,
an image's ``data``) becomes a numpy view of the same bytes, and a numpy array becomes an
``array.array`` built from its bytes in one copy. No rclpy import is needed here: the rclpy
message classes are found by name (``pkg.msg.Name``).
"""

import array
import importlib

from bilinear_aod.interfaces import typestore
from bilinear_aod.interfaces.codec import wire_fields
import numpy as np

__all__ = ['from_ros', 'ros_class', 'to_ros']

# rosidl's array.array type codes of the sequences of numeric types
TYPECODES = {
    'float32': 'f',
    'float64': 'd',
    'int8': 'b',
    'uint8': 'B',
    'int16': 'h',
    'uint16': 'H',
    'int32': 'i',
    'uint32': 'I',
    'int64': 'q',
    'uint64': 'Q',
}
_DTYPES = {name: np.dtype(name) for name in TYPECODES}
_DTYPES['bool'] = np.dtype(bool)


def ros_class(typename):
    """Return the rclpy message class of a full type name such as ``sensor_msgs/msg/Image``."""
    package, _, name = typename.split('/')
    return getattr(importlib.import_module(package + '.msg'), name)


def to_ros(msg, typename, cls=None):
    """
    Return the rclpy message equal to a typestore message.

    :param msg: the typestore message.
    :param typename: its full type name.
    :param cls: the rclpy class (looked up by name when omitted).
    """
    out = (cls or ros_class(typename))()
    for field in wire_fields(typename):
        value = getattr(msg, field.name)
        if field.nested and field.container:
            element = ros_class(field.element)
            value = [to_ros(v, field.element, element) for v in value]
        elif field.nested:
            value = to_ros(value, field.element, type(getattr(out, field.name)))
        elif field.container and field.element in TYPECODES:
            data = np.ascontiguousarray(value, dtype=_DTYPES[field.element])
            if field.container == 'array':
                value = data  # rosidl keeps fixed-size arrays as numpy arrays
            else:
                value = array.array(TYPECODES[field.element], data.tobytes())
        elif field.container:
            value = [bool(v) for v in value] if field.element == 'bool' else list(value)
        elif field.element == 'byte':
            value = bytes([int(value)])
        elif field.element == 'char':
            value = chr(int(value))
        elif isinstance(value, np.generic):
            value = value.item()  # rosidl setters check for Python scalars
        setattr(out, field.name, value)
    return out


def from_ros(msg, typename):
    """
    Return the typestore message equal to an rclpy message.

    :param msg: the rclpy message.
    :param typename: its full type name.
    """
    values = {}
    for field in wire_fields(typename):
        value = getattr(msg, field.name)
        if field.nested and field.container:
            value = [from_ros(v, field.element) for v in value]
        elif field.nested:
            value = from_ros(value, field.element)
        elif field.container and field.element in TYPECODES:
            dtype = _DTYPES[field.element]
            value = (
                np.frombuffer(value, dtype=dtype)
                if isinstance(value, array.array)
                else np.asarray(value, dtype=dtype)
            )
        elif field.container and field.element == 'bool':
            value = np.asarray(value, dtype=bool)
        elif field.container:
            value = list(value)
        elif field.element == 'byte':
            value = value[0] if isinstance(value, (bytes, bytearray)) else int(value)
        elif field.element == 'char':
            value = ord(value) if isinstance(value, str) else int(value)
        values[field.name] = value
    return typestore().types[typename](**values)
