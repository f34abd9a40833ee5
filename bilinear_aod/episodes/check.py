"""Bag integrity: verify every record, CRC and index of a bag and say what is damaged.

:func:`check_bag` scans each ``.mcap`` (:func:`~bilinear_aod.episodes.scan.scan_file`: every
record, every chunk CRC, the data-section CRC, the summary, the message indexes, each schema
against our ``.msg`` files) and checks ``metadata.yaml`` against what the files hold. It
reports each problem with its file offset and chunk number, and what is recoverable, by topic;
:func:`~bilinear_aod.episodes.salvage.salvage_bag` copies what is.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from bilinear_aod.episodes._layout import resolve
from bilinear_aod.episodes.metadata import (
    BagMetadata,
)
from bilinear_aod.episodes.report import ERROR, WARNING, CheckReport, Problem
from bilinear_aod.episodes.scan import scan_file

__all__ = ['check_bag']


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
