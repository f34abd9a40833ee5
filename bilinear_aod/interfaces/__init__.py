"""The message layer: the graph's types, topics, codec and builders, from the ``.msg`` files.

Every adapter (the Cyclone DDS transport in :mod:`bilinear_aod.graph`, the rclpy package in
``ros2_ws``, the bags of :mod:`bilinear_aod.episodes`) and the node logic import this package,
and none of them imports another adapter. It is made of:

- :mod:`~bilinear_aod.interfaces.types`: the typestore (our ``.msg`` files registered with the
  standard Jazzy definitions), the RIHS01 hashes and ``ros2msg`` schemas, :data:`TOPICS`, the
  graph's namespace and QoS;
- :mod:`~bilinear_aod.interfaces.codec`: :func:`~bilinear_aod.interfaces.codec.wire_fields`,
  the CDR :func:`~bilinear_aod.interfaces.codec.encode` /
  :func:`~bilinear_aod.interfaces.codec.decode`, and message comparison;
- :mod:`~bilinear_aod.interfaces.messages`: the builders of every message, and the
  ``EpisodeEvent`` codes as the ``.msg`` file declares them.
"""

from __future__ import annotations

from bilinear_aod.interfaces.errors import (
    InterfaceError,
    UnknownTopicError,
    UnsupportedTypeError,
    WireError,
)
from bilinear_aod.interfaces.types import (
    DEFAULT_QOS,
    INTERFACES_PACKAGE,
    MSG_DIR,
    NAMESPACE,
    OUR_TYPES,
    QOS_DEPTH,
    ROS_NAME,
    SENSOR_DATA_QOS,
    TOPICS,
    QosProfile,
    TopicSpec,
    cdr_deserialize,
    cdr_serialize,
    msg_names,
    msgdef,
    rihs01,
    topic,
    typestore,
)

__all__ = [
    'DEFAULT_QOS',
    'INTERFACES_PACKAGE',
    'MSG_DIR',
    'NAMESPACE',
    'ROS_NAME',
    'OUR_TYPES',
    'QOS_DEPTH',
    'SENSOR_DATA_QOS',
    'TOPICS',
    'InterfaceError',
    'QosProfile',
    'TopicSpec',
    'UnknownTopicError',
    'UnsupportedTypeError',
    'WireError',
    'cdr_deserialize',
    'cdr_serialize',
    'msg_names',
    'msgdef',
    'rihs01',
    'topic',
    'typestore',
]
