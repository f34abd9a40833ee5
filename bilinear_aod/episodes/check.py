"""Bag integrity: verify every record, CRC and index of a bag and say what is damaged.

:func:`check_bag` scans each ``.mcap`` (:func:`~bilinear_aod.episodes.scan.scan_file`: every
record, every chunk CRC, the data-section CRC, the summary, the message indexes, each schema
against our ``.msg`` files) and checks ``metadata.yaml`` against what the files hold. It
reports each problem with its file offset and chunk number, and what is recoverable, by topic;
:func:`~bilinear_aod.episodes.salvage.salvage_bag` copies what is.

Then it reads what is readable, message by message: every message that does not decode as its
schema says is named (``decode``), every episode with a gap in its protocol (a STEP, view,
image, detection or NextView missing, no START or no terminal event) is named with what is
missing (``protocol``), and the recorder's own loss counts (:mod:`~bilinear_aod.episodes.
recording`) are reported (``loss``): a bag can be intact as a file and still not hold what the
graph sent.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
import warnings

from bilinear_aod.episodes._layout import resolve
from bilinear_aod.episodes.errors import BagError
from bilinear_aod.episodes.metadata import (
    BagMetadata,
)
from bilinear_aod.episodes.reader import BagReader
from bilinear_aod.episodes.recording import LOSS_KINDS
from bilinear_aod.episodes.report import ERROR, WARNING, CheckReport, Problem
from bilinear_aod.episodes.scan import scan_file
from bilinear_aod.episodes.transitions import EpisodeAssembler
from bilinear_aod.interfaces.messages import EPISODE_EVENT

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
    if any(f.profile for f in report.files):
        _check_content(report)
    return report


def _check_content(report: CheckReport) -> None:
    """Decode every readable message, rebuild the episodes, read the recorder's counts."""
    bag = str(report.path)

    def add(kind: str, text: str, severity: str = ERROR) -> None:
        report.problems.append(Problem(kind, text, bag, severity=severity))

    with warnings.catch_warnings():
        warnings.simplefilter('ignore')  # what it would warn about is reported here
        try:
            reader = BagReader(report.path, on_damage='ignore')
        except BagError as exc:
            add('format', f'cannot read the messages: {exc}')
            return
        with reader:
            namespaces = sorted(
                t.name.removesuffix('/episode')
                for t in reader.topics.values()
                if t.typename == EPISODE_EVENT and t.name.endswith('/episode')
            )
            assemblers = [EpisodeAssembler(namespace=ns or '/') for ns in namespaces]
            episodes = []
            # a topic recorded with another definition is reported by the scan already
            readable = set(reader.topics) - set(reader.schema_problems())
            try:
                for message in reader.messages(readable):
                    for assembler in assemblers:
                        episodes.extend(assembler.add(message))
            except BagError as exc:
                add('format', f'messages not read past this: {exc}')
            for assembler in assemblers:
                episodes.extend(assembler.finish())
            for found in reader.undecodable_messages:
                add(
                    'decode',
                    f'the message on {found.topic} at log time {found.log_time} does not '
                    f'decode as its schema says ({found.error}); readers skip it, --salvage '
                    'leaves it out',
                )
            extra = sum(reader.undecodable.values()) - len(reader.undecodable_messages)
            if extra > 0:
                add('decode', f'{extra} more undecodable messages')
            status = reader.recorder_status()
    report.undecodable = dict(reader.undecodable)
    report.episodes = Counter(str(e.outcome) for e in episodes)
    for episode in episodes:
        for text in episode.ignored_events:
            add('foreign', f'episode {episode.episode_id}: {text}', WARNING)
        if not episode.problems:
            continue
        report.incomplete.append(episode.episode_id)
        # A gap in an episode that ended with END is a recording loss. One in an ERROR or
        # ABORTED episode is what the graph did; an episode without its terminal event is
        # where the bag starts or ends (or the recorder stopped) mid-episode.
        add(
            'protocol',
            f'episode {episode.episode_id} ({episode.outcome}) is incomplete: '
            + '; '.join(episode.problems),
            ERROR if episode.counted else WARNING,
        )
    report.recorder = status
    if status is not None:
        for (kind, topic), n in sorted(status.losses.items()):
            meaning = LOSS_KINDS.get(kind, 'lost')
            add('loss', f'the recorder counted {n} messages on {topic} {meaning} ({kind})')
        if not status.final:
            add(
                'loss',
                'the recorder did not close the bag: its loss counts are those of its last '
                'status record while running',
                WARNING,
            )


# -- salvage ---------------------------------------------------------------------------------
