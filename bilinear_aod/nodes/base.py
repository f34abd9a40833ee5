"""What every node's logic has: its ports to the middleware, and the shape shells rely on.

A node's logic is a :class:`NodeLogic` subclass made from a parameter dataclass and a
:class:`Ports`. The shells (the Cyclone DDS runner in :mod:`bilinear_aod.graph.runner`, the
rclpy nodes in ``ros2_ws/src/bilinear_aod_ros``) do only this:

- subscribe each topic of :meth:`NodeLogic.subscriptions` and hand every message (a typestore
  object, or the CDR bytes where :attr:`NodeLogic.RAW`) to its handler;
- give :attr:`Ports.publish` a way to publish typestore objects on the topics of
  :attr:`NodeLogic.PUBLISHES`, and :attr:`Ports.matched` the match counts of its endpoints;
- call :meth:`NodeLogic.tick` about every :attr:`NodeLogic.tick_period_s` seconds (timeouts,
  start-up), stop when :attr:`NodeLogic.finished` and ``exit_when_done``, and call
  :meth:`NodeLogic.close` on shutdown.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
import logging
import time
from typing import Any, ClassVar, Protocol

__all__ = ['Logger', 'NodeLogic', 'Ports', 'RecordingPorts']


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


class RecordingPorts(Ports):
    """Ports that keep what was published, with a settable clock: for tests and tools.

    :param start_ns: the wall clock's first value.
    """

    def __init__(self, start_ns: int = 1_700_000_000_000_000_000) -> None:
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
    tick_period_s: float = 0.5
    """How often the shell should call :meth:`tick`, seconds."""

    def __init__(self, params: Any, ports: Ports) -> None:
        self.params = params
        self.ports = ports
        self.log = ports.log

    def subscriptions(self) -> dict[str, Callable[[Any], None]]:
        """Relative topic name -> handler, for every topic it subscribes to."""
        return {}

    def tick(self) -> None:
        """Periodic work (timeouts, start-up); the default does nothing."""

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
