"""The episode recorder: every topic of the graph into a rosbag2 bag (MCAP), as received.

It subscribes *raw* to every topic of :data:`bilinear_aod.interfaces.TOPICS` (or the ones
named) and writes each payload's CDR bytes unchanged with :class:`~bilinear_aod.episodes.
BagWriter`, the receive time as log time. The open chunk is closed and handed to the operating
system after every ``END``, ``ERROR`` or ``ABORTED`` event, so a recorder killed with
``SIGKILL`` leaves a bag that :func:`~bilinear_aod.episodes.check_bag` and
:func:`~bilinear_aod.episodes.salvage_bag` read up to the last finished episode (the writer
also closes chunks by size and age). :meth:`EpisodeRecorder.close` finishes the bag: summary,
statistics and ``metadata.yaml``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from bilinear_aod.episodes.writer import (
    DEFAULT_CHUNK_SIZE,
    DEFAULT_MAX_CHUNK_DURATION_NS,
    BagWriter,
)
from bilinear_aod.interfaces import NAMESPACE, TOPICS, messages
from bilinear_aod.interfaces import topic as graph_topic
from bilinear_aod.interfaces.codec import decode
from bilinear_aod.nodes.base import NodeLogic, Ports

__all__ = ['EpisodeRecorder', 'RecorderParams', 'default_bag_path']

_TERMINAL = (messages.END, messages.ERROR, messages.ABORTED)


def default_bag_path(prefix: str = 'episodes') -> Path:
    """``bags/<prefix>-<local time>`` under the working directory.

    :param prefix: the name's prefix.
    :return: a path that does not exist yet (a counter is added if needed).
    """
    stamp = datetime.now().strftime('%Y%m%d-%H%M%S')
    path = Path('bags') / f'{prefix}-{stamp}'
    n = 1
    while path.exists():
        n += 1
        path = Path('bags') / f'{prefix}-{stamp}-{n}'
    return path


@dataclass(frozen=True)
class RecorderParams:
    """Parameters of the episode recorder."""

    output: str = ''
    """Bag folder to create (must not exist); empty: ``bags/episodes-<local time>``."""
    topics: str = ''
    """Comma-separated relative topic names to record; empty: every topic of the graph."""
    compression: str = 'zstd'
    """Chunk compression: ``zstd``, ``lz4`` or ``none``."""
    chunk_size: int = DEFAULT_CHUNK_SIZE
    """Uncompressed bytes after which a chunk is closed."""
    max_chunk_duration_s: float = DEFAULT_MAX_CHUNK_DURATION_NS / 1e9
    """Seconds of log time after which a chunk is closed even if it is small."""
    fsync: bool = False
    """Also fsync every chunk (survives power loss, not only a crash)."""

    def __post_init__(self) -> None:
        if self.compression not in ('zstd', 'lz4', 'none'):
            raise ValueError(f'compression must be zstd, lz4 or none, got {self.compression!r}')
        if self.chunk_size < 1 or self.max_chunk_duration_s <= 0:
            raise ValueError('chunk_size and max_chunk_duration_s must be positive')
        known = {t.name for t in TOPICS}
        unknown = sorted(set(self.topic_names()) - known)
        if unknown:
            raise ValueError(f'topics {unknown} are not in the graph; known: {sorted(known)}')

    def topic_names(self) -> list[str]:
        """The relative topic names to record."""
        if not self.topics:
            return [t.name for t in TOPICS]
        return [
            t.strip().removeprefix(NAMESPACE + '/') for t in self.topics.split(',') if t.strip()
        ]


class EpisodeRecorder(NodeLogic):
    """Writes what it receives into a bag.

    :param params: its parameters.
    :param ports: its ports; bag topics are ``<ports.namespace>/<topic>``.
    """

    NAME = 'episode_recorder'
    PARAMS = RecorderParams
    PUBLISHES = ()
    RAW = True
    SUBSCRIPTION_DEPTH = 1000
    """Its readers hold up to 1,000 samples per topic while it writes: a burst (1,000 images
    a second) or a slow chunk write must not overwrite what it has not taken yet (at depth 10
    it lost 1 image of 3,000 in a loaded CI run)."""
    tick_period_s = 1.0

    def __init__(self, params: RecorderParams, ports: Ports) -> None:
        super().__init__(params, ports)
        self.path = Path(params.output) if params.output else default_bag_path()
        self.namespace = ports.namespace.rstrip('/') or ''
        self.bag = BagWriter(
            self.path,
            chunk_size=params.chunk_size,
            max_chunk_duration_ns=int(params.max_chunk_duration_s * 1e9),
            compression='' if params.compression == 'none' else params.compression,
            fsync=params.fsync,
        )
        self.episodes_closed = 0
        """Terminal events recorded."""
        self._open: set[str] = set()
        self.log.info(f'recording {", ".join(params.topic_names())} into {self.path}')

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self.bag.message_count

    @property
    def open_episodes(self) -> set[str]:
        """Episodes with a START and no terminal event yet."""
        return set(self._open)

    def subscriptions(self) -> dict[str, Callable[[Any], None]]:
        """A raw handler per recorded topic."""
        return {name: self._writer_for(name) for name in self.params.topic_names()}

    def _writer_for(self, name: str) -> Callable[[Any], None]:
        # the type follows from the relative name, whatever namespace the graph runs in
        topic, typename = f'{self.namespace}/{name}', graph_topic(name).typename
        if name == 'episode':
            return lambda payload: self.on_episode(payload, topic)
        return lambda payload: self.write(topic, payload, typename)

    def write(self, topic: str, payload: bytes, typename: str | None = None) -> None:
        """Record one payload at the current time.

        :param topic: absolute topic name, in any namespace.
        :param payload: the CDR bytes as received.
        :param typename: its type; ``None``: the graph's type of ``topic``'s last name.
        """
        if self.bag.finished:
            return
        if typename is None:
            typename = graph_topic(topic.rsplit('/', 1)[-1]).typename
        self.bag.write(topic, bytes(payload), self.ports.now_ns(), typename)

    def on_episode(self, payload: bytes, topic: str = NAMESPACE + '/episode') -> None:
        """Record an episode event; flush the bag after a terminal one."""
        self.write(topic, payload, messages.EPISODE_EVENT)
        try:
            event = decode(payload, messages.EPISODE_EVENT)
        except Exception as exc:  # noqa: BLE001 - recorded as it came; only bookkeeping lost
            self.log.warning(f'recorded an undecodable episode event: {exc}')
            return
        if int(event.event) == messages.START:
            self._open.add(event.episode_id)
        elif int(event.event) in _TERMINAL:
            self._open.discard(event.episode_id)
            self.episodes_closed += 1
            if not self.bag.finished:
                self.bag.flush()

    def close(self) -> None:
        """Finish the bag (summary, statistics, ``metadata.yaml``). Safe to call twice."""
        if self.bag.finished:
            return
        self.bag.finish()
        left = f'; {len(self._open)} episodes left open' if self._open else ''
        self.log.info(f'wrote {self.bag.message_count} messages to {self.path}{left}')
