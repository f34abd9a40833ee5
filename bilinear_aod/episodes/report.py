"""What a bag check found: problems with their place, per chunk, per file and per bag.

:class:`Problem` is one finding (kind, text, file, offset, chunk, severity); :class:`FileReport`
is what :func:`~bilinear_aod.episodes.scan.scan_file` learns of one ``.mcap``;
:class:`CheckReport` is :func:`~bilinear_aod.episodes.check.check_bag`'s answer for a bag.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bilinear_aod.episodes import _mcap
from bilinear_aod.episodes._layout import BagLayout
from bilinear_aod.episodes.recording import RecorderStatus

__all__ = ['ERROR', 'WARNING', 'ChunkReport', 'CheckReport', 'FileReport', 'Problem']

ERROR = 'error'
WARNING = 'warning'


@dataclass
class Problem:
    """One thing wrong with a bag."""

    kind: str
    """``truncated``, ``corrupt``, ``crc``, ``summary``, ``index``, ``metadata``, ``schema``,
    ``format``; ``decode`` (a message that does not decode), ``protocol`` (an episode with a
    gap), ``loss`` (what the recorder counted as not recorded) or ``foreign`` (an event an
    episode went on after: forged, or another node's; ignored in its outcome)."""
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
    """Bag-level problems (layout, metadata.yaml, content); file problems are in ``files``."""
    episodes: Counter[str] = field(default_factory=Counter)
    """Episodes rebuilt from the readable messages, per outcome."""
    incomplete: list[str] = field(default_factory=list)
    """Ids of the episodes with a gap in their protocol (see the ``protocol`` problems)."""
    undecodable: dict[str, int] = field(default_factory=dict)
    """Messages that do not decode as their schema says, per topic."""
    recorder: RecorderStatus | None = None
    """The recorder's loss counts, where the bag carries them."""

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
            'episodes': dict(sorted(self.episodes.items())),
            'incomplete_episodes': list(self.incomplete),
            'undecodable': dict(sorted(self.undecodable.items())),
            'recorder': self.recorder.to_dict() if self.recorder is not None else None,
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
        if self.episodes:
            lines.append(
                f'  episodes: {sum(self.episodes.values())} ('
                + ', '.join(f'{k} {n}' for k, n in sorted(self.episodes.items()))
                + f'), {len(self.incomplete)} incomplete'
            )
            if self.incomplete:
                shown = ', '.join(self.incomplete[:20])
                more = len(self.incomplete) - 20
                shown += f' and {more} more' if more > 0 else ''
                lines.append(f'    incomplete: {shown}')
        if self.recorder is not None:
            r = self.recorder
            lines.append(
                f'  recorder: received {r.received}, wrote {r.written}, lost {r.lost}'
                + ('' if r.final else ' (as of its last status record: it did not close the bag)')
            )
            lines.extend(f'    {line}' for line in r.describe())
        else:
            lines.append('  recorder: no loss counts in the bag (another recorder wrote it)')
        if not self.ok:
            lines.append('  `bag check BAG --salvage OUT` copies the recoverable messages')
        return '\n'.join(lines)


# -- scanning one file -----------------------------------------------------------------------
