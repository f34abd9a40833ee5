"""What the recorder knows it did not record: its loss counts, as a bag carries them.

The episode recorder (:class:`bilinear_aod.nodes.EpisodeRecorder`) counts every message it
received but did not write, by kind and topic, and writes the counts into the bag as an MCAP
Metadata record named :data:`STATUS_RECORD` (again every second while they change, and when it
closes the bag, so that a killed recorder's bag still carries its last counts), and into
``metadata.yaml``'s ``custom_data`` when it finishes. :class:`RecorderStatus` is that record;
``bag info`` and ``bag check`` read it back with :meth:`RecorderStatus.from_metadata`.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

__all__ = ['LOSS_KINDS', 'STATUS_RECORD', 'RecorderStatus']

STATUS_RECORD = 'bilinear_aod.recorder_status'
"""Name of the MCAP Metadata record (and prefix of the ``custom_data`` keys)."""

LOSS_KINDS: dict[str, str] = {
    'sample_lost': 'lost by DDS before the reader had them (DDS SAMPLE_LOST status)',
    'sample_rejected': 'rejected by the reader for lack of resources (DDS SAMPLE_REJECTED)',
    'queue_overflow': "dropped because the recorder's writer queue was full",
    'undecodable': 'refused because they do not decode as their schema says',
    'write_failed': 'that the bag writer refused',
}
"""Every kind of loss the recorder counts, with what it means."""


@dataclass
class RecorderStatus:
    """The recorder's counts: what it received, wrote, and lost by kind and topic."""

    received: int = 0
    """Messages handed to the recorder by its transport."""
    written: int = 0
    """Messages written into the bag."""
    losses: Counter[tuple[str, str]] = field(default_factory=Counter)
    """``(kind, topic)`` -> messages lost; kinds are the keys of :data:`LOSS_KINDS`."""
    final: bool = False
    """Whether the recorder wrote it when it closed the bag (else: its last count while
    running, e.g. in the bag of a recorder that was killed)."""

    @property
    def lost(self) -> int:
        """Messages lost, all kinds together."""
        return sum(self.losses.values())

    def by_kind(self) -> Counter[str]:
        """Messages lost per kind."""
        out: Counter[str] = Counter()
        for (kind, _), n in self.losses.items():
            out[kind] += n
        return out

    def to_metadata(self) -> dict[str, str]:
        """The Metadata record's key/values (``loss.<kind>.<topic>``: count)."""
        out = {
            'received': str(self.received),
            'written': str(self.written),
            'final': 'true' if self.final else 'false',
        }
        for (kind, topic), n in sorted(self.losses.items()):
            out[f'loss.{kind}.{topic}'] = str(n)
        return out

    @classmethod
    def from_metadata(cls, values: dict[str, str]) -> RecorderStatus:
        """Read it back from a Metadata record (unknown keys are ignored).

        :param values: the record's key/values.
        :return: the status.
        :raises ValueError: where a count is not an integer.
        """
        status = cls(
            received=int(values.get('received', 0)),
            written=int(values.get('written', 0)),
            final=values.get('final') == 'true',
        )
        for key, value in values.items():
            if key.startswith('loss.'):
                kind, _, topic = key.removeprefix('loss.').partition('.')
                status.losses[(kind, topic)] += int(value)
        return status

    def describe(self) -> list[str]:
        """One line per kind and topic of loss, e.g. ``queue_overflow /aod/image: 3``."""
        return [f'{kind} {topic}: {n}' for (kind, topic), n in sorted(self.losses.items())]

    def to_dict(self) -> dict[str, object]:
        """JSON-ready form."""
        return {
            'received': self.received,
            'written': self.written,
            'lost': self.lost,
            'final': self.final,
            'losses': [
                {'kind': kind, 'topic': topic, 'count': n}
                for (kind, topic), n in sorted(self.losses.items())
            ],
        }
