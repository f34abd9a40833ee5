"""What every node's logic has, and the one contract between it and a transport.

A node's logic is a :class:`NodeLogic` subclass made from a parameter dataclass and a
:class:`Ports` (publishing, clocks, logging, match counts, the namespace). Every transport (the
Cyclone DDS runner in :mod:`bilinear_aod.graph.runner`, the rclpy nodes in
``ros2_ws/src/bilinear_aod_ros``, the in-process :mod:`bilinear_aod.graph.local`) gets what it
needs from :func:`build_node` (or :func:`wire` for a logic object it was handed), a
:class:`Wiring`, and does only this:

- :meth:`Wiring.connect`: subscribe each topic to its handler (which takes a typestore object,
  or the CDR bytes where :attr:`Wiring.raw`; a handler that raises is logged and the node goes
  on), then create the publishers, last, so that a peer that sees them (the policy waits for
  them) sees a ready node;
- route :attr:`Ports.publish` to those publishers, and :attr:`Ports.matched` to their match
  counts;
- ask :meth:`NodeLogic.accepts_payload` before decoding a sample (the node's size bounds)
  and hand a sample that does not decode to :meth:`NodeLogic.undecodable`;
- call :meth:`NodeLogic.flush` once it has handed over the messages that were waiting (after
  each wake-up; after each message where the transport has no batches);
- call :meth:`NodeLogic.tick` about every :attr:`NodeLogic.tick_period_s` seconds (timeouts,
  start-up), stop when :attr:`Wiring.done`, and call :meth:`NodeLogic.close` on shutdown;
- report the samples its middleware says were lost on a subscription to
  :meth:`NodeLogic.on_transport_loss`.

A node whose parameters are :class:`~bilinear_aod.nodes.guard.InputLimits` gets an
:class:`~bilinear_aod.nodes.guard.InputGuard` (:attr:`NodeLogic.guard`): its handlers see only
messages within those bounds, and what is dropped is counted and logged, rate-limited.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
import logging
import time
import traceback
from typing import Any, ClassVar, Protocol

from bilinear_aod.interfaces import NAMESPACE, QOS_DEPTH
from bilinear_aod.nodes.guard import InputGuard, InputLimits

__all__ = ['Logger', 'NodeLogic', 'Ports', 'RecordingPorts', 'Wiring', 'build_node', 'wire']


class Logger(Protocol):
    """The logging calls a node makes: those of :class:`logging.Logger` and rclpy's logger."""

    def debug(self, msg: str) -> Any:
        """Log a debug message."""

    def info(self, msg: str) -> Any:
        """Log an informational message."""

    def warning(self, msg: str) -> Any:
        """Log a warning."""

    def error(self, msg: str) -> Any:
        """Log an error."""


def _always_matched(kind: str, topic: str) -> int:
    del kind, topic
    return 1


def _always_acked(topic: str, timeout_s: float) -> bool:
    del topic, timeout_s
    return True


@dataclass
class Ports:
    """A node's connections to the outside: publishing, clocks, logging, match counts."""

    publish: Callable[[str, Any], None]
    """``publish(topic, msg)``: publish a typestore message on a relative topic name."""
    log: Logger = field(default_factory=lambda: logging.getLogger('bilinear_aod.nodes'))
    """Where the node logs (one preformatted string per call)."""
    now_ns: Callable[[], int] = time.time_ns
    """Wall clock for header stamps, nanoseconds since the epoch."""
    monotonic: Callable[[], float] = time.monotonic
    """Clock for timeouts, seconds."""
    matched: Callable[[str, str], int] = _always_matched
    """``matched('pub' | 'sub', topic)``: how many remote endpoints match the node's
    publisher (subscribers) or subscription (publishers) on ``topic``."""
    namespace: str = NAMESPACE
    """The namespace the node's relative topic names resolve in (the recorder names its bag
    topics with it)."""
    acked: Callable[[str, float], bool] = _always_acked
    """``acked(topic, timeout_s)``: whether every reader matched with the node's publisher on
    ``topic`` has acknowledged what it published, waiting up to ``timeout_s`` (reliable
    QoS; the policy asks it of the recorder)."""


class RecordingPorts(Ports):
    """Ports that keep what was published, with a settable clock: for tests and tools.

    :param start_ns: the wall clock's first value.
    :param namespace: the node's namespace.
    """

    def __init__(
        self, start_ns: int = 1_700_000_000_000_000_000, namespace: str = NAMESPACE
    ) -> None:
        self.sent: list[tuple[str, Any]] = []
        """``(topic, msg)`` in publication order."""
        self.clock_ns = start_ns
        """The wall clock; it advances by 1 us on every read, so stamps are unique."""
        self.time_s = 0.0
        """The monotonic clock; advance it by hand."""
        self.matches: dict[tuple[str, str], int] = {}
        """``(kind, topic)`` -> match count; 1 where absent."""
        self.records: list[tuple[str, str]] = []
        """``(level, text)`` of every log call."""
        super().__init__(
            publish=lambda topic, msg: self.sent.append((topic, msg)),
            log=_ListLogger(self.records),
            now_ns=self._now_ns,
            monotonic=lambda: self.time_s,
            matched=lambda kind, topic: self.matches.get((kind, topic), 1),
            namespace=namespace,
        )

    def _now_ns(self) -> int:
        self.clock_ns += 1_000
        return self.clock_ns

    def take(self, topic: str | None = None) -> list[Any]:
        """Remove and return what was published (on one topic, or all ``(topic, msg)``).

        :param topic: a relative topic name, or ``None`` for everything.
        :return: the messages (or pairs), oldest first.
        """
        if topic is None:
            out: list[Any] = list(self.sent)
            self.sent.clear()
            return out
        out = [m for t, m in self.sent if t == topic]
        self.sent = [(t, m) for t, m in self.sent if t != topic]
        return out

    def logged(self, level: str) -> list[str]:
        """The texts logged at a level (``info``, ``warning``, ``error``, ``debug``)."""
        return [text for lvl, text in self.records if lvl == level]


class _ListLogger:
    def __init__(self, records: list[tuple[str, str]]) -> None:
        self._records = records

    def debug(self, msg: str) -> None:
        self._records.append(('debug', msg))

    def info(self, msg: str) -> None:
        self._records.append(('info', msg))

    def warning(self, msg: str) -> None:
        self._records.append(('warning', msg))

    def error(self, msg: str) -> None:
        self._records.append(('error', msg))


class NodeLogic:
    """Base class of a node's logic (no middleware in it).

    :param params: the node's parameter dataclass (an instance of :attr:`PARAMS`).
    :param ports: its ports.
    """

    NAME: ClassVar[str] = ''
    """Default node name (as ``ros2 node list`` shows it)."""
    PARAMS: ClassVar[type] = object
    """The parameter dataclass."""
    PUBLISHES: ClassVar[tuple[str, ...]] = ()
    """Relative names of the topics it publishes."""
    RAW: ClassVar[bool] = False
    """Whether its handlers take the CDR bytes instead of decoded messages."""
    SUBSCRIPTION_DEPTH: ClassVar[int] = QOS_DEPTH
    """History depth of its readers (the graph's default, 10, unless a node needs more: a
    reliable reader's history is where samples wait for the node to take them, and the
    oldest is overwritten when it is full)."""
    tick_period_s: float = 0.5
    """How often the shell should call :meth:`tick`, seconds."""

    def __init__(self, params: Any, ports: Ports) -> None:
        self.params = params
        self.ports = ports
        self.log = ports.log
        self.guard: InputGuard | None = (
            InputGuard(self.NAME, params, ports.log, ports.monotonic)
            if isinstance(params, InputLimits)
            else None
        )
        """The checks of incoming messages (for parameters that are :class:`InputLimits`)."""

    def subscriptions(self) -> dict[str, Callable[[Any], None]]:
        """Relative topic name -> handler, for every topic it subscribes to."""
        return {}

    def tick(self) -> None:
        """Periodic work (timeouts, start-up); the default does nothing."""

    def flush(self) -> None:
        """Work on what the handlers queued (the transport calls it after handing over what
        was waiting); the default does nothing."""

    def accepts_payload(self, topic: str, nbytes: int) -> bool:
        """Whether a sample of ``nbytes`` CDR bytes on ``topic`` may be decoded at all.

        :param topic: relative topic name.
        :param nbytes: the payload's length.
        :return: ``False`` drops it (counted and logged by the guard).
        """
        return self.guard is None or self.guard.payload_ok(topic, nbytes)

    def undecodable(self, topic: str, error: object) -> None:
        """A sample on ``topic`` did not decode as its type: count and log it.

        :param topic: relative topic name.
        :param error: the decoder's error.
        """
        if self.guard is not None:
            self.guard.undecodable(topic, error)
        else:
            self.log.warning(f'dropped a sample on {topic} that does not decode: {error}')

    def on_transport_loss(self, topic: str, kind: str, count: int) -> None:
        """The transport says samples on a topic were lost before the node could take them.

        Transports report what their middleware counts (DDS SAMPLE_LOST and SAMPLE_REJECTED
        statuses, rclpy's ``message_lost`` event), at most once per tick per topic and kind.
        The default logs a warning; the recorder counts them into its bag.

        :param topic: relative topic name.
        :param kind: ``sample_lost`` or ``sample_rejected``.
        :param count: samples since the last report.
        """
        self.log.warning(f'the transport lost {count} sample(s) on {topic} ({kind})')

    @property
    def finished(self) -> bool:
        """Whether the node has nothing more to do (the policy after its schedule)."""
        return False

    def close(self) -> None:
        """Shut down: finish files, close open episodes. Safe to call twice."""

    def publish(self, topic: str, msg: Any) -> None:
        """Publish through the ports.

        :param topic: relative topic name; must be in :attr:`PUBLISHES`.
        :param msg: a typestore message.
        """
        assert topic in self.PUBLISHES, f'{self.NAME} does not publish {topic}'
        self.ports.publish(topic, msg)


Handler = Callable[[Any], None]


@dataclass(frozen=True)
class Wiring:
    """What a transport needs to run one node's logic (see :func:`build_node`, :func:`wire`)."""

    node: NodeLogic
    """The logic."""
    handlers: dict[str, Handler]
    """Relative topic name -> handler, for every topic it subscribes to."""
    publishes: tuple[str, ...]
    """Relative names of the topics it publishes."""
    raw: bool
    """Whether the handlers take the CDR bytes instead of decoded messages."""
    subscription_depth: int
    """History depth of the node's readers (:attr:`NodeLogic.SUBSCRIPTION_DEPTH`)."""
    exit_when_done: bool
    """Whether the transport stops once :attr:`NodeLogic.finished` (the parameter of the same
    name; ``False`` for a node that has none)."""

    def connect(
        self, subscribe: Callable[[str, Handler], object], advertise: Callable[[str], object]
    ) -> None:
        """Create the node's endpoints on a transport: readers first, writers last.

        :param subscribe: ``subscribe(topic, handler)`` creates one reader.
        :param advertise: ``advertise(topic)`` creates one writer.
        """
        for topic, handler in self.handlers.items():
            subscribe(topic, handler)
        for topic in self.publishes:
            advertise(topic)

    @property
    def done(self) -> bool:
        """Whether the transport should stop: the node is finished and exits when done."""
        return self.exit_when_done and self.node.finished


def _guarded(node: NodeLogic, topic: str, handler: Handler) -> Handler:
    def call(msg: Any) -> None:
        try:
            handler(msg)
        except Exception:  # a bad message or a bug must not take the node down
            where = f'{node.ports.namespace.rstrip("/")}/{topic}'
            node.log.error(f'handling a message on {where} failed:\n{traceback.format_exc()}')

    return call


def _checked(checks: InputGuard, topic: str, handler: Handler) -> Handler:
    def call(msg: Any) -> None:
        if checks.check(topic, msg):
            handler(msg)

    return call


def wire(node: NodeLogic, *, guard: bool = True) -> Wiring:
    """The wiring of a logic object.

    :param node: the logic, made with the transport's ports.
    :param guard: log a handler's exception and go on (the policy of every node); ``False``
        lets it through (the in-process graph of the tests, so that they see it).
    :return: its wiring.
    """
    handlers = node.subscriptions()
    if node.guard is not None:
        handlers = {t: _checked(node.guard, t, h) for t, h in handlers.items()}
    if guard:
        handlers = {t: _guarded(node, t, h) for t, h in handlers.items()}
    return Wiring(
        node=node,
        handlers=handlers,
        publishes=tuple(node.PUBLISHES),
        raw=node.RAW,
        subscription_depth=int(node.SUBSCRIPTION_DEPTH),
        exit_when_done=bool(getattr(node.params, 'exit_when_done', False)),
    )


def build_node(cls: type[NodeLogic], params: Any, ports: Ports) -> Wiring:
    """Build a node's logic from its parameters and the transport's ports, and wire it.

    Heavy loading (scenes, checkpoint) happens here, before the transport creates any endpoint.

    :param cls: the logic class.
    :param params: an instance of its :attr:`NodeLogic.PARAMS`.
    :param ports: the transport's ports (with the node's namespace).
    :return: the wiring.
    """
    return wire(cls(params, ports))
