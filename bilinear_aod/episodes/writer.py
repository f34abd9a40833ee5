"""Write episode logs as rosbag2 bags: a folder with ``metadata.yaml`` and one ``.mcap``.

The ``.mcap`` is what Jazzy's MCAP storage plugin writes (profile ``ros2``, ``ros2msg``
schemas from our ``.msg`` files, ``cdr`` messages, channel metadata ``offered_qos_profiles``
and ``topic_type_hash``, a ``rosbag2`` metadata record) with zstd chunks, chunk and data-section
CRCs, message indexes and a summary with statistics. It is written as it goes: each chunk is
handed to the operating system when it closes, so a process that dies loses at most the chunk
that was open. ``metadata.yaml`` and the summary are written by :meth:`BagWriter.finish`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
import os
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer

from bilinear_aod import __version__
from bilinear_aod.episodes.errors import BagExistsError, BagWriteError
from bilinear_aod.episodes.metadata import (
    BagMetadata,
    FileInfo,
    OfferedQos,
    TopicInfo,
    default_ros_distro,
    dump_qos_profiles,
)
from bilinear_aod.interfaces import (
    DEFAULT_QOS,
    ROS_NAME,
    TOPICS,
    UnknownTopicError,
    cdr_serialize,
    msgdef,
    rihs01,
    typestore,
)

__all__ = ['DEFAULT_CHUNK_SIZE', 'DEFAULT_MAX_CHUNK_DURATION_NS', 'LIBRARY', 'BagWriter']

DEFAULT_CHUNK_SIZE = 256 * 1024
"""Uncompressed bytes after which a chunk closes: small, so that a crash loses little."""

DEFAULT_MAX_CHUNK_DURATION_NS = 1_000_000_000
"""Log-time span after which a chunk closes even if it is small (a slow topic)."""

LIBRARY = f'bilinear_aod/{__version__}; {LIBRARY_IDENTIFIER}'
"""The MCAP header's library string."""

_CDR_HEADERS = (b'\x00\x01', b'\x00\x00')  # little- and big-endian plain CDR


class _UnbufferedFile:
    """A file whose writes go straight to the OS.

    ``mcap.writer.Writer`` wraps raw files in a ``BufferedWriter``; this object is not one, so
    every finished chunk reaches the OS in the same call that wrote it.
    """

    def __init__(self, path: Path, fsync: bool) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0
        self._fsync = fsync

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        if self._fsync:
            os.fsync(self._fd)

    def close(self) -> None:
        if self._fd >= 0:
            if self._fsync:
                os.fsync(self._fd)
            os.close(self._fd)
            self._fd = -1


@dataclass
class _Topic:
    channel_id: int
    typename: str
    info: TopicInfo
    count: int = 0


def default_qos(topic: str) -> tuple[OfferedQos, ...]:
    """The QoS a graph topic's publishers offer (RELIABLE, VOLATILE, KEEP_LAST 10).

    :param topic: absolute topic name.
    :return: one profile per publisher kind.
    """
    del topic  # every topic of the graph uses the same profile (DESIGN section 3)
    return (OfferedQos.of(DEFAULT_QOS),)


class BagWriter:
    """Writes a rosbag2 bag (``metadata.yaml`` + one ``.mcap``) that Jazzy, rosbags and MCAP
    tools read.

    Use it as a context manager; leaving the block finishes the bag (also on an exception, so
    that what was written stays readable)::

        with BagWriter('bags/run1') as bag:
            bag.write(f'{NAMESPACE}/episode', event, log_time_ns)

    :param path: the bag folder to create; must not exist.
    :param chunk_size: uncompressed chunk size in bytes after which a chunk is closed.
    :param max_chunk_duration_ns: log-time span after which a chunk is closed; ``None`` for
        no limit.
    :param compression: ``'zstd'``, ``'lz4'`` or ``''`` (none).
    :param qos: offered QoS per topic; topics not named get :func:`default_qos`.
    :param custom_data: ``custom_data`` of ``metadata.yaml``.
    :param ros_distro: ``ros_distro`` of ``metadata.yaml``; default ``$ROS_DISTRO`` or
        ``jazzy``.
    :param fsync: also ``fsync`` after every chunk (survives power loss, not only a crash).
    :raises BagExistsError: if ``path`` exists.
    :raises ValueError: for an impossible setting.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        max_chunk_duration_ns: int | None = DEFAULT_MAX_CHUNK_DURATION_NS,
        compression: str = 'zstd',
        qos: Mapping[str, Sequence[OfferedQos]] | None = None,
        custom_data: Mapping[str, str] | None = None,
        ros_distro: str | None = None,
        fsync: bool = False,
    ) -> None:
        if chunk_size <= 0:
            raise ValueError(f'chunk_size must be positive, got {chunk_size}')
        if max_chunk_duration_ns is not None and max_chunk_duration_ns <= 0:
            raise ValueError(f'max_chunk_duration_ns must be positive: {max_chunk_duration_ns}')
        kinds = {
            'zstd': CompressionType.ZSTD,
            'lz4': CompressionType.LZ4,
            '': CompressionType.NONE,
        }
        if compression not in kinds:
            raise ValueError(f'compression must be one of {sorted(kinds)}, got {compression!r}')
        for key, value in (custom_data or {}).items():
            if not isinstance(key, str) or not isinstance(value, str):
                raise ValueError(f'custom_data must map str to str, got {key!r}: {value!r}')
        self._path = Path(path)
        if self._path.exists():
            raise BagExistsError(self._path)
        self._qos = {k: tuple(v) for k, v in (qos or {}).items()}
        self._custom_data = dict(custom_data or {})
        self._ros_distro = ros_distro if ros_distro is not None else default_ros_distro()
        self._max_chunk_ns = max_chunk_duration_ns
        self._path.mkdir(parents=True)
        self._mcap_path = self._path / f'{self._path.name}_0.mcap'
        self._file = _UnbufferedFile(self._mcap_path, fsync)
        stream: IO[Any] = self._file  # type: ignore[assignment]
        self._writer = Writer(
            stream,
            chunk_size=chunk_size,
            compression=kinds[compression],
            index_types=IndexType.ALL,
            enable_crcs=True,
            enable_data_crcs=True,
        )
        self._writer.start(profile='ros2', library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._count = 0
        self._start = 0
        self._end = 0
        self._chunk_start: int | None = None
        self._finished = False
        # Jazzy writes this record when it opens a bag and again when it closes it.
        self._writer.add_metadata(
            'rosbag2', {'serialized_metadata': self._metadata(final=False).serialized()}
        )

    @property
    def path(self) -> Path:
        """The bag folder."""
        return self._path

    @property
    def mcap_path(self) -> Path:
        """The ``.mcap`` file inside it."""
        return self._mcap_path

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self._count

    @property
    def finished(self) -> bool:
        """Whether :meth:`finish` has run."""
        return self._finished

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.finish()

    def add_topic(
        self,
        topic: str,
        typename: str | None = None,
        *,
        qos: Sequence[OfferedQos] | None = None,
        schema_text: str | None = None,
        schema_encoding: str = 'ros2msg',
        type_hash: str | None = None,
    ) -> None:
        """Register a topic before its first message (:meth:`write` does it for graph topics).

        :param topic: absolute ROS name, e.g. ``/aod/image``.
        :param typename: full type name; default: the graph's type of ``topic``.
        :param qos: its offered QoS; default: the ``qos`` given to the writer, else
            :func:`default_qos`.
        :param schema_text: the schema to record; default: our definition (``msgdef``). Give it
            for types our typestore lacks (salvaging a foreign bag).
        :param schema_encoding: ``ros2msg`` or ``ros2idl``.
        :param type_hash: its ``RIHS01_`` hash; default: computed from our typestore.
        :raises BagWriteError: if the topic exists with another type, the name is not an
            absolute ROS name, or the type is unknown and no schema is given.
        """
        self._check_open()
        if not ROS_NAME.fullmatch(topic):
            raise BagWriteError(
                f'topic {topic!r} is not an absolute ROS name such as /aod/image '
                '(slash-separated, each part [A-Za-z_][A-Za-z0-9_]*)'
            )
        if typename is None:
            typename = _graph_type(topic)
            if typename is None:
                raise UnknownTopicError(topic, [t.name for t in TOPICS])
        known = self._topics.get(topic)
        if known is not None:
            if known.typename != typename:
                raise BagWriteError(
                    f'topic {topic} is recorded as {known.typename}; cannot add it again as '
                    f'{typename}'
                )
            return
        if schema_text is None or type_hash is None:
            if typename not in typestore().fielddefs:
                if schema_text is None:
                    raise BagWriteError(
                        f'type {typename} of topic {topic} is not in our typestore; pass its '
                        'schema_text (and type_hash) to record it'
                    )
            else:
                schema_text = msgdef(typename) if schema_text is None else schema_text
                type_hash = rihs01(typename) if type_hash is None else type_hash
        type_hash = type_hash or ''
        profiles = tuple(qos) if qos is not None else self._qos.get(topic, default_qos(topic))
        schema_id = self._schemas.get(typename)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                typename, schema_encoding, schema_text.encode('utf-8')
            )
            self._schemas[typename] = schema_id
        metadata = {'offered_qos_profiles': dump_qos_profiles(profiles)}
        if type_hash:
            metadata['topic_type_hash'] = type_hash
        channel_id = self._writer.register_channel(topic, 'cdr', schema_id, metadata)
        info = TopicInfo(
            name=topic,
            typename=typename,
            offered_qos_profiles=profiles,
            type_description_hash=type_hash,
        )
        self._topics[topic] = _Topic(channel_id, typename, info)

    def write(
        self,
        topic: str,
        msg: Any,
        log_time_ns: int,
        typename: str | None = None,
        *,
        publish_time_ns: int | None = None,
    ) -> None:
        """Write one message.

        :param topic: absolute ROS name, e.g. ``/aod/image``.
        :param msg: a typestore message object, or its CDR serialisation (``bytes``,
            ``bytearray`` or ``memoryview``, with the 4-byte encapsulation header).
        :param log_time_ns: receive time, nanoseconds since the epoch.
        :param typename: the message type; default: the topic's registered or graph type, or
            the object's own type.
        :param publish_time_ns: send time; default ``log_time_ns``.
        :raises BagWriteError: if the message does not fit the topic or is not CDR.
        :raises UnknownTopicError: if the topic's type cannot be told.
        """
        self._check_open()
        if isinstance(log_time_ns, bool) or not isinstance(log_time_ns, int) or log_time_ns < 0:
            raise BagWriteError(
                f'log_time_ns of a message on {topic} must be a non-negative int, '
                f'got {log_time_ns!r}'
            )
        entry = self._topics.get(topic)
        if isinstance(msg, bytes | bytearray | memoryview):
            data = bytes(msg)
            if len(data) < 4 or data[:2] not in _CDR_HEADERS:
                raise BagWriteError(
                    f'message on {topic} is not CDR: expected a 4-byte encapsulation header '
                    f'(00 01 00 00), got {data[:4].hex(" ") or "nothing"}'
                )
            if entry is None:
                self.add_topic(topic, typename)
        else:
            own = getattr(type(msg), '__msgtype__', None)
            if own is None:
                raise BagWriteError(
                    f'message on {topic} is a {type(msg).__name__}: give a typestore message '
                    '(bilinear_aod.interfaces.typestore().types[...]) or CDR bytes'
                )
            if typename is not None and typename != own:
                raise BagWriteError(
                    f'message on {topic} is a {own}, not the {typename} it was written as'
                )
            typename = own
            if entry is None:
                self.add_topic(topic, _graph_type(topic) or own)
            data = cdr_serialize(msg, own)
        entry = self._topics[topic]
        if typename is not None and typename != entry.typename:
            raise BagWriteError(
                f'message of type {typename} written to {topic}, which carries {entry.typename}'
            )
        if self._max_chunk_ns is not None:
            if self._chunk_start is None:
                self._chunk_start = log_time_ns
            elif abs(log_time_ns - self._chunk_start) > self._max_chunk_ns:
                self.flush()
                self._chunk_start = log_time_ns
        written = self._file.tell()
        self._writer.add_message(
            entry.channel_id,
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
        )
        if self._file.tell() != written:  # the writer closed a chunk (size limit)
            self._chunk_start = None
        entry.count += 1
        if self._count == 0:
            self._start = self._end = log_time_ns
        else:
            self._start = min(self._start, log_time_ns)
            self._end = max(self._end, log_time_ns)
        self._count += 1

    def add_metadata(self, name: str, values: Mapping[str, str]) -> None:
        """Write an MCAP Metadata record now (outside chunks, so it is on disk at once).

        :param name: the record's name, e.g. ``bilinear_aod.recorder_status``.
        :param values: its key/values.
        :raises BagWriteError: after :meth:`finish`.
        """
        self._check_open()
        self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()})

    def set_custom_data(self, key: str, value: str) -> None:
        """Set one ``custom_data`` entry of ``metadata.yaml`` (written by :meth:`finish`).

        :param key: the key.
        :param value: its value.
        :raises BagWriteError: after :meth:`finish`.
        """
        self._check_open()
        self._custom_data[str(key)] = str(value)

    def flush(self) -> None:
        """Close the open chunk now and hand it to the OS (e.g. at the end of an episode)."""
        self._check_open()
        self._writer.flush()
        self._chunk_start = None

    def finish(self) -> None:
        """Close the last chunk, write the summary and ``metadata.yaml``. Safe to call twice."""
        if self._finished:
            return
        self._finished = True
        try:
            self._writer.flush()
            self._writer.add_metadata(
                'rosbag2', {'serialized_metadata': self._metadata(final=True).serialized()}
            )
            self._writer.finish()
        finally:
            self._file.close()
        self._metadata(final=True).write(self._path)

    def _metadata(self, final: bool) -> BagMetadata:
        name = self._mcap_path.name
        topics = [
            TopicInfo(
                name=t.info.name,
                typename=t.typename,
                message_count=t.count,
                offered_qos_profiles=t.info.offered_qos_profiles,
                type_description_hash=t.info.type_description_hash,
            )
            for t in self._topics.values()
        ]
        duration = self._end - self._start if final else 0
        return BagMetadata(
            relative_file_paths=[name],
            starting_time_ns=self._start if final else 0,
            duration_ns=duration,
            message_count=self._count,
            topics=topics,
            files=[FileInfo(name, self._start, duration, self._count)],
            custom_data=self._custom_data,
            ros_distro=self._ros_distro,
        )

    def _check_open(self) -> None:
        if self._finished:
            raise BagWriteError(f'bag {self._path} is finished; open a new BagWriter')


def _graph_type(topic: str) -> str | None:
    for spec in TOPICS:
        if spec.ros_name == topic:
            return spec.typename
    return None
