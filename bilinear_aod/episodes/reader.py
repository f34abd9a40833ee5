"""Read rosbag2 MCAP bags message by message, in memory that stays flat as the bag grows.

:class:`BagReader` reads a bag folder (``metadata.yaml`` + ``.mcap`` files) or a bare ``.mcap``,
written by us, by Jazzy's rosbag2, by rosbags or by ``mcap_ros2``. It locates chunks from the
summary's chunk indexes and holds at most the chunks whose time ranges overlap in memory (one or
two for a bag recorded in receive order). A bag without a usable summary (its writer died) is
indexed by walking it record by record; its damaged parts are skipped with a
:class:`~bilinear_aod.episodes.errors.BagDamageWarning` (or an error, if asked).

Messages of our types are decoded with our typestore after checking that the bag's schema
describes the same fields; other types are decoded with a typestore built from the bag's own
schema text.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from functools import cache
import heapq
from pathlib import Path
from types import TracebackType
from typing import IO, Any, NamedTuple
import warnings

from bilinear_aod.episodes import _mcap
from bilinear_aod.episodes._layout import BagLayout, resolve
from bilinear_aod.episodes.errors import (
    BagDamageWarning,
    BagDecodeWarning,
    BagError,
    CorruptBagError,
    NotABagError,
    SchemaMismatchError,
)
from bilinear_aod.episodes.metadata import BagMetadata, OfferedQos, TopicInfo, parse_qos_profiles
from bilinear_aod.episodes.recording import STATUS_RECORD, RecorderStatus
from bilinear_aod.episodes.scan import scan_file
from bilinear_aod.episodes.schema import (
    foreign_typestore,
    is_ours,
    normalize_typename,
    schema_differences,
)
from bilinear_aod.interfaces import cdr_deserialize, typestore

__all__ = ['BagMessage', 'BagReader', 'UndecodableMessage', 'decode_error']

_DAMAGE_MODES = ('warn', 'raise', 'ignore')
_UNDECODABLE_MODES = ('skip', 'raise')
_KEEP_UNDECODABLE = 100


class BagMessage(NamedTuple):
    """One message read from a bag."""

    topic: str
    """Absolute topic name."""
    typename: str
    """Full type name."""
    log_time: int
    """Receive time, nanoseconds."""
    publish_time: int
    """Send time, nanoseconds (the log time where the recorder did not know it)."""
    data: bytes
    """The CDR payload."""
    msg: Any
    """The decoded typestore object; ``None`` when read with ``raw=True``."""


class UndecodableMessage(NamedTuple):
    """A message that did not decode as its schema says (skipped by :class:`BagReader`)."""

    file: str
    """The ``.mcap`` it is in."""
    topic: str
    """Its topic."""
    log_time: int
    """Its log time, nanoseconds."""
    error: str
    """What the decoder said."""

    def __str__(self) -> str:
        return f'{self.topic} at log time {self.log_time}: {self.error}'


@dataclass
class _Chunk:
    file: int
    offset: int
    length: int
    """Body length of the Chunk record."""
    start: int
    end: int
    channels: frozenset[int] | None
    """Channel ids it holds (from its index), ``None`` where unknown."""
    number: int


@dataclass
class _FileIndex:
    path: Path
    schemas: dict[int, Any] = field(default_factory=dict)
    channels: dict[int, Any] = field(default_factory=dict)
    chunks: list[_Chunk] = field(default_factory=list)
    loose: list[int] = field(default_factory=list)
    """Offsets of Message records outside chunks."""
    counts: Counter[int] = field(default_factory=Counter)
    start: int | None = None
    end: int | None = None
    problems: list[str] = field(default_factory=list)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    """(name, key/values) of its Metadata records, in file order."""


def _index_from_summary(number: int, path: Path, f: IO[bytes], size: int) -> _FileIndex | None:
    try:
        _mcap.read_header(f, size)
        summary = _mcap.read_summary(f, size)
    except _mcap.RecordError:
        return None
    stats = summary.statistics
    if stats is None or not summary.channels:
        return None
    if stats.message_count and not summary.chunk_indexes:
        return None  # unchunked or unindexed: walk it
    if stats.chunk_count != len(summary.chunk_indexes):
        return None
    index = _FileIndex(path, dict(summary.schemas), dict(summary.channels))
    for i, ci in enumerate(sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)):
        index.chunks.append(
            _Chunk(
                number,
                ci.chunk_start_offset,
                ci.chunk_length - _mcap.RECORD_HEADER,
                ci.message_start_time,
                ci.message_end_time,
                frozenset(ci.message_index_offsets) if ci.message_index_offsets else None,
                i,
            )
        )
    index.counts = Counter(stats.channel_message_counts)
    for entry in sorted(summary.metadata_indexes, key=lambda m: m.offset):
        try:
            head = _mcap.read_record_head(f, entry.offset, size)
            body = _mcap.read_at(f, entry.offset + _mcap.RECORD_HEADER, head.length)
            record = _mcap.parse_record(_mcap.OP_METADATA, body, entry.offset)
        except _mcap.RecordError:
            return None  # a damaged index: walk it
        index.metadata.append((record.name, dict(record.metadata)))
    if stats.message_count:
        index.start, index.end = stats.message_start_time, stats.message_end_time
    return index


def _index_by_scanning(number: int, path: Path) -> _FileIndex:
    report = scan_file(path)
    if not report.profile and not report.chunks:
        raise NotABagError(path, '; '.join(p.text for p in report.problems) or 'unreadable')
    index = _FileIndex(path, dict(report.schemas), dict(report.channels))
    times: list[int] = []
    for chunk in report.chunks:
        if not chunk.ok:
            continue
        index.chunks.append(
            _Chunk(
                number,
                chunk.offset,
                chunk.record_length - _mcap.RECORD_HEADER,
                chunk.message_start_time,
                chunk.message_end_time,
                frozenset(chunk.counts),
                chunk.number,
            )
        )
        index.counts.update(chunk.counts)
        times.extend(t for entries in chunk.positions.values() for t, _ in entries)
    index.loose = list(report.loose_messages)
    index.counts.update(report.loose_counts)
    if times:
        index.start, index.end = min(times), max(times)
    index.problems = [str(p) for p in report.problems if p.severity == 'error']
    index.metadata = [(name, dict(values)) for _, name, values in report.metadata_records]
    return index


def _our_differences(typename: str, text: str, encoding: str) -> list[str]:
    return schema_differences(typename, text, encoding)


class BagReader:
    """Reads a rosbag2 bag (folder or ``.mcap``) message by message.

    :param path: a bag folder or a ``.mcap`` file.
    :param validate_crcs: check each chunk's CRC as it is read.
    :param on_damage: what to do with a damaged part: ``'warn'`` (skip it with a
        :class:`BagDamageWarning`), ``'raise'`` (:class:`CorruptBagError`) or ``'ignore'``.
    :param on_undecodable: what to do with a message that does not decode as its schema says:
        ``'skip'`` it with a :class:`BagDecodeWarning` naming topic, log time and error, and
        count it in :attr:`undecodable`; or ``'raise'`` a :class:`BagError`.
    :raises BagNotFoundError: where nothing is at ``path``.
    :raises NotABagError: where it is not an MCAP bag.
    :raises CorruptBagError: with ``on_damage='raise'``, where the bag is damaged.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        validate_crcs: bool = True,
        on_damage: str = 'warn',
        on_undecodable: str = 'skip',
    ) -> None:
        if on_damage not in _DAMAGE_MODES:
            raise ValueError(f'on_damage must be one of {_DAMAGE_MODES}, got {on_damage!r}')
        if on_undecodable not in _UNDECODABLE_MODES:
            raise ValueError(
                f'on_undecodable must be one of {_UNDECODABLE_MODES}, got {on_undecodable!r}'
            )
        self._on_damage = on_damage
        self._on_undecodable = on_undecodable
        self.undecodable: Counter[str] = Counter()
        """Messages skipped so far because they did not decode, per topic."""
        self.undecodable_messages: list[UndecodableMessage] = []
        """The first 100 of them, with log time and error."""
        self._validate = validate_crcs
        self._layout: BagLayout = resolve(path)
        self._files: list[_FileIndex] = []
        self._handles: list[IO[bytes]] = []
        self._raw_only: set[tuple[str, int]] = set()
        try:
            for number, file in enumerate(self._layout.files):
                handle = open(file, 'rb')  # noqa: SIM115 -- held open until close()
                self._handles.append(handle)
                size = _mcap.file_size(handle)
                index = _index_from_summary(number, file, handle, size)
                if index is None:
                    index = _index_by_scanning(number, file)
                self._files.append(index)
                for problem in index.problems:
                    self._damage(file, problem)
        except BaseException:
            self.close()
            raise

    # -- what is in it ----------------------------------------------------------------------

    @property
    def path(self) -> Path:
        """The path as given."""
        return self._layout.path

    @property
    def files(self) -> list[Path]:
        """The ``.mcap`` files read."""
        return list(self._layout.files)

    @property
    def metadata(self) -> BagMetadata | None:
        """``metadata.yaml``, where the bag has a readable one."""
        return self._layout.metadata

    @property
    def damaged(self) -> bool:
        """Whether parts of the bag were found damaged while indexing it."""
        return any(f.problems for f in self._files)

    @property
    def problems(self) -> list[str]:
        """What was found damaged while indexing it."""
        return [p for f in self._files for p in f.problems]

    def metadata_records(self, name: str | None = None) -> list[dict[str, str]]:
        """The key/values of the bag's MCAP Metadata records, in file order.

        :param name: only records of this name; ``None`` for all.
        :return: one dict per record.
        """
        return [dict(values) for f in self._files for n, values in f.metadata if name in (None, n)]

    def recorder_status(self) -> RecorderStatus | None:
        """The recorder's last loss counts (see :mod:`~bilinear_aod.episodes.recording`).

        :return: the last status record of each file, summed; ``None`` where the bag has none
            (recorded by another tool, or by a recorder older than the counts).
        """
        out: RecorderStatus | None = None
        for f in self._files:
            records = [v for n, v in f.metadata if n == STATUS_RECORD]
            if not records:
                continue
            try:
                last = RecorderStatus.from_metadata(records[-1])
            except ValueError:
                continue  # a malformed record is not a count; `bag check` reports it
            if out is None:
                out = last
            else:
                out.received += last.received
                out.written += last.written
                out.losses.update(last.losses)
                out.final = out.final and last.final
        return out

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Every topic: type, readable message count, offered QoS and type hash."""
        out: dict[str, TopicInfo] = {}
        listed = {t.name: t for t in self._layout.metadata.topics} if self.metadata else {}
        for f in self._files:
            for cid, channel in f.channels.items():
                schema = f.schemas.get(channel.schema_id)
                typename = schema.name if schema is not None else ''
                try:
                    qos: tuple[OfferedQos, ...] = parse_qos_profiles(
                        channel.metadata.get('offered_qos_profiles')
                    )
                except Exception:  # malformed QoS text is reported by `bag check`
                    qos = ()
                type_hash = channel.metadata.get('topic_type_hash', '')
                if not type_hash and channel.topic in listed:
                    type_hash = listed[channel.topic].type_description_hash
                old = out.get(channel.topic)
                count = f.counts.get(cid, 0) + (old.message_count if old else 0)
                out[channel.topic] = TopicInfo(
                    channel.topic,
                    typename,
                    count,
                    channel.message_encoding,
                    qos or (old.offered_qos_profiles if old else ()),
                    type_hash,
                )
        return out

    @property
    def message_count(self) -> int:
        """Readable messages."""
        return sum(sum(f.counts.values()) for f in self._files)

    @property
    def start_time_ns(self) -> int | None:
        """Earliest log time, ``None`` for an empty bag."""
        times = [f.start for f in self._files if f.start is not None]
        return min(times) if times else None

    @property
    def end_time_ns(self) -> int | None:
        """Latest log time, ``None`` for an empty bag."""
        times = [f.end for f in self._files if f.end is not None]
        return max(times) if times else None

    @property
    def duration_ns(self) -> int:
        """Latest minus earliest log time (0 for an empty bag)."""
        start, end = self.start_time_ns, self.end_time_ns
        return 0 if start is None or end is None else end - start

    def schema_problems(self) -> dict[str, list[str]]:
        """Topics whose schema disagrees with the definitions we carry.

        Only those of ``bilinear_aod_interfaces`` types are errors (see :func:`is_ours`); a
        standard type from another distro is decoded with the bag's own schema.

        :return: topic -> one line per differing field; empty where all agree.
        """
        out: dict[str, list[str]] = {}
        for f in self._files:
            for channel in f.channels.values():
                schema = f.schemas.get(channel.schema_id)
                if schema is None:
                    continue
                diffs = _our_differences(
                    schema.name, schema.data.decode('utf-8', 'replace'), schema.encoding
                )
                if diffs:
                    out[channel.topic] = list(diffs)
        return out

    # -- reading ----------------------------------------------------------------------------

    def messages(
        self,
        topics: Iterable[str] | str | None = None,
        *,
        raw: bool = False,
        log_time_order: bool = True,
    ) -> Iterator[BagMessage]:
        """Iterate over messages.

        :param topics: only these topics (absolute names); ``None`` for all.
        :param raw: leave ``msg`` as ``None`` and skip decoding (and the schema check).
        :param log_time_order: in log-time order (ties in file order); ``False`` for file
            order, which is what a single pass over the file gives.
        :return: an iterator of :class:`BagMessage`.
        :raises SchemaMismatchError: before the first message, where a selected topic of one of
            our types was recorded with another definition (unless ``raw``). Topics that cannot
            be decoded otherwise (no schema, not CDR, a schema that does not parse) come with
            ``msg=None`` and a :class:`~bilinear_aod.episodes.errors.BagDecodeWarning`.
        :raises BagError: where a message does not decode as its schema says, with
            ``on_undecodable='raise'`` (else it is skipped, warned about and counted).
        :raises CorruptBagError: with ``on_damage='raise'``, at a damaged chunk.
        """
        wanted = None if topics is None else {topics} if isinstance(topics, str) else set(topics)
        if not raw:
            for f in self._files:
                for channel in f.channels.values():
                    if wanted is None or channel.topic in wanted:
                        self._decoder(f, channel)
        return self._iterate(wanted, raw, log_time_order)

    def _decode(self, f: _FileIndex, channel: Any, data: bytes, log_time: int) -> Any:
        """The decoded message; ``None`` where it is given raw, :data:`_SKIP` where it failed."""
        decoder = self._decoder(f, channel)
        if decoder is None:
            return None
        try:
            return decoder(data)
        except Exception as exc:  # rosbags raises assorted errors on malformed CDR
            error = f'{type(exc).__name__}: {exc}'
            if self._on_undecodable == 'raise':
                raise BagError(
                    f'{f.path}: the message on {channel.topic} at log time {log_time} does not '
                    f'decode as its schema says ({error}); read it with raw=True'
                ) from exc
            self.undecodable[channel.topic] += 1
            if len(self.undecodable_messages) < _KEEP_UNDECODABLE:
                self.undecodable_messages.append(
                    UndecodableMessage(str(f.path), channel.topic, log_time, error)
                )
            warnings.warn(
                BagDecodeWarning(
                    f'{f.path}: skipped the message on {channel.topic} at log time {log_time}: '
                    f'it does not decode as its schema says ({error}); `bag check --salvage` '
                    'copies the bag without it'
                ),
                stacklevel=4,
            )
            return _SKIP

    def _iterate(self, wanted: set[str] | None, raw: bool, ordered: bool) -> Iterator[BagMessage]:
        chunks = [c for f in self._files for c in f.chunks if self._may_hold(f, c, wanted)]
        chunks.sort(key=lambda c: (c.start, c.file, c.offset) if ordered else (c.file, c.offset))
        loose = [(n, off) for n, f in enumerate(self._files) for off in f.loose]
        heap: list[tuple[int, int, int, int, int, bytes]] = []
        seq = 0
        for number, offset in loose:
            for item in self._read_loose(number, offset, wanted):
                heap.append((item[1] if ordered else 0, seq, number, *item))  # type: ignore[arg-type]
                seq += 1
        heapq.heapify(heap)
        i = 0
        while i < len(chunks) or heap:
            # Load the next chunk while it may hold a message due before the heap's first (in
            # file order: only once the heap is empty), so that only overlapping chunks are held.
            while i < len(chunks) and (not heap or (ordered and chunks[i].start <= heap[0][0])):
                chunk = chunks[i]
                i += 1
                for cid, log_time, publish_time, data in self._read_chunk(chunk, wanted):
                    key = log_time if ordered else 0
                    heapq.heappush(heap, (key, seq, chunk.file, cid, log_time, publish_time, data))
                    seq += 1
            if not heap:
                continue
            _, _, number, cid, log_time, publish_time, data = heapq.heappop(heap)
            f = self._files[number]
            channel = f.channels[cid]
            schema = f.schemas.get(channel.schema_id)
            typename = schema.name if schema is not None else ''
            msg = None if raw else self._decode(f, channel, data, log_time)
            if msg is _SKIP:
                continue
            yield BagMessage(channel.topic, typename, log_time, publish_time, data, msg)

    def _may_hold(self, f: _FileIndex, chunk: _Chunk, wanted: set[str] | None) -> bool:
        if wanted is None or chunk.channels is None:
            return True
        return any(
            cid not in f.channels or f.channels[cid].topic in wanted for cid in chunk.channels
        )

    def _read_chunk(
        self, chunk: _Chunk, wanted: set[str] | None
    ) -> Iterator[tuple[int, int, int, bytes]]:
        f = self._files[chunk.file]
        handle = self._handles[chunk.file]
        body = _mcap.read_at(handle, chunk.offset + _mcap.RECORD_HEADER, chunk.length)
        out: list[tuple[int, int, int, bytes]] = []
        try:
            if len(body) < chunk.length:
                raise _mcap.RecordError(chunk.offset, 'the file ends inside the chunk')
            raw = _mcap.inflate_chunk(body, chunk.offset, check_crc=self._validate)
            del body
            for _, opcode, rec in _mcap.iter_records(raw, chunk.offset):
                if opcode == _mcap.OP_MESSAGE:
                    cid, _, log_time, publish_time, data = _mcap.parse_message(rec, chunk.offset)
                    channel = f.channels.get(cid)
                    if channel is None:
                        raise _mcap.RecordError(
                            chunk.offset, f'message on channel {cid}, which is not defined'
                        )
                    if wanted is None or channel.topic in wanted:
                        out.append((cid, log_time, publish_time, data))
                elif opcode in (_mcap.OP_SCHEMA, _mcap.OP_CHANNEL):
                    record = _mcap.parse_record(opcode, rec, chunk.offset)
                    table = f.schemas if opcode == _mcap.OP_SCHEMA else f.channels
                    table.setdefault(record.id, record)
        except _mcap.RecordError as exc:
            self._damage(
                f.path,
                f'chunk #{chunk.number} at offset {chunk.offset}: {exc.text}; skipped',
                offset=chunk.offset,
                chunk=chunk.number,
            )
            return iter(())
        return iter(out)

    def _read_loose(
        self, number: int, offset: int, wanted: set[str] | None
    ) -> list[tuple[int, int, int, bytes]]:
        f = self._files[number]
        handle = self._handles[number]
        try:
            head = _mcap.read_record_head(handle, offset, _mcap.file_size(handle))
            body = _mcap.read_at(handle, offset + _mcap.RECORD_HEADER, head.length)
            cid, _, log_time, publish_time, data = _mcap.parse_message(body, offset)
        except _mcap.RecordError as exc:
            self._damage(f.path, exc.text, offset=offset)
            return []
        channel = f.channels.get(cid)
        if channel is None or (wanted is not None and channel.topic not in wanted):
            return []
        return [(cid, log_time, publish_time, data)]

    def _decoder(self, f: _FileIndex, channel: Any) -> Callable[[bytes], Any] | None:
        """The channel's decoder; ``None`` (messages given raw, warned once) where there is none.

        :raises SchemaMismatchError: where the bag's schema of one of our types differs.
        """
        key = (str(f.path), channel.id)
        if key in self._raw_only:
            return None
        schema = f.schemas.get(channel.schema_id)
        try:
            if schema is None:
                raise _UndecodableError(
                    f'{f.path}: topic {channel.topic} has no schema in the bag'
                )
            if channel.message_encoding != 'cdr':
                raise _UndecodableError(
                    f'{f.path}: topic {channel.topic} is encoded as '
                    f'{channel.message_encoding!r}, not cdr'
                )
            text = schema.data.decode('utf-8', 'replace')
            return _decoder_for(str(f.path), channel.topic, schema.name, schema.encoding, text)
        except _UndecodableError as exc:
            self._raw_only.add(key)
            warnings.warn(
                BagDecodeWarning(f'{exc}; its messages are given raw (msg=None)'), stacklevel=4
            )
            return None

    def _damage(
        self,
        path: Path,
        text: str,
        *,
        offset: int | None = None,
        chunk: int | None = None,
    ) -> None:
        if self._on_damage == 'raise':
            raise CorruptBagError(path, text, offset=offset, chunk=chunk)
        if self._on_damage == 'warn':
            warnings.warn(BagDamageWarning(f'{path}: {text}'), stacklevel=3)

    # -- lifetime ---------------------------------------------------------------------------

    def close(self) -> None:
        """Close the files. Safe to call twice."""
        for handle in self._handles:
            handle.close()
        self._handles = []

    def __enter__(self) -> BagReader:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


@cache
def _decoder_for(
    path: str, topic: str, typename: str, encoding: str, text: str
) -> Callable[[bytes], Any]:
    name = normalize_typename(typename)
    if name in typestore().fielddefs:
        diffs = _our_differences(name, text, encoding)
        if not diffs:

            def ours(data: bytes) -> Any:
                return cdr_deserialize(data, name)

            return ours
        if is_ours(name):
            raise SchemaMismatchError(path, topic, typename, list(diffs))
        # A standard type as another distro defines it: decode it the way it was recorded.
    try:
        store = foreign_typestore(typename, encoding, text)
    except ValueError as exc:
        raise _UndecodableError(f'{path}: topic {topic}: {exc}') from exc

    def foreign(data: bytes) -> Any:
        return store.deserialize_cdr(data, name)

    return foreign


def decode_error(path: str | Path, channel: Any, schema: Any, data: bytes) -> str | None:
    """Why one message does not decode as its schema says, or ``None`` where it does.

    :param path: the file it is in (for messages).
    :param channel: its ``mcap`` Channel record.
    :param schema: the channel's Schema record.
    :param data: the CDR payload.
    :return: the decoder's error; ``None`` also where no decoder can be built for the schema
        (a foreign or unparsable schema: nothing to judge the message by).
    """
    if schema is None or channel.message_encoding != 'cdr':
        return None
    text = schema.data.decode('utf-8', 'replace')
    try:
        decoder = _decoder_for(str(path), channel.topic, schema.name, schema.encoding, text)
    except BagError:
        return None
    try:
        decoder(data)
    except Exception as exc:  # rosbags raises assorted errors on malformed CDR
        return f'{type(exc).__name__}: {exc}'
    return None


_SKIP = object()
"""What :meth:`BagReader._decode` returns for a message it skipped."""


class _UndecodableError(BagError):
    """A topic whose schema we cannot turn into a decoder; its messages are given raw."""
