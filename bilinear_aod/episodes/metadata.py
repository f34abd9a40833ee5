"""rosbag2 bag metadata: QoS profiles and ``metadata.yaml`` (version 9, as Jazzy writes it).

Jazzy's rosbag2 writes the same metadata three times: ``metadata.yaml`` beside the ``.mcap``
(wrapped in ``rosbag2_bagfile_information``), an MCAP Metadata record named ``rosbag2`` with
the unwrapped text under ``serialized_metadata``, and each channel's offered QoS as YAML text
in the channel metadata ``offered_qos_profiles``. The text here follows yaml-cpp's layout
(two-space indents, sequences indented under their key, keys in rosbag2's order) so a diff
against a Jazzy bag shows only values. Reading accepts versions 4 to 9 (QoS as integers in a
YAML string before version 9, as names in a YAML sequence from 9).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache, lru_cache
import os
from pathlib import Path
import re
from typing import Any

import yaml

from bilinear_aod.episodes.errors import NotABagError
from bilinear_aod.interfaces import QOS_DEPTH, QosProfile

_Loader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)


def load_yaml(text: str) -> Any:
    """Parse YAML safely, with libyaml where it is installed.

    :param text: the YAML text.
    :return: the parsed document.
    :raises yaml.YAMLError: where it does not parse.
    """
    return yaml.load(text, Loader=_Loader)


__all__ = [
    'INFINITE_DURATION',
    'METADATA_FILENAME',
    'BagMetadata',
    'FileInfo',
    'OfferedQos',
    'TopicInfo',
    'default_ros_distro',
    'dump_qos_profiles',
    'parse_qos_profiles',
    'read_metadata',
]

METADATA_FILENAME = 'metadata.yaml'
"""Name of the metadata file in a bag folder."""

INFINITE_DURATION = (9223372036, 854775807)
"""``RMW_DURATION_INFINITE`` as (sec, nsec): what Jazzy's graph reports for unset durations."""

# Integer values of the rmw QoS enums, for metadata before version 9.
_HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
_RELIABILITY = {
    0: 'system_default',
    1: 'reliable',
    2: 'best_effort',
    3: 'unknown',
    4: 'best_available',
}
_DURABILITY = {
    0: 'system_default',
    1: 'transient_local',
    2: 'volatile',
    3: 'unknown',
    4: 'best_available',
}
_LIVELINESS = {
    0: 'system_default',
    1: 'automatic',
    2: 'manual_by_node',
    3: 'manual_by_topic',
    4: 'unknown',
    5: 'best_available',
}


def default_ros_distro() -> str:
    """The ``ros_distro`` a new bag records: ``$ROS_DISTRO`` or ``jazzy``, the graph's distro.

    :return: the distro name.
    """
    return os.environ.get('ROS_DISTRO') or 'jazzy'


@dataclass(frozen=True)
class OfferedQos:
    """One offered QoS profile as a bag records it, with rmw's policy names (``keep_last``,
    ``reliable``...).

    The defaults are what the graph's publishers offer
    (:data:`~bilinear_aod.interfaces.DEFAULT_QOS`: RELIABLE, VOLATILE, KEEP_LAST 10) with the
    unset durations Jazzy reports as infinite; :meth:`of` records any other profile.
    """

    history: str = 'keep_last'
    """``keep_last``, ``keep_all``, ``system_default`` or ``unknown``."""
    depth: int = QOS_DEPTH
    """History depth (0 where the history is not ``keep_last``)."""
    reliability: str = 'reliable'
    """``reliable``, ``best_effort``, ``system_default``, ``best_available`` or ``unknown``."""
    durability: str = 'volatile'
    """``volatile``, ``transient_local``, ``system_default``, ``best_available`` or
    ``unknown``."""
    deadline: tuple[int, int] = INFINITE_DURATION
    """(sec, nsec)."""
    lifespan: tuple[int, int] = INFINITE_DURATION
    """(sec, nsec)."""
    liveliness: str = 'automatic'
    """``automatic``, ``manual_by_topic``, ``system_default``, ``best_available`` or
    ``unknown``."""
    liveliness_lease_duration: tuple[int, int] = INFINITE_DURATION
    """(sec, nsec)."""
    avoid_ros_namespace_conventions: bool = False
    """Whether the topic name bypasses the ``rt/`` prefix on the wire."""

    @classmethod
    def of(cls, profile: QosProfile) -> OfferedQos:
        """The record of a profile of the graph.

        :param profile: a reader's or writer's QoS.
        :return: what rosbag2 writes for a publisher with that QoS.
        """
        return cls(
            depth=profile.depth,
            reliability='reliable' if profile.reliable else 'best_effort',
            durability='transient_local' if profile.transient_local else 'volatile',
        )

    def to_dict(self) -> dict[str, Any]:
        """The version-9 mapping, in rosbag2's key order.

        :return: a dict ready for YAML.
        """
        return {
            'history': self.history,
            'depth': self.depth,
            'reliability': self.reliability,
            'durability': self.durability,
            'deadline': {'sec': self.deadline[0], 'nsec': self.deadline[1]},
            'lifespan': {'sec': self.lifespan[0], 'nsec': self.lifespan[1]},
            'liveliness': self.liveliness,
            'liveliness_lease_duration': {
                'sec': self.liveliness_lease_duration[0],
                'nsec': self.liveliness_lease_duration[1],
            },
            'avoid_ros_namespace_conventions': self.avoid_ros_namespace_conventions,
        }

    @classmethod
    def from_dict(cls, node: Mapping[str, Any]) -> OfferedQos:
        """Read one profile in either the version-9 (names) or the older (integers) form.

        :param node: the parsed YAML mapping.
        :return: the profile.
        :raises ValueError: for a mapping that is not a QoS profile.
        """

        def policy(key: str, table: Mapping[int, str]) -> str:
            value = node.get(key, 'unknown')
            if isinstance(value, bool) or not isinstance(value, int | str):
                raise ValueError(f'QoS {key} {value!r} is neither a name nor an rmw enum value')
            return table.get(value, 'unknown') if isinstance(value, int) else str(value)

        def duration(key: str) -> tuple[int, int]:
            value = node.get(key) or {}
            return int(value.get('sec', 0)), int(value.get('nsec', 0))

        return cls(
            history=policy('history', _HISTORY),
            depth=int(node.get('depth', 0)),
            reliability=policy('reliability', _RELIABILITY),
            durability=policy('durability', _DURABILITY),
            deadline=duration('deadline'),
            lifespan=duration('lifespan'),
            liveliness=policy('liveliness', _LIVELINESS),
            liveliness_lease_duration=duration('liveliness_lease_duration'),
            avoid_ros_namespace_conventions=bool(node.get('avoid_ros_namespace_conventions')),
        )


def parse_qos_profiles(node: Any) -> tuple[OfferedQos, ...]:
    """Parse ``offered_qos_profiles`` as any rosbag2 version stores it.

    :param node: a YAML text (channel metadata, metadata before version 9), a parsed sequence
        (version 9) or ``None``.
    :return: the profiles, empty where there are none.
    :raises ValueError: where the value is not a sequence of QoS mappings.
    """
    if node is None or node == '':
        return ()
    if isinstance(node, str):
        return _parse_qos_text(node)
    if not isinstance(node, list) or not all(isinstance(n, dict) for n in node):
        raise ValueError(f'offered_qos_profiles is not a sequence of QoS mappings: {node!r}')
    return tuple(OfferedQos.from_dict(n) for n in node)


@cache
def _parse_qos_text(text: str) -> tuple[OfferedQos, ...]:
    node = yaml.load(text, Loader=_Loader)
    return () if node is None else parse_qos_profiles(node)


# -- YAML text in yaml-cpp's layout --------------------------------------------------------

_PLAIN = re.compile(r'[A-Za-z0-9_./][A-Za-z0-9_./:+\-]*')


@lru_cache(maxsize=4096)
def _plain(text: str) -> bool:
    """Whether ``text`` can be written unquoted and reads back as the same string."""
    return bool(_PLAIN.fullmatch(text)) and yaml.load(text, Loader=_Loader) == text


def _scalar(value: Any) -> str:
    if value is None:
        return '~'
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, int):
        return str(value)
    text = str(value)
    if _plain(text):
        return text
    # A double-quoted YAML scalar with JSON escapes (YAML is a superset of JSON here).
    out = ['"']
    for ch in text:
        if ch in '"\\':
            out.append('\\' + ch)
        elif ch == '\n':
            out.append('\\n')
        elif ch == '\t':
            out.append('\\t')
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f'\\x{ord(ch):02x}')
        else:
            out.append(ch)
    out.append('"')
    return ''.join(out)


def _emit(node: Any, indent: int, out: list[str]) -> None:
    """Append the block lines of a mapping or sequence ``node`` at ``indent`` spaces."""
    pad = ' ' * indent
    if isinstance(node, Mapping):
        for key, value in node.items():
            if isinstance(value, Mapping | list) and value:
                out.append(f'{pad}{key}:')
                _emit(value, indent + 2, out)
            elif isinstance(value, list):
                out.append(f'{pad}{key}: []')
            elif isinstance(value, Mapping):
                out.append(f'{pad}{key}: {{}}')
            else:
                out.append(f'{pad}{key}: {_scalar(value)}')
    else:
        for item in node:
            if isinstance(item, Mapping) and item:
                sub: list[str] = []
                _emit(item, indent + 2, sub)
                first = sub[0]
                out.append(f'{pad}- {first[indent + 2 :]}')
                out.extend(sub[1:])
            else:
                out.append(f'{pad}- {_scalar(item)}')


def _dump(node: Any, indent: int = 0) -> str:
    lines: list[str] = []
    _emit(node, indent, lines)
    return '\n'.join(lines)


def dump_qos_profiles(profiles: Iterable[OfferedQos]) -> str:
    """The channel-metadata text of ``offered_qos_profiles`` (version 9, yaml-cpp layout).

    :param profiles: the offered profiles.
    :return: YAML text without a trailing newline, ``[]`` where there are none.
    """
    items = [p.to_dict() for p in profiles]
    return _dump(items) if items else '[]'


@dataclass(frozen=True)
class TopicInfo:
    """One entry of ``topics_with_message_count``."""

    name: str
    """Absolute topic name, e.g. ``/aod/image``."""
    typename: str
    """Full type name, e.g. ``sensor_msgs/msg/Image``."""
    message_count: int = 0
    """Messages recorded on it."""
    serialization_format: str = 'cdr'
    """``cdr`` for every ROS 2 RMW."""
    offered_qos_profiles: tuple[OfferedQos, ...] = ()
    """The publishers' offered QoS."""
    type_description_hash: str = ''
    """``RIHS01_<64 hex>``; empty in bags older than version 7."""


@dataclass(frozen=True)
class FileInfo:
    """One entry of ``files``."""

    path: str
    """File name relative to the bag folder."""
    starting_time_ns: int
    """Log time of its first message."""
    duration_ns: int
    """Last minus first log time."""
    message_count: int
    """Messages in the file."""


@dataclass
class BagMetadata:
    """The content of ``metadata.yaml``."""

    relative_file_paths: list[str]
    """Storage files, relative to the bag folder."""
    starting_time_ns: int = 0
    """Earliest log time."""
    duration_ns: int = 0
    """Latest minus earliest log time."""
    message_count: int = 0
    """All messages."""
    topics: list[TopicInfo] = field(default_factory=list)
    """``topics_with_message_count``, in registration order."""
    files: list[FileInfo] = field(default_factory=list)
    """Per-file statistics."""
    custom_data: dict[str, str] = field(default_factory=dict)
    """Free key/value strings."""
    ros_distro: str = field(default_factory=default_ros_distro)
    """The distro it was recorded under."""
    version: int = 9
    """rosbag2 metadata version."""
    storage_identifier: str = 'mcap'
    """Storage plugin name."""
    compression_format: str = ''
    """Empty: MCAP compresses chunks itself (rosbag2's file/message compression unused)."""
    compression_mode: str = ''
    """Empty, see :attr:`compression_format`."""

    def to_node(self) -> dict[str, Any]:
        """The mapping rosbag2 serialises, keys in rosbag2's order.

        :return: a dict ready for YAML.
        """
        return {
            'version': self.version,
            'storage_identifier': self.storage_identifier,
            'duration': {'nanoseconds': self.duration_ns},
            'starting_time': {'nanoseconds_since_epoch': self.starting_time_ns},
            'message_count': self.message_count,
            'topics_with_message_count': [
                {
                    'topic_metadata': {
                        'name': t.name,
                        'type': t.typename,
                        'serialization_format': t.serialization_format,
                        'offered_qos_profiles': [q.to_dict() for q in t.offered_qos_profiles],
                        'type_description_hash': t.type_description_hash,
                    },
                    'message_count': t.message_count,
                }
                for t in self.topics
            ],
            'compression_format': self.compression_format,
            'compression_mode': self.compression_mode,
            'relative_file_paths': list(self.relative_file_paths),
            'files': [
                {
                    'path': f.path,
                    'starting_time': {'nanoseconds_since_epoch': f.starting_time_ns},
                    'duration': {'nanoseconds': f.duration_ns},
                    'message_count': f.message_count,
                }
                for f in self.files
            ],
            'custom_data': dict(self.custom_data) or None,
            'ros_distro': self.ros_distro,
        }

    def serialized(self) -> str:
        """The unwrapped text, as Jazzy stores it in the MCAP ``rosbag2`` metadata record.

        :return: YAML text.
        """
        return _dump(self.to_node()) + '\n'

    def to_yaml(self) -> str:
        """The text of ``metadata.yaml``.

        :return: YAML text wrapped in ``rosbag2_bagfile_information``.
        """
        return 'rosbag2_bagfile_information:\n' + _dump(self.to_node(), indent=2) + '\n'

    def write(self, folder: str | Path) -> Path:
        """Write ``metadata.yaml`` into ``folder`` atomically (temporary file, then rename).

        :param folder: the bag folder.
        :return: the file written.
        """
        path = Path(folder) / METADATA_FILENAME
        tmp = path.with_name(path.name + '.tmp')
        tmp.write_text(self.to_yaml(), encoding='utf-8')
        tmp.replace(path)
        return path

    @classmethod
    def from_node(cls, node: Mapping[str, Any]) -> BagMetadata:
        """Read the mapping of any version from 4 to 9.

        :param node: the parsed ``rosbag2_bagfile_information`` mapping (or the unwrapped
            ``serialized_metadata``).
        :return: the metadata.
        :raises ValueError: where a required field is missing or malformed.
        """
        try:
            version = int(node['version'])
            topics = []
            for entry in node.get('topics_with_message_count') or []:
                meta = entry['topic_metadata']
                topics.append(
                    TopicInfo(
                        name=str(meta['name']),
                        typename=str(meta['type']),
                        message_count=int(entry.get('message_count', 0)),
                        serialization_format=str(meta.get('serialization_format', 'cdr')),
                        offered_qos_profiles=parse_qos_profiles(meta.get('offered_qos_profiles')),
                        type_description_hash=str(meta.get('type_description_hash') or ''),
                    )
                )
            files = [
                FileInfo(
                    path=str(f['path']),
                    starting_time_ns=int(f['starting_time']['nanoseconds_since_epoch']),
                    duration_ns=int(f['duration']['nanoseconds']),
                    message_count=int(f['message_count']),
                )
                for f in node.get('files') or []
            ]
            return cls(
                relative_file_paths=[str(p) for p in node.get('relative_file_paths') or []],
                starting_time_ns=int(node['starting_time']['nanoseconds_since_epoch']),
                duration_ns=int(node['duration']['nanoseconds']),
                message_count=int(node['message_count']),
                topics=topics,
                files=files,
                custom_data={str(k): str(v) for k, v in (node.get('custom_data') or {}).items()},
                ros_distro=str(node.get('ros_distro') or ''),
                version=version,
                storage_identifier=str(node.get('storage_identifier', '')),
                compression_format=str(node.get('compression_format') or ''),
                compression_mode=str(node.get('compression_mode') or ''),
            )
        except (KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f'missing or malformed field {exc}') from exc


def read_metadata(folder: str | Path) -> BagMetadata:
    """Read a bag folder's ``metadata.yaml``.

    :param folder: the bag folder.
    :return: the metadata.
    :raises NotABagError: where the file does not parse as rosbag2 metadata.
    :raises FileNotFoundError: where there is no ``metadata.yaml``.
    """
    path = Path(folder) / METADATA_FILENAME
    text = path.read_text(encoding='utf-8')
    try:
        doc = yaml.load(text, Loader=_Loader)
        if not isinstance(doc, dict) or 'rosbag2_bagfile_information' not in doc:
            raise ValueError('no rosbag2_bagfile_information mapping')
        return BagMetadata.from_node(doc['rosbag2_bagfile_information'])
    except (yaml.YAMLError, ValueError) as exc:
        raise NotABagError(path, f'not rosbag2 metadata ({exc})') from exc


def topic_infos_by_name(topics: Sequence[TopicInfo]) -> dict[str, TopicInfo]:
    """Index topic entries by name.

    :param topics: entries.
    :return: name -> entry.
    """
    return {t.name: t for t in topics}
