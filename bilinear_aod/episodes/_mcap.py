"""Low-level MCAP record access that survives damaged files.

``mcap``'s readers stop at the first problem; checking and salvaging need to walk a file record
by record, say where each record starts, tell a truncated record from a corrupt one, and go on
where possible. Every read here is bounded by the file size, so a corrupt length field cannot
make us allocate gigabytes. Nothing here raises anything but :class:`RecordError`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
import io
import struct
from typing import IO, Any
import zlib

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import (
    Channel,
    ChunkIndex,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b'\x89MCAP0\r\n'

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_ATTACHMENT_INDEX = 0x0A
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_METADATA_INDEX = 0x0D
OP_SUMMARY_OFFSET = 0x0E
OP_DATA_END = 0x0F

OP_NAMES = {
    OP_HEADER: 'Header',
    OP_FOOTER: 'Footer',
    OP_SCHEMA: 'Schema',
    OP_CHANNEL: 'Channel',
    OP_MESSAGE: 'Message',
    OP_CHUNK: 'Chunk',
    OP_MESSAGE_INDEX: 'MessageIndex',
    OP_CHUNK_INDEX: 'ChunkIndex',
    OP_ATTACHMENT: 'Attachment',
    OP_ATTACHMENT_INDEX: 'AttachmentIndex',
    OP_STATISTICS: 'Statistics',
    OP_METADATA: 'Metadata',
    OP_METADATA_INDEX: 'MetadataIndex',
    OP_SUMMARY_OFFSET: 'SummaryOffset',
    OP_DATA_END: 'DataEnd',
}

RECORD_HEADER = 9  # opcode (1) + length (8)
FOOTER_RECORD = RECORD_HEADER + 20
DATA_END_RECORD = RECORD_HEADER + 4
MAX_CHUNK_UNCOMPRESSED = 1 << 31  # refuse to inflate a chunk beyond 2 GiB
_MESSAGE_HEAD = struct.Struct('<HIQQ')
_CHUNK_HEAD = struct.Struct('<QQQII')


class RecordError(Exception):
    """A record that is missing, cut short or does not parse.

    :param offset: file offset of the record (or of the chunk holding it).
    :param text: what is wrong.
    :param truncated: whether the file simply ends inside the record.
    """

    def __init__(self, offset: int, text: str, *, truncated: bool = False) -> None:
        super().__init__(text)
        self.offset = offset
        self.text = text
        self.truncated = truncated


def op_name(opcode: int) -> str:
    """Name of an opcode, ``opcode 0x..`` for unknown ones."""
    return OP_NAMES.get(opcode, f'opcode 0x{opcode:02x}')


def file_size(f: IO[bytes]) -> int:
    """Size of a seekable file."""
    return f.seek(0, io.SEEK_END)


def read_at(f: IO[bytes], offset: int, length: int) -> bytes:
    """Read exactly ``length`` bytes at ``offset`` (fewer only at the end of the file)."""
    f.seek(offset)
    return f.read(length)


def parse_record(opcode: int, body: bytes | memoryview, offset: int) -> Any:
    """Parse a non-chunk record body with ``mcap.records``.

    :raises RecordError: where the body is too short or malformed for its opcode.
    """
    parsers: dict[int, Any] = {
        OP_HEADER: Header,
        OP_FOOTER: Footer,
        OP_SCHEMA: Schema,
        OP_CHANNEL: Channel,
        OP_CHUNK_INDEX: ChunkIndex,
        OP_STATISTICS: Statistics,
        OP_METADATA: Metadata,
        OP_METADATA_INDEX: MetadataIndex,
        OP_SUMMARY_OFFSET: SummaryOffset,
    }
    cls = parsers.get(opcode)
    if cls is None:
        return None
    stream = ReadDataStream(io.BytesIO(bytes(body)))
    try:
        record = cls.read(stream)
    except (McapError, struct.error, UnicodeDecodeError, ValueError) as exc:
        raise RecordError(offset, f'{op_name(opcode)} record does not parse ({exc})') from exc
    if stream.count > len(body):
        raise RecordError(offset, f'{op_name(opcode)} record overruns its length')
    return record


def parse_message(body: bytes | memoryview, offset: int) -> tuple[int, int, int, int, bytes]:
    """Parse a Message record body: (channel_id, sequence, log_time, publish_time, data)."""
    if len(body) < _MESSAGE_HEAD.size:
        raise RecordError(offset, f'Message record of {len(body)} bytes is shorter than 22')
    channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(body)
    return channel_id, sequence, log_time, publish_time, bytes(body[_MESSAGE_HEAD.size :])


def parse_message_index(
    body: bytes | memoryview, offset: int
) -> tuple[int, list[tuple[int, int]]]:
    """Parse a MessageIndex record body: (channel_id, [(log_time, offset in chunk)])."""
    if len(body) < 6:
        raise RecordError(offset, 'MessageIndex record is shorter than 6 bytes')
    channel_id, size = struct.unpack_from('<HI', body)
    if size % 16 or 6 + size > len(body):
        raise RecordError(offset, f'MessageIndex record declares {size} bytes of entries')
    entries = [struct.unpack_from('<QQ', body, 6 + 16 * i) for i in range(size // 16)]
    return channel_id, entries


@dataclass
class ChunkHead:
    """The fields of a Chunk record before its data."""

    message_start_time: int
    message_end_time: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    data_offset: int
    """Offset of the compressed data inside the record body."""
    data_size: int


def parse_chunk_head(body: bytes | memoryview, offset: int) -> ChunkHead:
    """Parse the fixed part of a Chunk record and check that the data fits the record."""
    if len(body) < _CHUNK_HEAD.size:
        raise RecordError(offset, 'Chunk record is too short for its header fields')
    start, end, usize, crc, clen = _CHUNK_HEAD.unpack_from(body)
    pos = _CHUNK_HEAD.size
    if pos + clen + 8 > len(body):
        raise RecordError(offset, f'Chunk compression name of {clen} bytes overruns the record')
    try:
        compression = bytes(body[pos : pos + clen]).decode('utf-8')
    except UnicodeDecodeError as exc:
        raise RecordError(offset, 'Chunk compression name is not UTF-8') from exc
    pos += clen
    (dsize,) = struct.unpack_from('<Q', body, pos)
    pos += 8
    if pos + dsize > len(body):
        raise RecordError(
            offset, f'Chunk declares {dsize} bytes of data but its record holds {len(body) - pos}'
        )
    return ChunkHead(start, end, usize, crc, compression, pos, dsize)


def inflate_chunk(body: bytes | memoryview, offset: int, *, check_crc: bool = True) -> bytes:
    """Decompress a Chunk record body and check its size and CRC.

    :param body: the record body.
    :param offset: the record's file offset (for messages).
    :param check_crc: verify ``uncompressed_crc`` where it is not 0.
    :return: the uncompressed records.
    :raises RecordError: on an unknown compression, data that do not decompress, a size or a
        CRC that does not match.
    """
    head = parse_chunk_head(body, offset)
    data = memoryview(body)[head.data_offset : head.data_offset + head.data_size]
    if head.uncompressed_size > MAX_CHUNK_UNCOMPRESSED:
        raise RecordError(offset, f'Chunk declares {head.uncompressed_size} uncompressed bytes')
    try:
        if head.compression == '':
            raw = bytes(data)
        elif head.compression == 'zstd':
            import zstandard

            raw = zstandard.ZstdDecompressor().decompress(
                data, max_output_size=head.uncompressed_size
            )
        elif head.compression == 'lz4':
            import lz4.frame

            raw = lz4.frame.decompress(bytes(data))
        else:
            raise RecordError(offset, f'Chunk uses unknown compression {head.compression!r}')
    except RecordError:
        raise
    except Exception as exc:  # zstd / lz4 raise their own error types
        raise RecordError(offset, f'Chunk data do not decompress ({exc})') from exc
    if len(raw) != head.uncompressed_size:
        raise RecordError(
            offset,
            f'Chunk decompresses to {len(raw)} bytes, its header says {head.uncompressed_size}',
        )
    if check_crc and head.uncompressed_crc:
        crc = zlib.crc32(raw)
        if crc != head.uncompressed_crc:
            raise RecordError(
                offset,
                f'Chunk CRC mismatch: stored {head.uncompressed_crc:#010x}, computed {crc:#010x}',
            )
    return raw


def iter_records(buf: bytes | memoryview, base: int = 0) -> Iterator[tuple[int, int, memoryview]]:
    """Records in a buffer (a chunk's content): (offset in buffer, opcode, body).

    :param buf: the bytes.
    :param base: file offset to report in errors.
    :raises RecordError: when a record header or body overruns the buffer.
    """
    view = memoryview(buf)
    pos = 0
    end = len(view)
    while pos < end:
        if pos + RECORD_HEADER > end:
            raise RecordError(base, f'record header at {pos} in chunk overruns it')
        opcode = view[pos]
        (length,) = struct.unpack_from('<Q', view, pos + 1)
        if pos + RECORD_HEADER + length > end:
            raise RecordError(
                base, f'{op_name(opcode)} record at {pos} in chunk declares {length} bytes'
            )
        yield pos, opcode, view[pos + RECORD_HEADER : pos + RECORD_HEADER + length]
        pos += RECORD_HEADER + length


@dataclass
class RecordHead:
    """Where a record of the data section lies."""

    offset: int
    opcode: int
    length: int
    """Body length."""

    @property
    def end(self) -> int:
        """Offset just past the record."""
        return self.offset + RECORD_HEADER + self.length


def read_record_head(f: IO[bytes], offset: int, limit: int) -> RecordHead:
    """Read the 9-byte header of the record at ``offset`` and check it fits before ``limit``.

    :raises RecordError: (truncated) where the file ends inside the record.
    """
    head = read_at(f, offset, RECORD_HEADER)
    if len(head) < RECORD_HEADER:
        raise RecordError(
            offset,
            f'file ends {limit - offset} bytes into a record header at offset {offset}',
            truncated=True,
        )
    opcode = head[0]
    (length,) = struct.unpack_from('<Q', head, 1)
    if offset + RECORD_HEADER + length > limit:
        raise RecordError(
            offset,
            f'{op_name(opcode)} record at offset {offset} declares {length} bytes but only '
            f'{max(0, limit - offset - RECORD_HEADER)} remain (the file is cut short there, or '
            'the length field is corrupt)',
            truncated=True,
        )
    return RecordHead(offset, opcode, length)


def read_header(f: IO[bytes], size: int) -> tuple[Header, int]:
    """Check the leading magic and read the Header record.

    :return: the header and the offset just past it.
    :raises RecordError: where the magic or the header is missing or wrong.
    """
    magic = read_at(f, 0, len(MAGIC))
    if magic != MAGIC[: len(magic)] or not magic:
        raise RecordError(0, f'not an MCAP file: leading magic is {magic[:8].hex(" ") or "empty"}')
    if len(magic) < len(MAGIC):
        raise RecordError(0, f'file ends inside the leading magic ({size} bytes)', truncated=True)
    head = read_record_head(f, len(MAGIC), size)
    if head.opcode != OP_HEADER:
        raise RecordError(
            head.offset, f'first record is {op_name(head.opcode)}, not a Header record'
        )
    header = parse_record(OP_HEADER, read_at(f, head.offset + RECORD_HEADER, head.length), 8)
    return header, head.end


@dataclass
class SummaryData:
    """What the summary section holds."""

    footer: Footer
    data_end_offset: int
    """Offset of the DataEnd record (just before the summary), or -1 if unknown."""
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    statistics: Statistics | None = None
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    summary_offsets: list[SummaryOffset] = field(default_factory=list)
    group_offsets: dict[int, list[tuple[int, int]]] = field(default_factory=dict)
    """opcode -> [(offset, end)] of the records actually found in the summary."""


def read_footer(f: IO[bytes], size: int) -> Footer:
    """Read the Footer record and the trailing magic.

    :raises RecordError: (truncated) where either is missing.
    """
    if size < len(MAGIC) * 2 + FOOTER_RECORD:
        raise RecordError(size, 'file too short for a footer', truncated=True)
    tail = read_at(f, size - len(MAGIC), len(MAGIC))
    if tail != MAGIC:
        raise RecordError(
            size - len(MAGIC),
            'no trailing magic: the file was not finished (a writer that stopped early)',
            truncated=True,
        )
    offset = size - len(MAGIC) - FOOTER_RECORD
    raw = read_at(f, offset, FOOTER_RECORD)
    if raw[0] != OP_FOOTER or struct.unpack_from('<Q', raw, 1)[0] != 20:
        raise RecordError(offset, 'the record before the trailing magic is not a Footer')
    return parse_record(OP_FOOTER, raw[RECORD_HEADER:], offset)


def read_summary(f: IO[bytes], size: int, *, check_crc: bool = True) -> SummaryData:
    """Read the footer and the whole summary section.

    :raises RecordError: where the footer is missing, the summary CRC does not match or a
        summary record does not parse.
    """
    footer = read_footer(f, size)
    footer_offset = size - len(MAGIC) - FOOTER_RECORD
    start = footer.summary_start
    summary = SummaryData(footer=footer, data_end_offset=-1)
    if start == 0:
        data_end = footer_offset - DATA_END_RECORD
        summary.data_end_offset = data_end if data_end >= len(MAGIC) else -1
        return summary
    if not len(MAGIC) < start <= footer_offset:
        raise RecordError(footer_offset, f'Footer summary_start {start} is outside the file')
    if check_crc and footer.summary_crc:
        crc = zlib.crc32(read_at(f, start, footer_offset - start))
        crc = zlib.crc32(read_at(f, footer_offset, RECORD_HEADER + 16), crc)
        if crc != footer.summary_crc:
            raise RecordError(
                start,
                f'summary CRC mismatch: stored {footer.summary_crc:#010x}, computed {crc:#010x}',
            )
    summary.data_end_offset = start - DATA_END_RECORD
    pos = start
    while pos < footer_offset:
        head = read_record_head(f, pos, footer_offset)
        body = read_at(f, pos + RECORD_HEADER, head.length)
        record = parse_record(head.opcode, body, pos)
        summary.group_offsets.setdefault(head.opcode, []).append((pos, head.end))
        if isinstance(record, Schema):
            summary.schemas[record.id] = record
        elif isinstance(record, Channel):
            summary.channels[record.id] = record
        elif isinstance(record, ChunkIndex):
            summary.chunk_indexes.append(record)
        elif isinstance(record, Statistics):
            summary.statistics = record
        elif isinstance(record, MetadataIndex):
            summary.metadata_indexes.append(record)
        elif isinstance(record, SummaryOffset):
            summary.summary_offsets.append(record)
        pos = head.end
    return summary
