"""The record-by-record scanner of one ``.mcap`` file, shared by the check and the reader.

:func:`scan_file` walks the file record by record (never trusting a length it has not checked
against the file size), inflates every chunk and checks its CRC, recomputes the data-section
CRC, reads the message indexes and the summary, and records every schema, channel and chunk it
could read, so that :class:`~bilinear_aod.episodes.reader.BagReader` can read a damaged file up
to its last complete chunk. The summary and channels it found are then checked by
:mod:`bilinear_aod.episodes.file_checks`.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import IO, Any
import zlib

from bilinear_aod.episodes import _mcap
from bilinear_aod.episodes.file_checks import check_channels, check_summary
from bilinear_aod.episodes.report import WARNING, ChunkReport, FileReport

__all__ = ['scan_file']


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
            check_summary(report, summary)
        check_channels(report)
    return report
