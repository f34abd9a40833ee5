"""Bag integrity: verify every record, CRC and index, say what is damaged, salvage the rest.

:func:`check_bag` walks each ``.mcap`` record by record (never trusting a length it has not
checked against the file size), inflates every chunk and checks its CRC, recomputes the
data-section CRC, checks the summary (statistics, chunk indexes, summary offsets), the message
indexes, ``metadata.yaml`` and each schema against our ``.msg`` files. It reports each problem
with its file offset and chunk number, and what is recoverable, by topic.

:func:`salvage_bag` copies every intact chunk's messages into a new, valid bag. The input is
only ever opened for reading.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any
import zlib

import yaml

from bilinear_aod.episodes import _mcap
from bilinear_aod.episodes._layout import BagLayout, resolve
from bilinear_aod.episodes.errors import BagExistsError, NotABagError
from bilinear_aod.episodes.metadata import (
    BagMetadata,
    default_ros_distro,
    load_yaml,
    parse_qos_profiles,
)
from bilinear_aod.episodes.schema import is_ours, normalize_typename, schema_differences

__all__ = [
    'ChunkReport',
    'CheckReport',
    'FileReport',
    'Problem',
    'SalvageResult',
    'check_bag',
    'salvage_bag',
    'scan_file',
]

ERROR = 'error'
WARNING = 'warning'


@dataclass
class Problem:
    """One thing wrong with a bag."""

    kind: str
    """``truncated``, ``corrupt``, ``crc``, ``summary``, ``index``, ``metadata``, ``schema``
    or ``format``."""
    text: str
    """What is wrong, in words."""
    file: str
    """The file it is in."""
    offset: int | None = None
    """Byte offset of the record concerned."""
    chunk: int | None = None
    """Chunk number in file order (0 = first)."""
    severity: str = ERROR
    """``error`` (the bag is damaged or wrong) or ``warning`` (unusual but readable)."""

    def __str__(self) -> str:
        where = [Path(self.file).name]
        if self.chunk is not None:
            where.append(f'chunk #{self.chunk}')
        if self.offset is not None:
            where.append(f'offset {self.offset}')
        return f'{self.severity}: [{self.kind}] {", ".join(where)}: {self.text}'

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            'kind': self.kind,
            'severity': self.severity,
            'file': self.file,
            'offset': self.offset,
            'chunk': self.chunk,
            'text': self.text,
        }


@dataclass
class ChunkReport:
    """One Chunk record as found in the file."""

    number: int
    """Position among the file's chunks (0 = first)."""
    offset: int
    """File offset of the record."""
    record_length: int
    """Bytes of the whole record, header included."""
    message_start_time: int = 0
    message_end_time: int = 0
    compression: str = ''
    compressed_size: int = 0
    uncompressed_size: int = 0
    crc: int = 0
    """Stored CRC of the uncompressed data (0: none was written)."""
    ok: bool = False
    """Whether it decompressed, its CRC matched and its records parsed."""
    problem: str = ''
    """Why not, where not."""
    counts: Counter[int] = field(default_factory=Counter)
    """Messages per channel id: from the content where ok, else from its message indexes."""
    positions: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    """(log_time, offset in chunk) per channel id, from the content (ok chunks only)."""
    message_indexes: dict[int, tuple[int, list[tuple[int, int]]]] = field(default_factory=dict)
    """channel id -> (file offset, entries) of the MessageIndex records after it."""
    index_end: int = 0
    """Offset just past its message indexes."""

    @property
    def end(self) -> int:
        """Offset just past the Chunk record."""
        return self.offset + self.record_length


@dataclass
class FileReport:
    """What :func:`scan_file` found in one ``.mcap``."""

    path: Path
    size: int = 0
    profile: str = ''
    library: str = ''
    chunks: list[ChunkReport] = field(default_factory=list)
    schemas: dict[int, Any] = field(default_factory=dict)
    """id -> ``mcap.records.Schema``, from the data section and the summary."""
    channels: dict[int, Any] = field(default_factory=dict)
    """id -> ``mcap.records.Channel``, from the data section and the summary."""
    data_schemas: set[int] = field(default_factory=set)
    """Ids of the Schema records found in the data section."""
    data_channels: set[int] = field(default_factory=set)
    """Ids of the Channel records found in the data section."""
    loose_messages: list[int] = field(default_factory=list)
    """Offsets of Message records outside chunks."""
    loose_counts: Counter[int] = field(default_factory=Counter)
    metadata_records: list[tuple[int, str, dict[str, str]]] = field(default_factory=list)
    """(offset, name, key/values) of Metadata records."""
    data_end_offset: int | None = None
    data_crc_stored: int = 0
    data_crc_computed: int | None = None
    summary: _mcap.SummaryData | None = None
    readable_until: int = 0
    """Records up to this offset were read (the rest was cut off or could not be parsed)."""
    finished: bool = False
    """Whether it has a DataEnd record, a footer and the trailing magic."""
    problems: list[Problem] = field(default_factory=list)

    def topic(self, channel_id: int) -> str | None:
        """Topic of a channel id, ``None`` where its Channel record was lost."""
        channel = self.channels.get(channel_id)
        return channel.topic if channel is not None else None

    def typename(self, channel_id: int) -> str | None:
        """Type of a channel id, ``None`` where its Channel or Schema record was lost."""
        channel = self.channels.get(channel_id)
        if channel is None:
            return None
        schema = self.schemas.get(channel.schema_id)
        return schema.name if schema is not None else None

    def recovered(self) -> Counter[str]:
        """Messages per topic in intact chunks (and outside chunks), with known channels."""
        out: Counter[str] = Counter()
        for chunk in self.chunks:
            if chunk.ok:
                for cid, n in chunk.counts.items():
                    if self.topic(cid) is not None:
                        out[self.topic(cid)] += n  # type: ignore[index]
        for cid, n in self.loose_counts.items():
            if self.topic(cid) is not None:
                out[self.topic(cid)] += n  # type: ignore[index]
        return out

    def lost(self) -> tuple[Counter[str], bool]:
        """Messages per topic known to be lost, and whether more may be lost than that.

        :return: (counts, unknown) -- ``unknown`` where the file was cut short without a
            summary, so the messages of the unwritten tail cannot be counted.
        """
        stats = self.summary.statistics if self.summary is not None else None
        lost: Counter[str] = Counter()
        if stats is not None:
            have = Counter()
            for chunk in self.chunks:
                if chunk.ok:
                    have.update(chunk.counts)
            have.update(self.loose_counts)
            for cid, n in stats.channel_message_counts.items():
                missing = n - have.get(cid, 0)
                if missing > 0:
                    lost[self.topic(cid) or f'channel {cid}'] += missing
            return lost, False
        for chunk in self.chunks:
            for cid, n in chunk.counts.items():
                if not chunk.ok or self.topic(cid) is None:
                    lost[self.topic(cid) or f'channel {cid} (definition lost)'] += n
        return lost, not self.finished

    def add(
        self,
        kind: str,
        text: str,
        *,
        offset: int | None = None,
        chunk: int | None = None,
        severity: str = ERROR,
    ) -> None:
        """Record a problem."""
        self.problems.append(Problem(kind, text, str(self.path), offset, chunk, severity))


@dataclass
class CheckReport:
    """The result of :func:`check_bag`."""

    path: Path
    layout: BagLayout | None
    files: list[FileReport] = field(default_factory=list)
    problems: list[Problem] = field(default_factory=list)
    """Bag-level problems (layout, metadata.yaml); file problems are in ``files``."""

    @property
    def all_problems(self) -> list[Problem]:
        """Every problem, bag-level first."""
        return self.problems + [p for f in self.files for p in f.problems]

    @property
    def errors(self) -> list[Problem]:
        """Problems of severity ``error``."""
        return [p for p in self.all_problems if p.severity == ERROR]

    @property
    def ok(self) -> bool:
        """Whether nothing is damaged or wrong."""
        return not self.errors

    def recovered(self) -> Counter[str]:
        """Recoverable messages per topic."""
        out: Counter[str] = Counter()
        for f in self.files:
            out.update(f.recovered())
        return out

    def lost(self) -> tuple[Counter[str], bool]:
        """Lost messages per topic, and whether more may be lost (see :meth:`FileReport.lost`)."""
        out: Counter[str] = Counter()
        unknown = False
        for f in self.files:
            counts, more = f.lost()
            out.update(counts)
            unknown = unknown or more
        return out, unknown

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        lost, unknown = self.lost()
        return {
            'path': str(self.path),
            'ok': self.ok,
            'problems': [p.to_dict() for p in self.all_problems],
            'files': [
                {
                    'path': str(f.path),
                    'size': f.size,
                    'profile': f.profile,
                    'library': f.library,
                    'finished': f.finished,
                    'readable_until': f.readable_until,
                    'chunks': [
                        {
                            'number': c.number,
                            'offset': c.offset,
                            'length': c.record_length,
                            'ok': c.ok,
                            'problem': c.problem,
                            'messages': sum(c.counts.values()),
                            'message_start_time': c.message_start_time,
                            'message_end_time': c.message_end_time,
                        }
                        for c in f.chunks
                    ],
                }
                for f in self.files
            ],
            'recoverable': dict(sorted(self.recovered().items())),
            'lost': dict(sorted(lost.items())),
            'lost_unknown': unknown,
        }

    def describe(self) -> str:
        """A human-readable report, several lines."""
        lines = [f'bag {self.path}: {"OK" if self.ok else "DAMAGED"}']
        for f in self.files:
            good = sum(c.ok for c in f.chunks)
            state = 'finished' if f.finished else 'NOT finished'
            lines.append(
                f'  {f.path.name}: {f.size} bytes, {good}/{len(f.chunks)} chunks intact, '
                f'{state}, records read up to offset {f.readable_until}'
            )
        for p in self.all_problems:
            lines.append(f'  {p}')
        recovered = self.recovered()
        lines.append('  recoverable messages:' + ('' if recovered else ' none'))
        lines.extend(f'    {t}: {n}' for t, n in sorted(recovered.items()))
        lost, unknown = self.lost()
        if lost or unknown:
            lines.append('  lost messages:' + ('' if lost else ' none counted'))
            lines.extend(f'    {t}: {n}' for t, n in sorted(lost.items()))
            if unknown:
                lines.append(
                    '    plus whatever was in the chunk that was open when the writer stopped '
                    '(never written, cannot be counted)'
                )
        if not self.ok:
            lines.append('  `bag check BAG --salvage OUT` copies the recoverable messages')
        return '\n'.join(lines)


# -- scanning one file -----------------------------------------------------------------------


def _read_chunk(report: FileReport, f: IO[bytes], head: _mcap.RecordHead) -> ChunkReport:
    chunk = ChunkReport(len(report.chunks), head.offset, _mcap.RECORD_HEADER + head.length)
    body = _mcap.read_at(f, head.offset + _mcap.RECORD_HEADER, head.length)
    try:
        info = _mcap.parse_chunk_head(body, head.offset)
        chunk.message_start_time = info.message_start_time
        chunk.message_end_time = info.message_end_time
        chunk.compression = info.compression
        chunk.compressed_size = info.data_size
        chunk.uncompressed_size = info.uncompressed_size
        chunk.crc = info.uncompressed_crc
        raw = _mcap.inflate_chunk(body, head.offset)
        counts: Counter[int] = Counter()
        positions: dict[int, list[tuple[int, int]]] = {}
        for rel, opcode, rec in _mcap.iter_records(raw, head.offset):
            if opcode == _mcap.OP_MESSAGE:
                cid, _, log_time, _, _ = _mcap.parse_message(rec, head.offset)
                counts[cid] += 1
                positions.setdefault(cid, []).append((log_time, rel))
                if not info.message_start_time <= log_time <= info.message_end_time:
                    report.add(
                        'corrupt',
                        f'message at {rel} in the chunk has log time {log_time}, outside '
                        f'the chunk range {info.message_start_time}..{info.message_end_time}',
                        offset=head.offset,
                        chunk=chunk.number,
                    )
            elif opcode == _mcap.OP_SCHEMA:
                schema = _mcap.parse_record(opcode, rec, head.offset)
                _define(report, report.schemas, schema, 'Schema', head.offset, chunk.number)
                report.data_schemas.add(schema.id)
            elif opcode == _mcap.OP_CHANNEL:
                channel = _mcap.parse_record(opcode, rec, head.offset)
                _define(report, report.channels, channel, 'Channel', head.offset, chunk.number)
                report.data_channels.add(channel.id)
            elif opcode < 0x80:
                report.add(
                    'format',
                    f'{_mcap.op_name(opcode)} record inside a chunk (only Schema, Channel and '
                    'Message belong there)',
                    offset=head.offset,
                    chunk=chunk.number,
                    severity=WARNING,
                )
        chunk.counts = counts
        chunk.positions = positions
        chunk.ok = True
    except _mcap.RecordError as exc:
        chunk.ok = False
        chunk.problem = exc.text
        kind = 'crc' if 'CRC' in exc.text else 'corrupt'
        report.add(kind, exc.text, offset=head.offset, chunk=chunk.number)
    return chunk


def _define(
    report: FileReport,
    table: dict[int, Any],
    record: Any,
    what: str,
    offset: int,
    chunk: int | None,
) -> None:
    old = table.get(record.id)
    if old is not None and old != record:
        report.add(
            'corrupt',
            f'{what} id {record.id} is defined twice, differently',
            offset=offset,
            chunk=chunk,
        )
    table[record.id] = record


def _check_message_index(report: FileReport, chunk: ChunkReport, offset: int, body: bytes) -> None:
    try:
        cid, entries = _mcap.parse_message_index(body, offset)
    except _mcap.RecordError as exc:
        report.add('index', exc.text, offset=offset, chunk=chunk.number)
        return
    chunk.message_indexes[cid] = (offset, entries)
    if not chunk.ok:
        chunk.counts[cid] = len(entries)  # what the damaged chunk held, by its index
        return
    have = sorted(chunk.positions.get(cid, []), key=lambda e: e[1])
    if sorted(entries, key=lambda e: e[1]) != have:
        report.add(
            'index',
            f'message index of channel {cid} lists {len(entries)} messages that do not match '
            f'the chunk content ({len(have)} messages)',
            offset=offset,
            chunk=chunk.number,
        )


def scan_file(path: str | Path) -> FileReport:
    """Walk one ``.mcap`` record by record and check everything that can be checked alone.

    :param path: the ``.mcap`` file.
    :return: the report; it never raises for damaged content.
    :raises OSError: where the file cannot be opened.
    """
    report = FileReport(Path(path))
    with open(path, 'rb') as f:
        size = report.size = _mcap.file_size(f)
        try:
            header, pos = _mcap.read_header(f, size)
        except _mcap.RecordError as exc:
            report.add('truncated' if exc.truncated else 'format', exc.text, offset=exc.offset)
            return report
        report.profile, report.library = header.profile, header.library
        if header.profile != 'ros2':
            report.add(
                'format',
                f'MCAP profile is {header.profile!r}, not ros2: ROS 2 tools may refuse it',
                offset=8,
                severity=WARNING,
            )
        report.readable_until = pos
        try:
            report.summary = _mcap.read_summary(f, size)
        except _mcap.RecordError as exc:
            if exc.truncated:
                report.add(
                    'truncated',
                    f'{exc.text}; no summary, reading the data section record by record',
                )
            else:
                report.add('summary', f'{exc.text}; summary ignored', offset=exc.offset)
        summary = report.summary
        limit = size
        if summary is not None and summary.data_end_offset >= pos:
            limit = summary.data_end_offset + _mcap.DATA_END_RECORD
        resync = sorted(ci.chunk_start_offset for ci in summary.chunk_indexes) if summary else []
        chunk: ChunkReport | None = None
        while pos < limit:
            try:
                head = _mcap.read_record_head(f, pos, limit)
                if head.opcode in (0,) or 0x10 <= head.opcode < 0x80:
                    raise _mcap.RecordError(
                        pos, f'unknown record {_mcap.op_name(head.opcode)} at offset {pos}'
                    )
            except _mcap.RecordError as exc:
                ahead = [p for p in resync if p > pos]
                if exc.truncated and summary is None:
                    report.add(
                        'truncated',
                        f'{exc.text}; the last {size - pos} bytes are an incomplete record',
                        offset=pos,
                    )
                    break
                if ahead:
                    report.add(
                        'corrupt',
                        f'{exc.text}; skipping to the next indexed chunk at offset {ahead[0]}',
                        offset=pos,
                    )
                    pos = ahead[0]
                    chunk = None
                    continue
                report.add(
                    'corrupt',
                    f'{exc.text}; the remaining {limit - pos} bytes of the data section '
                    'cannot be read',
                    offset=pos,
                )
                break
            opcode = head.opcode
            if opcode != _mcap.OP_MESSAGE_INDEX:
                chunk = None
            if opcode == _mcap.OP_CHUNK:
                chunk = _read_chunk(report, f, head)
                chunk.index_end = head.end
                report.chunks.append(chunk)
            elif opcode == _mcap.OP_MESSAGE_INDEX:
                body = _mcap.read_at(f, pos + _mcap.RECORD_HEADER, head.length)
                if chunk is None:
                    report.add(
                        'index',
                        'MessageIndex record that does not follow a chunk',
                        offset=pos,
                        severity=WARNING,
                    )
                else:
                    _check_message_index(report, chunk, pos, body)
                    chunk.index_end = head.end
            elif opcode in (_mcap.OP_SCHEMA, _mcap.OP_CHANNEL, _mcap.OP_METADATA):
                body = _mcap.read_at(f, pos + _mcap.RECORD_HEADER, head.length)
                try:
                    record = _mcap.parse_record(opcode, body, pos)
                except _mcap.RecordError as exc:
                    report.add('corrupt', exc.text, offset=pos)
                else:
                    if opcode == _mcap.OP_SCHEMA:
                        _define(report, report.schemas, record, 'Schema', pos, None)
                        report.data_schemas.add(record.id)
                    elif opcode == _mcap.OP_CHANNEL:
                        _define(report, report.channels, record, 'Channel', pos, None)
                        report.data_channels.add(record.id)
                    else:
                        report.metadata_records.append((pos, record.name, record.metadata))
            elif opcode == _mcap.OP_MESSAGE:
                body = _mcap.read_at(f, pos + _mcap.RECORD_HEADER, min(head.length, 2))
                if len(body) == 2:
                    report.loose_messages.append(pos)
                    report.loose_counts[int.from_bytes(body, 'little')] += 1
            elif opcode == _mcap.OP_DATA_END:
                body = _mcap.read_at(f, pos + _mcap.RECORD_HEADER, head.length)
                report.data_end_offset = pos
                report.data_crc_stored = int.from_bytes(body[:4].ljust(4, b'\0'), 'little')
                report.readable_until = head.end
                break
            elif opcode == _mcap.OP_HEADER:
                report.add('corrupt', 'a second Header record in the data section', offset=pos)
            elif opcode == _mcap.OP_FOOTER:
                report.add('corrupt', 'a Footer record inside the data section', offset=pos)
            report.readable_until = head.end
            pos = head.end
        report.finished = (
            report.data_end_offset is not None and summary is not None and limit < size
        )
        if report.data_end_offset is None and not any(
            p.kind == 'truncated' for p in report.problems
        ):
            report.add(
                'truncated',
                f'the data section ends at offset {pos} without a DataEnd record: the writer '
                'did not finish',
                offset=pos,
            )
        if report.data_end_offset is not None and report.data_crc_stored:
            crc = 0
            f.seek(0)
            remaining = report.data_end_offset
            while remaining > 0:
                block = f.read(min(remaining, 1 << 20))
                if not block:
                    break
                crc = zlib.crc32(block, crc)
                remaining -= len(block)
            report.data_crc_computed = crc
            if crc != report.data_crc_stored:
                bad = [c.number for c in report.chunks if not c.ok]
                where = (
                    f'damaged chunks: {", ".join(f"#{n}" for n in bad)}'
                    if bad
                    else 'every chunk CRC matches, so the change is outside chunk data '
                    '(an index or metadata record)'
                )
                report.add(
                    'crc',
                    f'data-section CRC mismatch: stored {report.data_crc_stored:#010x}, computed '
                    f'{crc:#010x} over bytes 0..{report.data_end_offset}; {where}',
                    offset=report.data_end_offset,
                )
        if summary is not None:
            for cid, channel in summary.channels.items():
                report.channels.setdefault(cid, channel)
            for sid, schema in summary.schemas.items():
                report.schemas.setdefault(sid, schema)
            _check_summary(report, summary)
        _check_channels(report)
    return report


def _check_summary(report: FileReport, summary: _mcap.SummaryData) -> None:
    damaged = any(not c.ok for c in report.chunks)
    stats = summary.statistics
    actual: Counter[int] = Counter()
    for c in report.chunks:
        actual.update(c.counts)
    actual.update(report.loose_counts)
    if stats is None:
        report.add('summary', 'summary has no Statistics record', severity=WARNING)
    else:
        pairs = [('chunk_count', stats.chunk_count, len(report.chunks))]
        if not damaged:
            pairs.append(('message_count', stats.message_count, sum(actual.values())))
        for name, stored, found in pairs:
            if stored != found:
                report.add('summary', f'Statistics {name} is {stored} but the file holds {found}')
        # Writers count differently: libmcap counts the records in the data section, mcap-python
        # every one registered (also those only in the summary). Either is fine to read.
        for name, stored, data, known in (
            ('channel_count', stats.channel_count, report.data_channels, report.channels),
            ('schema_count', stats.schema_count, report.data_schemas, report.schemas),
            ('metadata_count', stats.metadata_count, report.metadata_records, ()),
        ):
            if stored not in (len(data), len(known)) and not damaged:
                report.add(
                    'summary',
                    f'Statistics {name} is {stored} but the file holds {len(data)}',
                    severity=WARNING,
                )
        if not damaged:
            for cid in sorted(set(stats.channel_message_counts) | set(actual)):
                stored = stats.channel_message_counts.get(cid, 0)
                if stored != actual.get(cid, 0):
                    report.add(
                        'summary',
                        f'Statistics counts {stored} messages on channel {cid} '
                        f'({report.topic(cid)}), the chunks hold {actual.get(cid, 0)}',
                    )
            times = [
                t for c in report.chunks for entries in c.positions.values() for t, _ in entries
            ]
            if times and (min(times), max(times)) != (
                stats.message_start_time,
                stats.message_end_time,
            ):
                report.add(
                    'summary',
                    f'Statistics time range {stats.message_start_time}..'
                    f"{stats.message_end_time} differs from the messages' "
                    f'{min(times)}..{max(times)}',
                )
    by_offset = {c.offset: c for c in report.chunks}
    indexed = set()
    for index in summary.chunk_indexes:
        chunk = by_offset.get(index.chunk_start_offset)
        if chunk is None:
            report.add(
                'summary',
                f'ChunkIndex points to offset {index.chunk_start_offset}, where no chunk starts',
                offset=index.chunk_start_offset,
            )
            continue
        indexed.add(chunk.offset)
        fields = [
            ('chunk_length', index.chunk_length, chunk.record_length),
            ('compression', index.compression, chunk.compression),
            ('compressed_size', index.compressed_size, chunk.compressed_size),
            ('uncompressed_size', index.uncompressed_size, chunk.uncompressed_size),
            ('message_start_time', index.message_start_time, chunk.message_start_time),
            ('message_end_time', index.message_end_time, chunk.message_end_time),
        ]
        if index.message_index_offsets:
            found = {cid: off for cid, (off, _) in chunk.message_indexes.items()}
            fields.append(('message_index_offsets', index.message_index_offsets, found))
            fields.append(
                ('message_index_length', index.message_index_length, chunk.index_end - chunk.end)
            )
        for name, stored, found in fields:
            if stored != found:
                report.add(
                    'summary',
                    f'ChunkIndex {name} is {stored!r}, the chunk has {found!r}',
                    offset=chunk.offset,
                    chunk=chunk.number,
                )
    for chunk in report.chunks:
        if summary.chunk_indexes and chunk.offset not in indexed:
            report.add(
                'summary',
                'chunk missing from the summary chunk indexes',
                offset=chunk.offset,
                chunk=chunk.number,
            )
    for group in summary.summary_offsets:
        records = summary.group_offsets.get(group.group_opcode, [])
        span = (
            (records[0][0], records[-1][1] - records[0][0]) if records else (group.group_start, 0)
        )
        if (group.group_start, group.group_length) != span and group.group_length != 0:
            report.add(
                'summary',
                f'SummaryOffset for {_mcap.op_name(group.group_opcode)} records says '
                f'{group.group_start}+{group.group_length}, they lie at {span[0]}+{span[1]}',
                offset=group.group_start,
            )
    meta_offsets = {off for off, _, _ in report.metadata_records}
    for index in summary.metadata_indexes:
        if index.offset not in meta_offsets:
            report.add(
                'summary',
                f'MetadataIndex {index.name!r} points to offset {index.offset}, where no '
                'Metadata record starts',
                offset=index.offset,
            )


def _check_channels(report: FileReport) -> None:
    used: set[int] = set(report.loose_counts)
    for c in report.chunks:
        used.update(c.counts)
    for cid in sorted(used):
        if cid not in report.channels:
            n = sum(c.counts.get(cid, 0) for c in report.chunks if c.ok)
            report.add(
                'corrupt',
                f'{n} messages on channel {cid}, whose Channel record was in a damaged part; '
                'their topic is unknown and they cannot be recovered',
            )
    checked: set[int] = set()
    for cid, channel in sorted(report.channels.items()):
        if channel.message_encoding != 'cdr':
            report.add(
                'format',
                f'topic {channel.topic} has message encoding {channel.message_encoding!r}, '
                'not cdr',
                severity=WARNING,
            )
        schema = report.schemas.get(channel.schema_id)
        if schema is None:
            if channel.schema_id != 0:
                report.add(
                    'corrupt',
                    f'topic {channel.topic}: schema {channel.schema_id} is missing',
                )
            continue
        if schema.encoding not in ('ros2msg', 'ros2idl'):
            report.add(
                'format',
                f'topic {channel.topic} has schema encoding {schema.encoding!r}, not ros2msg',
                severity=WARNING,
            )
            continue
        if 'offered_qos_profiles' not in channel.metadata:
            report.add(
                'format',
                f'topic {channel.topic} has no offered_qos_profiles channel metadata '
                '(ros2 bag play falls back to default QoS)',
                severity=WARNING,
            )
        else:
            try:
                parse_qos_profiles(channel.metadata['offered_qos_profiles'])
            except (ValueError, yaml.YAMLError) as exc:
                report.add('format', f'topic {channel.topic}: offered_qos_profiles: {exc}')
        if cid in checked:
            continue
        checked.add(cid)
        try:
            text = schema.data.decode('utf-8')
        except UnicodeDecodeError:
            report.add('corrupt', f'schema of topic {channel.topic} is not UTF-8 text')
            continue
        diffs = schema_differences(schema.name, text, schema.encoding)
        if diffs and is_ours(normalize_typename(schema.name)):
            report.add(
                'schema',
                f'topic {channel.topic} ({schema.name}) differs from our .msg: '
                + '; '.join(diffs),
            )
        elif diffs:
            report.add(
                'schema',
                f'topic {channel.topic} ({schema.name}) differs from the Jazzy definition we '
                f"carry (another distro?); it is read with the bag's own schema: "
                + '; '.join(diffs),
                severity=WARNING,
            )


# -- the whole bag ---------------------------------------------------------------------------


def _check_metadata(report: CheckReport, metadata: BagMetadata) -> None:
    def add(text: str, severity: str = ERROR) -> None:  # counts and types: errors
        report.problems.append(
            Problem('metadata', text, str(report.path / 'metadata.yaml'), severity=severity)
        )

    if metadata.version != 9:
        add(f'metadata.yaml is version {metadata.version}; Jazzy writes 9', WARNING)
    damaged = any(not c.ok for f in report.files for c in f.chunks) or any(
        not f.finished for f in report.files
    )
    counts: Counter[str] = Counter()
    types: dict[str, str] = {}
    hashes: dict[str, str] = {}
    times: list[int] = []
    for f in report.files:
        for chunk in f.chunks:
            for cid, n in chunk.counts.items():
                topic = f.topic(cid)
                if topic is not None:
                    counts[topic] += n
            times.extend(t for entries in chunk.positions.values() for t, _ in entries)
        for cid, n in f.loose_counts.items():
            if f.topic(cid) is not None:
                counts[f.topic(cid)] += n  # type: ignore[index]
        for cid, channel in f.channels.items():
            types[channel.topic] = f.typename(cid) or '?'
            hashes[channel.topic] = channel.metadata.get('topic_type_hash', '')
    listed = {t.name: t for t in metadata.topics}
    for topic, typename in sorted(types.items()):
        entry = listed.get(topic)
        if entry is None:
            add(f'topic {topic} is in the .mcap but not in metadata.yaml')
            continue
        if entry.typename != typename:
            add(f'topic {topic} is {entry.typename} in metadata.yaml, {typename} in the .mcap')
        if entry.type_description_hash and hashes[topic] not in ('', entry.type_description_hash):
            add(
                f'topic {topic}: type_description_hash {entry.type_description_hash} in '
                f'metadata.yaml, {hashes[topic]} in the .mcap'
            )
        if not damaged and entry.message_count != counts.get(topic, 0):
            add(
                f'metadata.yaml counts {entry.message_count} messages on {topic}, the .mcap '
                f'holds {counts.get(topic, 0)}'
            )
    for topic in sorted(set(listed) - set(types)):
        add(f'topic {topic} is in metadata.yaml but not in the .mcap')
    if not damaged:
        total = sum(counts.values())
        if metadata.message_count != total:
            add(f'metadata.yaml message_count is {metadata.message_count}, the .mcap has {total}')
        if times:
            start, duration = min(times), max(times) - min(times)
            if (metadata.starting_time_ns, metadata.duration_ns) != (start, duration):
                add(
                    f'metadata.yaml starting_time/duration {metadata.starting_time_ns}/'
                    f"{metadata.duration_ns} differ from the messages' {start}/{duration}",
                    WARNING,
                )


def check_bag(path: str | Path) -> CheckReport:
    """Check a bag and say what is damaged and what is recoverable.

    :param path: a bag folder or a ``.mcap`` file.
    :return: the report (``report.ok`` is false where anything is damaged or wrong).
    :raises BagNotFoundError: where nothing is at ``path``.
    :raises NotABagError: where the folder holds no ``.mcap``.
    """
    layout = resolve(path)
    report = CheckReport(Path(path), layout)
    for note in layout.notes:
        report.problems.append(Problem('metadata', note, str(layout.path)))
    for file in layout.files:
        try:
            report.files.append(scan_file(file))
        except OSError as exc:
            report.problems.append(Problem('format', f'cannot read: {exc}', str(file)))
    if layout.metadata is not None:
        _check_metadata(report, layout.metadata)
    return report


# -- salvage ---------------------------------------------------------------------------------


@dataclass
class SalvageResult:
    """What :func:`salvage_bag` wrote."""

    path: Path
    """The new bag folder."""
    messages: Counter[str]
    """Messages written per topic."""
    chunks_kept: int
    chunks_dropped: int
    report: CheckReport
    """The check of the input it was based on."""
    skipped: Counter[str] = field(default_factory=Counter)
    """Messages of intact chunks that could not be copied (channel lost, not CDR)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            'path': str(self.path),
            'messages': dict(sorted(self.messages.items())),
            'chunks_kept': self.chunks_kept,
            'chunks_dropped': self.chunks_dropped,
            'skipped': dict(sorted(self.skipped.items())),
        }


def _original_metadata(report: CheckReport) -> tuple[dict[str, str], str]:
    layout = report.layout
    if layout is not None and layout.metadata is not None:
        return dict(layout.metadata.custom_data), layout.metadata.ros_distro
    for f in report.files:
        for _, name, values in reversed(f.metadata_records):
            if name == 'rosbag2' and 'serialized_metadata' in values:
                try:
                    node = load_yaml(values['serialized_metadata'])
                    custom = {str(k): str(v) for k, v in (node.get('custom_data') or {}).items()}
                    return custom, str(node.get('ros_distro') or default_ros_distro())
                except (yaml.YAMLError, AttributeError):
                    continue
    return {}, default_ros_distro()


class _Copier:
    """Writes salvaged messages, registering each topic from the damaged file's records."""

    def __init__(self, writer: Any) -> None:
        self.writer = writer
        self.written: Counter[str] = Counter()
        self.skipped: Counter[str] = Counter()

    def copy(self, f: FileReport, cid: int, log_time: int, publish_time: int, data: bytes) -> None:
        from bilinear_aod.episodes.errors import BagWriteError

        channel = f.channels.get(cid)
        schema = f.schemas.get(channel.schema_id) if channel is not None else None
        if channel is None or schema is None:
            self.skipped[f'channel {cid}'] += 1
            return
        try:
            if channel.topic not in self.written:
                try:
                    qos = parse_qos_profiles(channel.metadata.get('offered_qos_profiles', ''))
                except (ValueError, yaml.YAMLError):
                    qos = None
                self.writer.add_topic(
                    channel.topic,
                    schema.name,
                    qos=qos,
                    schema_text=schema.data.decode('utf-8', errors='replace'),
                    schema_encoding=schema.encoding,
                    type_hash=channel.metadata.get('topic_type_hash', ''),
                )
            self.writer.write(channel.topic, data, log_time, publish_time_ns=publish_time)
        except BagWriteError:
            self.skipped[channel.topic] += 1
            return
        self.written[channel.topic] += 1


def salvage_bag(
    path: str | Path, out: str | Path, *, report: CheckReport | None = None
) -> SalvageResult:
    """Copy every message of every intact chunk (and outside chunks) into a new bag.

    :param path: the damaged bag (folder or ``.mcap``); only read.
    :param out: the new bag folder; must not exist.
    :param report: a :func:`check_bag` report of ``path`` to reuse.
    :return: what was written.
    :raises BagExistsError: where ``out`` exists.
    :raises NotABagError: where nothing is recoverable because no MCAP header could be read.
    """
    from bilinear_aod.episodes.writer import BagWriter

    out = Path(out)
    if out.exists():
        raise BagExistsError(out)
    report = report or check_bag(path)
    if not any(f.profile or f.chunks for f in report.files):
        raise NotABagError(path, 'no MCAP header could be read; nothing to salvage')
    custom, distro = _original_metadata(report)
    custom['bilinear_aod.salvaged_from'] = str(Path(path).resolve())
    kept = dropped = 0
    with BagWriter(out, custom_data=custom, ros_distro=distro) as writer:
        copier = _Copier(writer)
        for f in report.files:
            with open(f.path, 'rb') as src:
                for chunk in f.chunks:
                    if not chunk.ok:
                        dropped += 1
                        continue
                    kept += 1
                    body = _mcap.read_at(
                        src, chunk.offset + _mcap.RECORD_HEADER, chunk.record_length - 9
                    )
                    raw = _mcap.inflate_chunk(body, chunk.offset)
                    for _, opcode, rec in _mcap.iter_records(raw, chunk.offset):
                        if opcode == _mcap.OP_MESSAGE:
                            cid, _, log_time, publish_time, data = _mcap.parse_message(
                                rec, chunk.offset
                            )
                            copier.copy(f, cid, log_time, publish_time, data)
                for offset in f.loose_messages:
                    head = _mcap.read_record_head(src, offset, f.size)
                    body = _mcap.read_at(src, offset + _mcap.RECORD_HEADER, head.length)
                    cid, _, log_time, publish_time, data = _mcap.parse_message(body, offset)
                    copier.copy(f, cid, log_time, publish_time, data)
    return SalvageResult(out, copier.written, kept, dropped, report, copier.skipped)
