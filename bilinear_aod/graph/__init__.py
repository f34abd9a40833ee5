"""The ROS-free runner's middleware: Cyclone DDS, wire-compatible with ROS 2 Jazzy.

- :mod:`bilinear_aod.graph.types` -- DDS type names, IdlStruct classes and the CDR codec of
  every graph message, derived from the typestore;
- :mod:`bilinear_aod.graph.dds` -- :class:`Bus`, one participant that publishes and subscribes
  typestore message objects on ``rt/<namespace>/<topic>`` with ROS 2 QoS and type hashes;
- :mod:`bilinear_aod.graph.idl` -- ROS-style IDL text of the same types, for ``fastddsgen``.
"""

from __future__ import annotations

from bilinear_aod.graph.dds import (
    DEFAULT_NAMESPACE,
    DEFAULT_QOS,
    SENSOR_DATA_QOS,
    Bus,
    DiscoveryRange,
    Publisher,
    QosProfile,
    Subscription,
    resolve_topic,
)
from bilinear_aod.graph.errors import (
    BusClosedError,
    GraphError,
    UnknownTopicError,
    UnsupportedTypeError,
    WireError,
)
from bilinear_aod.graph.types import (
    dds_typename,
    decode,
    encode,
    from_idl,
    graph_typenames,
    idl_struct,
    messages_equal,
    to_idl,
)

__all__ = [
    'DEFAULT_NAMESPACE',
    'DEFAULT_QOS',
    'SENSOR_DATA_QOS',
    'Bus',
    'BusClosedError',
    'DiscoveryRange',
    'GraphError',
    'Publisher',
    'QosProfile',
    'Subscription',
    'UnknownTopicError',
    'UnsupportedTypeError',
    'WireError',
    'dds_typename',
    'decode',
    'encode',
    'from_idl',
    'graph_typenames',
    'idl_struct',
    'messages_equal',
    'resolve_topic',
    'to_idl',
]
