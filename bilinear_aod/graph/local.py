"""The node graph in one process, without DDS: node logic wired by a FIFO of messages.

:class:`LocalGraph` delivers what each node publishes to every node subscribed to the topic,
in publication order, optionally through the CDR codec (``wire=True``), so that messages look
exactly as they would after DDS. It is what the node tests drive, and a reference for what the
multi-process graph must reproduce.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
import logging
import time
from typing import Any

from bilinear_aod.interfaces import topic as topic_spec
from bilinear_aod.interfaces.codec import decode, encode
from bilinear_aod.nodes.base import NodeLogic, Ports, wire

__all__ = ['LocalGraph']


class LocalGraph:
    """Node logic objects exchanging messages through an in-process queue.

    Make it, then add nodes with :meth:`add` (a factory that takes the graph's ports), then
    call :meth:`run`.

    :param wire: pass every message through CDR (as DDS would).
    :param now_ns: the wall clock of every node.
    :param monotonic: the timeout clock of every node.
    """

    def __init__(
        self,
        *,
        wire: bool = True,
        now_ns: Callable[[], int] = time.time_ns,
        monotonic: Callable[[], float] = time.monotonic,
    ) -> None:
        self.wire = wire
        self.nodes: list[NodeLogic] = []
        self._handlers: dict[str, list[tuple[NodeLogic, Callable[[Any], None]]]] = {}
        self._queue: deque[tuple[str, Any]] = deque()
        self._now_ns = now_ns
        self._monotonic = monotonic
        self.delivered = 0
        """Messages handed to handlers so far."""
        self.taps: list[Callable[[str, Any], None]] = []
        """Called with every published ``(topic, msg)``, e.g. to record them."""

    def ports(self, name: str) -> Ports:
        """Ports for a node that publishes into this graph.

        :param name: the node's name (its logger's).
        :return: the ports.
        """
        return Ports(
            publish=lambda topic, msg: self._queue.append((topic, msg)),
            log=logging.getLogger(f'bilinear_aod.graph.local.{name}'),
            now_ns=self._now_ns,
            monotonic=self._monotonic,
            matched=self._matched,
        )

    def _matched(self, kind: str, topic: str) -> int:
        if kind == 'sub':
            return sum(topic in n.PUBLISHES for n in self.nodes)
        return len(self._handlers.get(topic, []))

    def add(self, factory: Callable[[Ports], NodeLogic]) -> NodeLogic:
        """Make a node with this graph's ports and subscribe its handlers.

        :param factory: ``factory(ports) -> node``.
        :return: the node.
        """
        node = factory(self.ports(getattr(factory, 'NAME', 'node')))
        self.nodes.append(node)
        # unguarded: a handler's exception reaches the test that drives the graph
        wire(node, guard=False).connect(
            lambda topic, handler: self._handlers.setdefault(topic, []).append((node, handler)),
            lambda topic: None,
        )
        return node

    def step(self) -> bool:
        """Deliver one queued message.

        :return: whether there was one.
        """
        if not self._queue:
            return False
        topic, msg = self._queue.popleft()
        for tap in self.taps:
            tap(topic, msg)
        typename = topic_spec(topic).typename
        payload = encode(msg, typename) if self.wire else None
        for node, handler in self._handlers.get(topic, []):
            if payload is not None and not node.accepts_payload(topic, len(payload)):
                continue
            if node.RAW:
                handler(payload if payload is not None else encode(msg, typename))
            else:
                handler(decode(payload, typename) if payload is not None else msg)
            self.delivered += 1
        return True

    def run(
        self,
        until: Callable[[], bool] | None = None,
        *,
        max_messages: int = 10_000_000,
        nodes: Iterable[NodeLogic] | None = None,
    ) -> int:
        """Tick the nodes and deliver messages until ``until()`` or nothing is left to do.

        :param until: stop condition, checked whenever the queue is empty (default: stop as
            soon as a tick publishes nothing).
        :param max_messages: safety bound.
        :param nodes: the nodes to tick (all by default).
        :return: messages delivered.
        """
        ticking = list(nodes) if nodes is not None else self.nodes
        start = self.delivered
        while self.delivered - start < max_messages:
            for node in ticking:
                node.tick()
            idle = not self._queue
            while self._queue and self.delivered - start < max_messages:
                while self.step() and self.delivered - start < max_messages:
                    pass
                for node in self.nodes:
                    node.flush()
            if until() if until is not None else idle:
                break
        return self.delivered - start
