"""Salvage: copy every intact chunk's messages of a damaged bag into a new, valid bag.

The input is only ever opened for reading; :func:`salvage_bag` works from a
:func:`~bilinear_aod.episodes.check.check_bag` report.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from bilinear_aod.episodes import _mcap
from bilinear_aod.episodes.check import check_bag
from bilinear_aod.episodes.errors import BagExistsError, BagWriteError, NotABagError
from bilinear_aod.episodes.metadata import (
    default_ros_distro,
    load_yaml,
    parse_qos_profiles,
)
from bilinear_aod.episodes.reader import UndecodableMessage, decode_error
from bilinear_aod.episodes.report import CheckReport, FileReport
from bilinear_aod.episodes.writer import BagWriter

__all__ = ['SalvageResult', 'salvage_bag']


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
    undecodable: list[UndecodableMessage] = field(default_factory=list)
    """Messages left out because they do not decode as their schema says."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return {
            'path': str(self.path),
            'messages': dict(sorted(self.messages.items())),
            'chunks_kept': self.chunks_kept,
            'chunks_dropped': self.chunks_dropped,
            'skipped': dict(sorted(self.skipped.items())),
            'undecodable': [m._asdict() for m in self.undecodable],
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
        self.undecodable: list[UndecodableMessage] = []

    def copy(self, f: FileReport, cid: int, log_time: int, publish_time: int, data: bytes) -> None:
        channel = f.channels.get(cid)
        schema = f.schemas.get(channel.schema_id) if channel is not None else None
        if channel is None or schema is None:
            self.skipped[f'channel {cid}'] += 1
            return
        error = decode_error(f.path, channel, schema, data)
        if error is not None:
            found = UndecodableMessage(str(f.path), channel.topic, log_time, error)
            self.undecodable.append(found)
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

    A message that does not decode as its schema says is left out (see
    :attr:`SalvageResult.undecodable`); one whose schema we cannot read is copied as it is.

    :param path: the damaged bag (folder or ``.mcap``); only read.
    :param out: the new bag folder; must not exist.
    :param report: a :func:`check_bag` report of ``path`` to reuse.
    :return: what was written.
    :raises BagExistsError: where ``out`` exists.
    :raises NotABagError: where nothing is recoverable because no MCAP header could be read.
    """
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
    return SalvageResult(
        out, copier.written, kept, dropped, report, copier.skipped, copier.undecodable
    )
