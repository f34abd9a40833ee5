"""The message types and topics of the graph, from their one source: the ``.msg`` files.

Our own types are read from ``bilinear_aod_interfaces/msg/*.msg`` (shipped inside this package
as ``bilinear_aod/interfaces/msg``) and registered, together with the standard Jazzy
definitions (``std_msgs``, ``sensor_msgs``, ``builtin_interfaces``), in one rosbags typestore.
Everything that needs a type (the Cyclone DDS runner's IDL structs, the recorder's MCAP
schemas, the RIHS01 type hashes in USER_DATA, ``msgs_docs/``) derives it from here.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path
import re
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg
from rosbags.typesys import get_typestore as _rosbags_typestore
from rosbags.typesys.store import Typestore

from bilinear_aod.interfaces.errors import UnknownTopicError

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
    'QosProfile',
    'TopicSpec',
    'cdr_deserialize',
    'cdr_serialize',
    'msg_names',
    'msgdef',
    'rihs01',
    'topic',
    'typestore',
]

INTERFACES_PACKAGE = 'bilinear_aod_interfaces'
"""ROS package name of our messages; their full names are ``bilinear_aod_interfaces/msg/X``."""

OUR_TYPES = INTERFACES_PACKAGE + '/msg/'
"""The prefix of our full type names: ``OUR_TYPES + 'NextView'``."""

NAMESPACE = '/aod'
"""The namespace the graph's relative topic names resolve in (they remap)."""
ROS_NAME = re.compile(r'(/[A-Za-z_][A-Za-z0-9_]*)+')
"""An absolute ROS name (topic or namespace): ``/`` then parts ``[A-Za-z_][A-Za-z0-9_]*``."""

QOS_DEPTH = 10
"""KEEP_LAST depth of every reader and writer of the graph (rclpy's ``qos_profile`` integer)."""

MSG_DIR = Path(__file__).resolve().parent / 'msg'
"""Folder of the ``.msg`` files (a link to ``ros2_ws/src/bilinear_aod_interfaces/msg``)."""


def msg_names() -> list[str]:
    """Full names (``pkg/msg/Name``) of our message types, sorted.

    :return: one name per ``.msg`` file in :data:`MSG_DIR`.
    """
    return sorted(OUR_TYPES + p.stem for p in MSG_DIR.glob('*.msg'))


@cache
def typestore() -> Typestore:
    """The Jazzy typestore with our messages registered.

    :return: a rosbags :class:`Typestore`, built once per process.
    """
    store = _rosbags_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for name in msg_names():
        text = (MSG_DIR / f'{name.rsplit("/", 1)[1]}.msg').read_text(encoding='utf-8')
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def msgdef(typename: str) -> str:
    """The ``ros2msg`` schema text of a type, with its dependencies, as rosbag2 writes it.

    :param typename: full type name, e.g. ``sensor_msgs/msg/Image``.
    :return: the definition followed by ``MSG:`` sections for every nested type.
    """
    return typestore().generate_msgdef(typename, ros_version=2)[0]


def rihs01(typename: str) -> str:
    """The type's REP-2011 hash, ``RIHS01_<64 hex>``, as Jazzy puts in USER_DATA.

    :param typename: full type name.
    :return: the hash string.
    """
    return typestore().hash_rihs01(typename)


def cdr_serialize(msg: object, typename: str) -> bytes:
    """Serialise a typestore message object to CDR (little endian, XCDR1 header).

    :param msg: an instance of ``typestore().types[typename]``.
    :param typename: its full type name.
    :return: the payload as ROS 2 puts it on the wire and in bags.
    """
    return bytes(typestore().serialize_cdr(msg, typename))


def cdr_deserialize(data: bytes | memoryview, typename: str) -> Any:
    """Deserialise a CDR payload into a typestore message object.

    :param data: the payload.
    :param typename: its full type name.
    :return: an instance of ``typestore().types[typename]``.
    """
    return typestore().deserialize_cdr(data, typename)


@dataclass(frozen=True)
class QosProfile:
    """The QoS of one reader or writer, in the terms of an rclpy ``QoSProfile``."""

    reliable: bool = True
    """RELIABLE (the rclpy default) or BEST_EFFORT. A best-effort writer never matches a
    reliable reader."""
    depth: int = QOS_DEPTH
    """KEEP_LAST depth (rclpy's ``qos_profile`` integer)."""
    transient_local: bool = False
    """TRANSIENT_LOCAL durability (late joiners get the last ``depth`` samples) or VOLATILE."""

    def __post_init__(self) -> None:
        if self.depth < 1:
            raise ValueError(f'QoS depth must be at least 1, not {self.depth}')


DEFAULT_QOS = QosProfile()
"""RELIABLE, VOLATILE, KEEP_LAST 10: rclpy's default, and it matches sensor-data readers too."""

SENSOR_DATA_QOS = QosProfile(reliable=False, depth=5)
"""rclpy's ``qos_profile_sensor_data``: BEST_EFFORT, KEEP_LAST 5."""


@dataclass(frozen=True)
class TopicSpec:
    """One topic of the graph: the contract shared by nodes, recorder, docs and tests."""

    name: str
    """Name relative to the node namespace (the graph runs in ``/aod``), e.g. ``image``."""
    typename: str
    """Full ROS type name, e.g. ``sensor_msgs/msg/Image``."""
    publishers: tuple[str, ...]
    """Nodes that publish it."""
    subscribers: tuple[str, ...]
    """Nodes that subscribe to it."""
    description: str
    """What it carries, one sentence."""

    @property
    def ros_name(self) -> str:
        """Absolute ROS topic name in the default namespace, e.g. ``/aod/image``."""
        return f'{NAMESPACE}/{self.name}'

    @property
    def dds_name(self) -> str:
        """DDS topic name as the ROS 2 RMWs name it, e.g. ``rt/aod/image``."""
        return f'rt{NAMESPACE}/{self.name}'


TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec(
        'view_request',
        OUR_TYPES + 'ViewRequest',
        ('policy', 'user'),
        ('viewpoint_server', 'episode_recorder'),
        'Start or teleoperation request for one view of one scene.',
    ),
    TopicSpec(
        'next_view',
        OUR_TYPES + 'NextView',
        ('policy',),
        ('viewpoint_server', 'episode_recorder'),
        "The policy's action, the view it asks for next, and the Q-values behind it.",
    ),
    TopicSpec(
        'image',
        'sensor_msgs/msg/Image',
        ('viewpoint_server',),
        ('detector_stub', 'policy', 'episode_recorder'),
        'The camera image at the served view, rgb8.',
    ),
    TopicSpec(
        'viewpoint',
        OUR_TYPES + 'Viewpoint',
        ('viewpoint_server',),
        ('detector_stub', 'policy', 'episode_recorder'),
        'Scene, view index, elevation and azimuth of the served view; same stamp as the image.',
    ),
    TopicSpec(
        'detection',
        OUR_TYPES + 'Detection',
        ('detector_stub',),
        ('policy', 'episode_recorder'),
        'Identification scores, flags and oriented boxes of every object in the served view.',
    ),
    TopicSpec(
        'episode',
        OUR_TYPES + 'EpisodeEvent',
        ('policy', 'viewpoint_server'),
        ('policy', 'episode_recorder'),
        'Episode start, steps and end with success and path length; errors and aborts.',
    ),
)
"""Every topic of the graph, in data-flow order."""


def topic(name: str) -> TopicSpec:
    """Look up a topic by its relative name.

    :param name: e.g. ``'image'`` or ``'/aod/image'``.
    :return: its spec.
    :raises UnknownTopicError: for a topic the graph does not have.
    """
    short = name.removeprefix(NAMESPACE + '/').lstrip('/')
    for spec in TOPICS:
        if spec.name == short:
            return spec
    raise UnknownTopicError(name, [t.name for t in TOPICS])
