"""The ROS-free runner: one node's logic on a Cyclone DDS :class:`~bilinear_aod.graph.dds.Bus`.

:func:`run_node` is the whole shell: it builds the node's parameter dataclass (from a ROS 2
parameter file and ``key=value`` overrides), opens a :class:`Bus` named like the ROS node,
creates a publisher per topic of :attr:`NodeLogic.PUBLISHES` and a subscription per handler,
and spins the bus on its WaitSet (no polling: an idle node wakes only for data, its tick, and
the bus's Ctrl-C latency bound) until SIGINT / SIGTERM, or until the policy's schedule is done
with ``exit_when_done``. On the way out it closes the node (the policy marks an open episode
ABORTED, the recorder finishes its bag), lets the last samples be acknowledged, and closes the
bus. ``bilinear-aod node <kind>`` calls it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
import logging
import os
import signal
import threading
import time
from typing import Any

from bilinear_aod.graph.dds import Bus, Publisher, Subscription
from bilinear_aod.interfaces import NAMESPACE
from bilinear_aod.nodes import NODES, NodeLogic, Ports, build_node
from bilinear_aod.nodes.params import build_params, load_params_file, parse_assignments

__all__ = ['NodeRun', 'node_class', 'node_params', 'run_node']

_FLUSH_S = 3.0
_MATCH_CHECK_S = 0.05
"""Seconds between two checks of the subscriptions' match counts (:meth:`NodeRun.log_matches`)."""


def node_class(kind: str) -> type[NodeLogic]:
    """The logic class of a node kind.

    :param kind: ``viewpoint-server``, ``policy``, ``detector`` or ``recorder`` (the ROS node
        names ``viewpoint_server``, ``detector_stub``, ``episode_recorder`` work too).
    :return: the class.
    :raises KeyError: for another name.
    """
    if kind in NODES:
        return NODES[kind]
    for cls in NODES.values():
        if kind == cls.NAME:
            return cls
    raise KeyError(f'unknown node {kind!r}; expected one of {", ".join(NODES)}')


def node_params(
    cls: type[NodeLogic],
    *,
    params_file: str | os.PathLike[str] | None = None,
    assignments: Iterable[str] = (),
    values: Mapping[str, Any] | None = None,
    node_name: str | None = None,
    namespace: str = NAMESPACE,
) -> Any:
    """A node's parameter dataclass from a parameter file, ``key=value`` items and values.

    Later sources win: the file, then ``values``, then ``assignments``.

    :param cls: the node's logic class.
    :param params_file: a ROS 2 parameter file (``/**/<node>: ros__parameters: ...``; keys matched
        as rclcpp matches them, see :func:`~bilinear_aod.nodes.params.node_key_regex`).
    :param assignments: ``key=value`` strings.
    :param values: typed values.
    :param node_name: the node's name (the file's section); its class's ``NAME`` by default.
    :param namespace: its namespace (for ``/aod/policy`` sections).
    :return: the parameters.
    :raises ParamError: for unknown keys, wrong types and impossible values.
    """
    name = node_name or cls.NAME
    merged: dict[str, Any] = {}
    if params_file is not None:
        merged.update(load_params_file(params_file, name, namespace))
    merged.update(values or {})
    merged.update(parse_assignments(cls.PARAMS, assignments, name))
    return build_params(cls.PARAMS, merged, name)


class NodeRun:
    """A node's logic wired to a bus; :meth:`spin` runs it. Made by :func:`run_node`.

    :param cls: the logic class.
    :param params: its parameters.
    :param bus: an open bus (closed by :meth:`close`).
    """

    def __init__(self, cls: type[NodeLogic], params: Any, bus: Bus) -> None:
        self.bus = bus
        self.log = logging.getLogger(f'bilinear_aod.node.{bus.node_name}')
        self._stop = threading.Event()
        self.publishers: dict[str, Publisher] = {}
        self.subscriptions: dict[str, Subscription] = {}
        self._losses: dict[tuple[str, str], int] = {}
        self._publishers_seen: dict[str, int] = {}
        self._match_check_at = 0.0
        ports = Ports(
            publish=self._publish,
            log=self.log,
            matched=self._matched,
            namespace=bus.namespace,
            acked=self._acked,
        )
        self.wiring = build_node(cls, params, ports)
        self.node = self.wiring.node
        self.wiring.connect(self._subscribe, self._advertise)

    def _subscribe(self, topic: str, handler: Callable[[Any], None]) -> None:
        node = self.node
        self.subscriptions[topic] = self.bus.subscribe(
            topic,
            handler,
            raw=self.wiring.raw,
            depth=self.wiring.subscription_depth,
            screen=lambda nbytes: node.accepts_payload(topic, nbytes),
            on_undecodable=lambda exc: node.undecodable(topic, exc),
            # a node never takes its own publications (the policy publishes and reads
            # /aod/episode): not matched, so neither sent to it nor decoded, nor counted below
            ignore_local=True,
        )

    def _advertise(self, topic: str) -> None:
        self.publishers[topic] = self.bus.publisher(topic)

    def _publish(self, topic: str, msg: Any) -> None:
        self.publishers[topic].publish(msg)

    def _matched(self, kind: str, topic: str) -> int:
        if kind == 'pub':
            pub = self.publishers.get(topic)
            return 0 if pub is None else pub.matched()
        sub = self.subscriptions.get(topic)
        return 0 if sub is None else sub.matched()

    def _acked(self, topic: str, timeout_s: float) -> bool:
        pub = self.publishers.get(topic)
        return pub is not None and pub.flush(timeout_s)

    def report_losses(self) -> None:
        """Hand the DDS sample-lost / sample-rejected counts that grew to the node."""
        for topic, sub in self.subscriptions.items():
            for kind, total in sub.loss_counts().items():
                new = total - self._losses.get((topic, kind), 0)
                if new > 0:
                    self._losses[(topic, kind)] = total
                    self.node.on_transport_loss(topic, kind, new)

    def log_matches(self) -> None:
        """Log each change in the number of remote publishers a subscription is matched with
        (at most every :data:`_MATCH_CHECK_S`), e.g. ``/aod/image: 1 publisher matched``.

        What a publisher sees (its writer matched this reader) can come before this reader
        matches the writer; a sample written in between is not delivered to a volatile reader.
        This line is this side's word that the link is up both ways.
        """
        now = time.monotonic()
        if now < self._match_check_at:
            return
        self._match_check_at = now + _MATCH_CHECK_S
        for topic, sub in self.subscriptions.items():
            count = sub.matched()
            if count != self._publishers_seen.get(topic, 0):
                self._publishers_seen[topic] = count
                plural = '' if count == 1 else 's'
                self.log.info(f'{sub.topic}: {count} publisher{plural} matched')

    def stop(self) -> None:
        """Make :meth:`spin` return (thread- and signal-safe)."""
        self._stop.set()
        self.bus.interrupt()

    def spin(self) -> None:
        """Run callbacks and ticks until :meth:`stop`, or the schedule is done."""
        node = self.node
        period = float(node.tick_period_s)
        tick_at = time.monotonic()  # the first tick at once, then one every period
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= tick_at:
                # ticks and the middleware's loss counts on the node's period, as rclpy's
                # timer calls them, not after every wake-up: each status query is a C call
                # through ctypes, and a busy node wakes thousands of times a second
                tick_at = now + period
                node.tick()
                self.report_losses()
                if self.wiring.done:
                    break
            self.bus.spin_once(max(tick_at - time.monotonic(), 0.0))
            if self._stop.is_set():
                break
            node.flush()
            self.log_matches()
            if self.wiring.done:
                break

    def close(self) -> None:
        """Take what is still queued, close the node, flush the publishers, close the bus."""
        try:
            # The recorder must not lose what already arrived. The first call may only take
            # the interrupt's guard condition, hence "i > 0".
            for i in range(100):
                if not self.bus.spin_once(0.0) and i > 0:
                    break
            self.report_losses()
            self.node.close()
            deadline = time.monotonic() + _FLUSH_S
            for pub in self.publishers.values():
                try:
                    acked = pub.flush(max(deadline - time.monotonic(), 0.01))
                except AttributeError:  # cyclonedds-python 11 raises this on a timeout
                    acked = False
                if not acked:  # e.g. a reader of a killed process that has not expired yet
                    self.log.warning(f'not every reader acknowledged {pub.topic} in time')
        finally:
            self.bus.close()


def run_node(
    kind: str,
    params: Any,
    *,
    node_name: str | None = None,
    namespace: str = NAMESPACE,
    domain_id: int | None = None,
    handle_signals: bool = True,
) -> int:
    """Run one node until SIGINT / SIGTERM (or the end of its schedule with exit_when_done).

    :param kind: the node kind (see :func:`node_class`).
    :param params: its parameter dataclass (see :func:`node_params`).
    :param node_name: the node's name on the graph; its class's ``NAME`` by default.
    :param namespace: the namespace of its topics.
    :param domain_id: the DDS domain; ``ROS_DOMAIN_ID`` by default.
    :param handle_signals: install SIGINT / SIGTERM handlers (main thread only).
    :return: the exit status (0).
    """
    cls = node_class(kind)
    name = node_name or cls.NAME
    if domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)  # what the policy's journal is keyed by
    bus = Bus(name, namespace=namespace, domain_id=domain_id)
    try:
        run = NodeRun(cls, params, bus)
    except BaseException:
        bus.close()
        raise
    previous: dict[int, Any] = {}
    if handle_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: run.stop())
    run.log.info(f'{name} up on domain {bus.domain_id}, namespace {bus.namespace}')
    started = time.monotonic()
    try:
        run.spin()
    finally:
        try:
            run.close()
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    # The wake-up count is the logical idle check: data, ticks and the Ctrl-C bound only; the
    # process's CPU time (start-up included) says where a busy graph's time goes.
    run.log.info(
        f'{name} stopped after {time.monotonic() - started:.1f} s and {bus.wakeups} wakeups; '
        f'{time.process_time():.2f} s of CPU in all'
    )
    return 0
