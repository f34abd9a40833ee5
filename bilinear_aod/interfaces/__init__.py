"""The message types of the graph, from their one source: the ``.msg`` files.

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
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg
from rosbags.typesys import get_typestore as _rosbags_typestore
from rosbags.typesys.store import Typestore

__all__ = [
    'INTERFACES_PACKAGE',
    'MSG_DIR',
    'TOPICS',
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

MSG_DIR = Path(__file__).resolve().parent / 'msg'
"""Folder of the ``.msg`` files (a link to ``ros2_ws/src/bilinear_aod_interfaces/msg``)."""


def msg_names() -> list[str]:
    """Full names (``pkg/msg/Name``) of our message types, sorted.

    :return: one name per ``.msg`` file in :data:`MSG_DIR`.
    """
    return sorted(f'{INTERFACES_PACKAGE}/msg/{p.stem}' for p in MSG_DIR.glob('*.msg'))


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
        return f'/aod/{self.name}'

    @property
    def dds_name(self) -> str:
        """DDS topic name as the ROS 2 RMWs name it, e.g. ``rt/aod/image``."""
        return f'rt/aod/{self.name}'


_OURS = INTERFACES_PACKAGE + '/msg/'

TOPICS: tuple[TopicSpec, ...] = (
    TopicSpec(
        'view_request',
        _OURS + 'ViewRequest',
        ('policy', 'user'),
        ('viewpoint_server', 'episode_recorder'),
        'Start or teleoperation request for one view of one scene.',
    ),
    TopicSpec(
        'next_view',
        _OURS + 'NextView',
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
        _OURS + 'Viewpoint',
        ('viewpoint_server',),
        ('detector_stub', 'policy', 'episode_recorder'),
        'Scene, view index, elevation and azimuth of the served view; same stamp as the image.',
    ),
    TopicSpec(
        'detection',
        _OURS + 'Detection',
        ('detector_stub',),
        ('policy', 'episode_recorder'),
        'Identification scores, flags and oriented boxes of every object in the served view.',
    ),
    TopicSpec(
        'episode',
        _OURS + 'EpisodeEvent',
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
    :raises KeyError: for a topic the graph does not have.
    """
    short = name.removeprefix('/aod/').lstrip('/')
    for spec in TOPICS:
        if spec.name == short:
            return spec
    raise KeyError(f'no topic {name!r} in the graph; known: {", ".join(t.name for t in TOPICS)}')
