"""The episode recorder: every topic of the graph into a rosbag2 bag (MCAP), as received.

It subscribes *raw* to every topic of :data:`bilinear_aod.interfaces.TOPICS` (or the ones
named) and writes each payload's CDR bytes unchanged with :class:`~bilinear_aod.episodes.
BagWriter`, the receive time as log time.

It never loses a message silently. The receiving (DDS) thread only stamps each payload and
puts it on a bounded writer queue (``queue_messages``, ``queue_bytes``); a writer thread
checks that it decodes as its schema says (strings UTF-8 included) and writes it. Every message
it does not write is counted by kind and topic (:data:`~bilinear_aod.episodes.recording.
LOSS_KINDS`: the transport's DDS sample-lost and sample-rejected counts, queue overflow,
undecodable, refused by the writer), logged as a warning at most once per second per kind and
topic (with the count since the last line), and written into the bag as an MCAP Metadata record
(:class:`~bilinear_aod.episodes.recording.RecorderStatus`, every ``status_period_s`` while the
counts change, and at close) and into ``metadata.yaml``'s ``custom_data``; ``bag check`` and
``bag info`` report them.

The open chunk is closed and handed to the operating
system after every ``END``, ``ERROR`` or ``ABORTED`` event, and after ``flush_idle_s`` without
a message (what arrives after its episode's END), so a recorder killed with ``SIGKILL``
leaves a bag that :func:`~bilinear_aod.episodes.check_bag` and
:func:`~bilinear_aod.episodes.salvage_bag` read up to the last finished episode (the writer
also closes chunks by size and age). :meth:`EpisodeRecorder.close` finishes the bag: summary,
statistics and ``metadata.yaml``.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
import threading
from typing import Any, NamedTuple

from bilinear_aod.episodes.errors import BagError
from bilinear_aod.episodes.recording import LOSS_KINDS, STATUS_RECORD, RecorderStatus
from bilinear_aod.episodes.writer import (
    DEFAULT_CHUNK_SIZE,
    DEFAULT_MAX_CHUNK_DURATION_NS,
    BagWriter,
)
from bilinear_aod.interfaces import NAMESPACE, TOPICS, messages
from bilinear_aod.interfaces import topic as graph_topic
from bilinear_aod.interfaces.codec import decode
from bilinear_aod.interfaces.errors import WireError
from bilinear_aod.nodes.base import NodeLogic, Ports
from bilinear_aod.nodes.guard import RateLimitedLog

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
    queue_messages: int = 10_000
    """Messages the writer queue holds while the writer thread is busy (a full queue drops
    what comes and counts it, ``queue_overflow``); 0: write on the receiving thread."""
    queue_bytes: int = 1 << 30
    """Payload bytes the writer queue holds at most (a message larger than that is still taken
    when the queue is empty)."""
    check_decoding: bool = True
    """Decode each message as its schema says before writing it, and refuse (count and log)
    one that does not, so that no single message makes the bag unreadable."""
    status_period_s: float = 1.0
    """Seconds between the loss-count records written into the bag while the counts change."""
    flush_idle_s: float = 0.5
    """Seconds without a new message after which the open chunk is closed and handed to the
    operating system, so that what arrives after its episode's END (a sample resent after a
    loss on the way, overtaken by the END from another writer) is on disk too; 0: chunks close
    only at terminal events, by size and by age."""

    def __post_init__(self) -> None:
        if self.compression not in ('zstd', 'lz4', 'none'):
            raise ValueError(f'compression must be zstd, lz4 or none, got {self.compression!r}')
        if self.chunk_size < 1 or self.max_chunk_duration_s <= 0:
            raise ValueError('chunk_size and max_chunk_duration_s must be positive')
        if self.queue_messages < 0 or self.queue_bytes < 1 or self.status_period_s <= 0:
            raise ValueError(
                'queue_messages must be >= 0, queue_bytes and status_period_s positive'
            )
        if self.flush_idle_s < 0:
            raise ValueError(f'flush_idle_s must be >= 0, got {self.flush_idle_s}')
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


class _Item(NamedTuple):
    topic: str
    typename: str
    payload: bytes
    log_time: int


_STOP = object()


class EpisodeRecorder(NodeLogic):
    """Writes what it receives into a bag, and counts what it does not.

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
        self._lock = threading.Lock()
        self._status = RecorderStatus()
        self._status_written: dict[str, str] | None = None
        self._status_due = ports.monotonic()
        self._warn = RateLimitedLog(self.log, ports.monotonic)
        self._queue: deque[_Item] = deque()
        self._queued_bytes = 0
        self._busy = False
        self._wake = threading.Condition(self._lock)
        self._thread: threading.Thread | None = None
        self._threaded = params.queue_messages > 0
        self._closing = False
        self._unflushed = 0
        """Messages written since the open chunk was last closed (the writing thread's)."""
        self._written_at = ports.monotonic()
        if self._threaded:
            self._thread = threading.Thread(
                target=self._run, name=f'{self.NAME}-writer', daemon=True
            )
            self._thread.start()
        self.log.info(f'recording {", ".join(params.topic_names())} into {self.path}')

    @property
    def message_count(self) -> int:
        """Messages written so far."""
        return self.bag.message_count

    @property
    def open_episodes(self) -> set[str]:
        """Episodes with a START and no terminal event yet."""
        with self._lock:
            return set(self._open)

    @property
    def status(self) -> RecorderStatus:
        """A copy of its counts now."""
        with self._lock:
            s = self._status
            return RecorderStatus(s.received, s.written, Counter(s.losses), s.final)

    def subscriptions(self) -> dict[str, Callable[[Any], None]]:
        """A raw handler per recorded topic."""
        return {name: self._writer_for(name) for name in self.params.topic_names()}

    def _writer_for(self, name: str) -> Callable[[Any], None]:
        # the type follows from the relative name, whatever namespace the graph runs in
        topic, typename = f'{self.namespace}/{name}', graph_topic(name).typename
        return lambda payload: self.write(topic, payload, typename)

    # -- the receiving thread ----------------------------------------------------------------

    def write(self, topic: str, payload: bytes, typename: str | None = None) -> None:
        """Take one payload at the current time: queue it for the writer (or write it now).

        :param topic: absolute topic name, in any namespace.
        :param payload: the CDR bytes as received.
        :param typename: its type; ``None``: the graph's type of ``topic``'s last name.
        """
        if typename is None:
            typename = graph_topic(topic.rsplit('/', 1)[-1]).typename
        item = _Item(topic, typename, bytes(payload), self.ports.now_ns())
        with self._lock:
            self._status.received += 1
            if self._closing:
                why = 'the recorder is closing'
            elif not self._threaded:
                why = ''
            elif len(self._queue) >= self.params.queue_messages or (
                self._queue and self._queued_bytes + len(item.payload) > self.params.queue_bytes
            ):
                self._status.losses[('queue_overflow', topic)] += 1
                why = f'the writer queue is full ({len(self._queue)} messages, '
                why += f'{self._queued_bytes} bytes)'
            else:
                self._queue.append(item)
                self._queued_bytes += len(item.payload)
                self._wake.notify()
                return
        if self._closing:
            self._count_loss('write_failed', item, why)
        elif why:
            self._loss_warning('queue_overflow', topic, 1, why)
        else:
            self._store(item)

    def on_transport_loss(self, topic: str, kind: str, count: int) -> None:
        """Count samples the transport lost or rejected before the recorder had them.

        :param topic: relative topic name.
        :param kind: ``sample_lost`` or ``sample_rejected``.
        :param count: samples since the last report.
        """
        if count <= 0:
            return
        where = f'{self.namespace}/{topic.removeprefix(self.namespace + "/").lstrip("/")}'
        with self._lock:
            self._status.losses[(kind, where)] += count
        self._loss_warning(kind, where, count, 'reported by DDS')

    def tick(self) -> None:
        """Without a writer thread: close an idle chunk, write the loss counts when due."""
        if not self._threaded and not self._closing:
            self._flush_if_idle()
            with self._lock:
                self._write_status()

    # -- the writer ---------------------------------------------------------------------------

    def _run(self) -> None:
        period, idle = self.params.status_period_s, self.params.flush_idle_s
        while True:
            with self._lock:
                if not self._queue:
                    self._busy = False
                    self._wake.notify_all()
                    self._wake.wait(min(period, idle) if self._unflushed and idle else period)
                if self._queue and self._queue[0] is _STOP:
                    self._queue.popleft()
                    self._busy = False
                    self._wake.notify_all()
                    return
                item = self._queue.popleft() if self._queue else None
                if item is not None:
                    self._queued_bytes -= len(item.payload)
                    self._busy = True
            if item is not None:
                self._store(item)
            else:
                self._flush_if_idle()
            with self._lock:
                self._write_status()

    def _flush_if_idle(self) -> None:
        """Close the open chunk when it holds messages and none came for ``flush_idle_s``."""
        idle = self.params.flush_idle_s
        if not (idle and self._unflushed) or self.bag.finished:
            return
        if self.ports.monotonic() - self._written_at < idle:
            return
        try:
            self.bag.flush()
        except (BagError, OSError) as exc:
            self.log.error(f'cannot close the open chunk of {self.path}: {exc}')
        self._unflushed = 0

    def _store(self, item: _Item) -> None:
        """Check and write one message (the writer thread, or the receiving one without it)."""
        event = None
        if self.params.check_decoding or item.typename == messages.EPISODE_EVENT:
            try:
                msg = decode(item.payload, item.typename)
            except WireError as exc:
                self._count_loss('undecodable', item, f'it does not decode: {exc}')
                return
            if item.typename == messages.EPISODE_EVENT:
                event = msg
        try:
            if self.bag.finished:
                raise BagError(f'bag {self.path} is finished')
            self.bag.write(item.topic, item.payload, item.log_time, item.typename)
        except (BagError, OSError) as exc:
            self._count_loss('write_failed', item, f'the bag writer refused it: {exc}')
            return
        self._unflushed += 1
        self._written_at = self.ports.monotonic()
        with self._lock:
            self._status.written += 1
        if event is not None:
            self._bookkeep(event)

    def _bookkeep(self, event: Any) -> None:
        kind = int(event.event)
        with self._lock:
            if kind == messages.START:
                self._open.add(event.episode_id)
            elif kind in _TERMINAL:
                self._open.discard(event.episode_id)
                self.episodes_closed += 1
        if kind in _TERMINAL:
            self.bag.flush()
            self._unflushed = 0

    def _count_loss(self, kind: str, item: _Item, why: str) -> None:
        with self._lock:
            self._status.losses[(kind, item.topic)] += 1
        self._loss_warning(kind, item.topic, 1, f'the message at log time {item.log_time}: {why}')

    def _loss_warning(self, kind: str, topic: str, count: int, why: str) -> None:
        self._warn.warning(
            f'{kind} {topic}',
            f'did not record {count} message(s) on {topic} ({kind}: {LOSS_KINDS[kind]}); '
            f'{why}; counted in the bag',
            count=count,
        )

    def _write_status(self, final: bool = False) -> None:
        """Write the counts as a Metadata record when due and changed (caller holds the lock)."""
        now = self.ports.monotonic()
        if self.bag.finished or (not final and now < self._status_due):
            return
        self._status_due = now + self.params.status_period_s
        self._status.final = final
        values = self._status.to_metadata()
        if values == self._status_written:
            return
        try:
            self.bag.add_metadata(STATUS_RECORD, values)
        except (BagError, OSError) as exc:
            self.log.error(f'cannot write the loss counts into {self.path}: {exc}')
            return
        self._status_written = values

    def drain(self) -> None:
        """Block until the writer has written (or refused) everything queued so far."""
        with self._lock:
            while self._threaded and self._thread is not None and (self._queue or self._busy):
                self._wake.wait()

    def close(self) -> None:
        """Write what is queued, finish the bag (summary, statistics, loss counts,
        ``metadata.yaml``). Safe to call twice."""
        with self._lock:
            self._closing = True
            thread, self._thread = self._thread, None
            if thread is not None:
                self._queue.append(_STOP)  # type: ignore[arg-type]
                self._wake.notify_all()
        if thread is not None:
            thread.join()
        if self.bag.finished:
            return
        with self._lock:
            self._write_status(final=True)
            status = self._status
        for key, value in status.to_metadata().items():
            self.bag.set_custom_data(f'{STATUS_RECORD}.{key}', value)
        self.bag.finish()
        left = f'; {len(self._open)} episodes left open' if self._open else ''
        lost = f'; did not record {status.lost} (counted in the bag)' if status.lost else ''
        self.log.info(f'wrote {self.bag.message_count} messages to {self.path}{left}{lost}')
