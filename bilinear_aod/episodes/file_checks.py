"""The checks of one scanned ``.mcap`` file: its summary against its data, and its channels.

:func:`check_summary` compares the summary section (statistics, chunk indexes, summary offsets)
with what the scan read; :func:`check_channels` checks each channel's schema against our
``.msg`` files and the messages against their channels.
"""

from __future__ import annotations

from collections import Counter

import yaml

from bilinear_aod.episodes import _mcap
from bilinear_aod.episodes.metadata import (
    parse_qos_profiles,
)
from bilinear_aod.episodes.report import WARNING, FileReport
from bilinear_aod.episodes.schema import is_ours, normalize_typename, schema_differences

__all__ = ['check_channels', 'check_summary']


def check_summary(report: FileReport, summary: _mcap.SummaryData) -> None:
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


def check_channels(report: FileReport) -> None:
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
