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

from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
import functools
import logging
import os
import signal
import threading
import time
from typing import Any

from bilinear_aod.graph.dds import Bus, Publisher, Subscription
from bilinear_aod.interfaces import NAMESPACE
from bilinear_aod.interfaces.codec import encode
from bilinear_aod.interfaces.errors import WireError
from bilinear_aod.nodes import NODES, NodeLogic, Ports, Wiring, build_node
from bilinear_aod.nodes.params import build_params, load_params_file, parse_assignments

__all__ = [
    'ComponentContainer',
    'HostedNode',
    'NodeRun',
    'node_class',
    'node_params',
    'run_container',
    'run_node',
    'stop_rank',
]

_FLUSH_S = 3.0
_MATCH_CHECK_S = 0.05
"""Seconds between two checks of the subscriptions' match counts (:meth:`NodeRun.log_matches`)."""
_OUTSIDE_CHECK_S = 0.05
"""Seconds a container trusts a writer's last non-zero count of readers outside the process
(each query is a C call through ctypes, about 9 us; a count of zero is always asked again)."""
_BUSY_POLL_S = 0.001
"""While in-process messages are queued, a container polls DDS at most this often (each poll is
a WaitSet call, about 8 us, and a view takes three rounds)."""
_SEND_WITHIN_S = 0.01
"""While in-process messages are queued, a container of several nodes sends what it writes to
readers outside the process together, at the latest this long after the first of them (see
:meth:`ComponentContainer.send`)."""
_SEND_BYTES = 64 * 1024
"""... or once this many bytes are waiting: a burst stays well inside a socket's default
receive buffer (208 KiB on Linux) and a writer's history (KEEP_LAST 10) for the messages a
loop of 64 px views writes (five of them a view, one of them its 12 KB image)."""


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


_STOP_RANK = {'policy': 0, 'viewpoint_server': 1, 'detector_stub': 1, 'episode_recorder': 2}


def stop_rank(cls: type[NodeLogic]) -> int:
    """Where a node stops in a graph, lowest first: the policy (it closes its episode), then
    the server and the detector, the recorder last (it records that). A container and the
    launcher both stop their nodes in this order.

    :param cls: the node's logic class.
    :return: its rank.
    """
    return _STOP_RANK.get(cls.NAME, 1)


class HostedNode:
    """One node of a :class:`ComponentContainer`: its logic, endpoints and bookkeeping.

    :param container: the container.
    :param cls: the logic class.
    :param params: its parameters.
    :param name: its node name.
    """

    def __init__(
        self, container: ComponentContainer, cls: type[NodeLogic], params: Any, name: str
    ) -> None:
        self.name = name
        """Its node name."""
        self._container = container
        self.log = logging.getLogger(f'bilinear_aod.node.{name}')
        """Its logger."""
        self.publishers: dict[str, Publisher] = {}
        """Relative topic -> its DDS writer."""
        self.subscriptions: dict[str, Subscription] = {}
        """Relative topic -> its DDS reader (for publishers outside the process)."""
        self.handlers: dict[str, Callable[[Any], None]] = {}
        """Relative topic -> its handler (what the container's other nodes deliver to)."""
        self.tick_at = 0.0
        self._losses: dict[tuple[str, str], int] = {}
        self._publishers_seen: dict[str, int] = {}
        ports = Ports(
            publish=functools.partial(container._publish, self),
            log=self.log,
            matched=functools.partial(container._matched, self),
            namespace=container.bus.namespace,
            acked=self._acked,
        )
        self.wiring = build_node(cls, params, ports)
        """What :func:`~bilinear_aod.nodes.base.build_node` made."""
        self.node = self.wiring.node
        """The logic."""

    def _acked(self, topic: str, timeout_s: float) -> bool:
        self._container.send()  # what waits to be sent cannot be acknowledged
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
        """Log each change in the number of remote publishers a subscription is matched with,
        e.g. ``/aod/image: 1 publisher matched``.

        What a publisher sees (its writer matched this reader) can come before this reader
        matches the writer; a sample written in between is not delivered to a volatile reader.
        This line is this side's word that the link is up both ways.
        """
        for topic, sub in self.subscriptions.items():
            count = sub.matched()
            if count != self._publishers_seen.get(topic, 0):
                self._publishers_seen[topic] = count
                plural = '' if count == 1 else 's'
                self.log.info(f'{sub.topic}: {count} publisher{plural} matched')


class ComponentContainer:
    """Several nodes' logic in one process, on one DDS participant, with intra-process
    delivery: the runner's rclcpp component container.

    What a hosted node publishes reaches the container's other nodes subscribed to the topic
    as the message object itself (no serialisation, no DDS, no wake-up of another process),
    in publication order, from the container's one thread; a node that subscribes to raw CDR
    (the recorder) gets the payload, serialised once. It is also written to DDS when a reader
    outside the process is matched (a separate recorder, ``ros2 topic echo``), as rclcpp's
    intra-process manager does. A node never gets its own publications. The participant
    announces every hosted node on ``ros_discovery_info``, so ``ros2 node list`` lists them
    all. Handlers must not change the messages they get: the container's other nodes see the
    same objects.

    A container with one node is the plain runner (:class:`NodeRun`).

    :param bus: an open bus (closed by :meth:`close`); its :attr:`Bus.node_name` is the first
        node's name.
    """

    def __init__(self, bus: Bus) -> None:
        self.bus = bus
        self.log = logging.getLogger(f'bilinear_aod.node.{bus.node_name}')
        self.nodes: list[HostedNode] = []
        """The hosted nodes, in the order they were added."""
        self.intra_process = 0
        """Messages handed from one hosted node to another without DDS."""
        self._stop = threading.Event()
        self._local: deque[tuple[HostedNode, str, Any, bytes | None]] = deque()
        """Queued for hosted subscribers: sender, topic, message, its CDR (where serialised)."""
        self._routes: dict[tuple[str, str], list[HostedNode]] = {}
        """(sender's name, topic) -> the other hosted nodes subscribed to it."""
        self._raw_routes: set[tuple[str, str]] = set()
        """The (sender's name, topic) pairs that a raw subscriber (the recorder) takes."""
        self._exiting: list[HostedNode] = []
        self._match_check_at = 0.0
        self._outside: dict[Publisher, float] = {}
        """A publisher -> until when its readers outside the process are taken as there."""
        self._polled_at = 0.0
        self._outgoing: list[tuple[HostedNode, Publisher, bytes]] = []
        """Written, not yet sent to DDS: the publishing node, its writer, the CDR."""
        self._outgoing_since = 0.0
        self._outgoing_bytes = 0
        self.refused = 0
        """Samples Cyclone refused to send (each one logged by its node)."""

    def add(self, cls: type[NodeLogic], params: Any, name: str | None = None) -> HostedNode:
        """Build one more node's logic and create its endpoints.

        :param cls: the logic class.
        :param params: its parameters.
        :param name: its node name (its class's ``NAME`` by default); the first node's is the
            bus's :attr:`~bilinear_aod.graph.dds.Bus.node_name`.
        :return: the hosted node.
        :raises ValueError: for a name already hosted.
        """
        name = name or cls.NAME
        if not self.nodes:
            name = self.bus.node_name
        elif any(h.name == name for h in self.nodes):
            raise ValueError(f'this container already hosts a node named {name!r}')
        else:
            self.bus.add_node(name)
        hosted = HostedNode(self, cls, params, name)
        self.nodes.append(hosted)
        hosted.wiring.connect(
            functools.partial(self._subscribe, hosted), functools.partial(self._advertise, hosted)
        )
        self._routes = {
            (h.name, topic): [r for r in self.nodes if r is not h and topic in r.handlers]
            for h in self.nodes
            for topic in h.publishers
        }
        self._raw_routes = {
            k for k, hosts in self._routes.items() if any(h.wiring.raw for h in hosts)
        }
        self._exiting = [h for h in self.nodes if h.wiring.exit_when_done]
        return hosted

    def _subscribe(self, hosted: HostedNode, topic: str, handler: Callable[[Any], None]) -> None:
        node = hosted.node
        hosted.handlers[topic] = handler
        hosted.subscriptions[topic] = self.bus.subscribe(
            topic,
            handler,
            raw=hosted.wiring.raw,
            depth=hosted.wiring.subscription_depth,
            screen=lambda nbytes: node.accepts_payload(topic, nbytes),
            on_undecodable=lambda exc: node.undecodable(topic, exc),
            # what rclcpp does with intra-process delivery, and what keeps a node from its
            # own publications (the policy publishes and reads /aod/episode): the readers do
            # not match this participant's writers, so the match counts are of other
            # processes' endpoints
            ignore_local=True,
            node=hosted.name,
        )

    def _advertise(self, hosted: HostedNode, topic: str) -> None:
        hosted.publishers[topic] = self.bus.publisher(topic, node=hosted.name)

    def _local_peers(self, hosted: HostedNode, topic: str, kind: str) -> int:
        if kind == 'pub':
            return len(self._routes.get((hosted.name, topic), ()))
        return sum(topic in h.publishers for h in self.nodes if h is not hosted)

    def _publish(self, hosted: HostedNode, topic: str, msg: Any) -> None:
        pub = hosted.publishers[topic]
        key = (hosted.name, topic)
        local = bool(self._routes[key])
        outside = not local or self._read_outside(pub)
        # serialised once, here, where a message that does not fit its type raises into the
        # publishing handler (as with a node of its own); not at all where nobody needs CDR
        payload = encode(msg, pub.typename) if outside or key in self._raw_routes else None
        if local:
            self._local.append((hosted, topic, msg, payload))
        if outside:
            assert payload is not None
            if len(self.nodes) == 1:  # a node of its own: at once, as rclpy's publish does
                self._write(hosted, pub, payload)
                return
            if not self._outgoing:
                self._outgoing_since = time.monotonic()
            self._outgoing.append((hosted, pub, payload))
            self._outgoing_bytes += len(payload)
            if self._outgoing_bytes >= _SEND_BYTES:
                self.send()

    def send(self) -> None:
        """Send to DDS, in publication order, what the hosted nodes wrote for readers outside
        the process.

        A container of several nodes keeps those samples while it has in-process messages to
        hand over, and sends them together: before it waits for DDS, at the latest
        :data:`_SEND_WITHIN_S` after the first (or once :data:`_SEND_BYTES` wait), before a
        node asks whether its readers acknowledged (:attr:`Ports.acked`) and when it closes.
        Measured in a composed replay on two vCPUs: the first write of a burst costs about
        65 us (most likely the wake-up of the reader's process, asleep since the last burst)
        and each write after it 5-15 us, so a burst every few views instead of several every
        view cut the replay's running time by about a tenth. A node of its own writes at
        once. What waits is lost if the process is killed (SIGKILL), as is what DDS has not
        delivered yet; a stop by signal closes the container, which sends it.
        """
        out, self._outgoing, self._outgoing_bytes = self._outgoing, [], 0
        for hosted, pub, payload in out:
            self._write(hosted, pub, payload)

    def _write(self, hosted: HostedNode, pub: Publisher, payload: bytes) -> None:
        try:
            pub.publish_raw(payload)
        except WireError as exc:  # counted and logged; the samples after it still go out
            self.refused += 1
            hosted.log.error(f'{exc} ({self.refused} refused so far)')

    def _read_outside(self, pub: Publisher) -> bool:
        """Whether a reader outside the process is matched with ``pub``.

        A yes is trusted for :data:`_OUTSIDE_CHECK_S` (a write to a reader that has just left
        is harmless); a no is never trusted, so no sample is kept from a reader that matched.
        """
        now = time.monotonic()
        if self._outside.get(pub, 0.0) > now:
            return True
        if pub.matched() == 0:
            return False
        self._outside[pub] = now + _OUTSIDE_CHECK_S
        return True

    def _matched(self, hosted: HostedNode, kind: str, topic: str) -> int:
        endpoint = (hosted.publishers if kind == 'pub' else hosted.subscriptions).get(topic)
        remote = 0 if endpoint is None else endpoint.matched()
        return remote + self._local_peers(hosted, topic, kind)

    def _deliver(self) -> int:
        """Hand the intra-process messages queued so far to their subscribers (not those their
        handlers publish: the next round takes those); how many were handed."""
        handed = 0
        for _ in range(len(self._local)):
            sender, topic, msg, payload = self._local.popleft()
            for h in self._routes[(sender.name, topic)]:
                handler = h.handlers[topic]
                if h.wiring.raw:
                    assert payload is not None  # serialised at publication for raw routes
                    if not h.node.accepts_payload(topic, len(payload)):
                        continue  # the node's guard counted and logged it
                    handler(payload)
                else:
                    handler(msg)
                handed += 1
        self.intra_process += handed
        return handed

    def _settle(self) -> int:
        """One round: deliver what is queued in process, then flush every node; how many
        messages were handed.

        One round, not until nothing is queued: in a container that holds the whole loop
        (server, detector and policy), each view's messages lead to the next view's, and the
        ticks and DDS must get their turn between views.
        """
        handed = self._deliver()
        for h in self.nodes:
            h.node.flush()
        return handed

    def spin_some(self, timeout: float = 0.0) -> int:
        """One round of the loop, without ticks: wait up to ``timeout`` seconds for DDS samples
        and run their callbacks, then hand the queued in-process messages over and flush every
        node. While in-process messages are queued it does not wait, polls DDS at most every
        :data:`_BUSY_POLL_S` seconds and keeps what the nodes write for readers outside the
        process to send it together (:meth:`send`); before it waits, it sends.

        :param timeout: seconds.
        :return: DDS samples and in-process messages handed to handlers.
        """
        now = time.monotonic()
        got = 0
        self._send_due(now)  # what a tick wrote, before the wait
        if not self._local:
            got = self.bus.spin_once(max(timeout, 0.0))
            self._polled_at = time.monotonic()
        elif now - self._polled_at >= _BUSY_POLL_S:
            got = self.bus.spin_once(0.0)
            self._polled_at = now
        handed = self._settle()
        self._send_due(time.monotonic())
        return got + handed

    def _send_due(self, now: float) -> None:
        """Send what waits when nothing in-process is queued (the next round waits for DDS) or
        when the first waited :data:`_SEND_WITHIN_S`."""
        if self._outgoing and (not self._local or now - self._outgoing_since >= _SEND_WITHIN_S):
            self.send()

    @property
    def done(self) -> bool:
        """Whether the container should stop: every node that exits when done is done (and
        there is one)."""
        exiting = self._exiting
        return bool(exiting) and all(h.node.finished for h in exiting)

    def report_losses(self) -> None:
        """Hand the DDS loss counts that grew to every hosted node."""
        for h in self.nodes:
            h.report_losses()

    def log_matches(self) -> None:
        """Log changes in the subscriptions' match counts (at most every :data:`_MATCH_CHECK_S`;
        see :meth:`HostedNode.log_matches`)."""
        now = time.monotonic()
        if now < self._match_check_at:
            return
        self._match_check_at = now + _MATCH_CHECK_S
        for h in self.nodes:
            h.log_matches()

    def stop(self) -> None:
        """Make :meth:`spin` return (thread- and signal-safe)."""
        self._stop.set()
        self.bus.interrupt()

    def spin(self) -> None:
        """Run callbacks and ticks until :meth:`stop`, or the schedule is done."""
        now = time.monotonic()
        for h in self.nodes:  # the first tick at once, then one every period
            h.tick_at = now
        while not self._stop.is_set():
            now = time.monotonic()
            for h in self.nodes:
                if now >= h.tick_at:
                    # ticks and the middleware's loss counts on the node's period, as rclpy's
                    # timer calls them, not after every wake-up: each status query is a C
                    # call through ctypes, and a busy node wakes thousands of times a second
                    h.tick_at = now + float(h.node.tick_period_s)
                    h.node.tick()
                    h.report_losses()
            if self.done:
                break
            self.spin_some(min(h.tick_at for h in self.nodes) - time.monotonic())
            if self._stop.is_set():
                break
            self.log_matches()
            if self.done:
                break

    def close(self) -> None:
        """Take what is still queued, close the nodes (the policy first, the recorder last),
        send and flush the publishers, close the bus. A second call does nothing."""
        if self.bus.closed:
            return
        try:
            # The recorder must not lose what already arrived. The first call may only take
            # the interrupt's guard condition, hence "i > 0".
            for i in range(100):
                if not self.spin_some() and not self._local and i > 0:
                    break
            self.report_losses()
            for h in sorted(self.nodes, key=lambda h: stop_rank(type(h.node))):
                h.node.close()
                for _ in range(100):  # what closing published (an ABORTED event) reaches the
                    if not self._local:  # others, and what they publish in turn
                        break
                    self._settle()
            self.send()
            deadline = time.monotonic() + _FLUSH_S
            for h in self.nodes:
                for pub in h.publishers.values():
                    try:
                        acked = pub.flush(max(deadline - time.monotonic(), 0.01))
                    except AttributeError:  # cyclonedds-python 11 raises this on a timeout
                        acked = False
                    if not acked:  # e.g. a reader of a killed process that has not expired
                        self.log.warning(f'not every reader acknowledged {pub.topic} in time')
        finally:
            if self._outgoing:  # closing failed part way: what the nodes wrote still goes
                try:
                    self.send()
                except Exception:  # the bus must close whatever happens
                    self.log.exception('sending what waited at close failed')
            self.bus.close()


class NodeRun(ComponentContainer):
    """One node's logic wired to a bus (a container of one); :meth:`spin` runs it. Made by
    :func:`run_node`.

    :param cls: the logic class.
    :param params: its parameters.
    :param bus: an open bus (closed by :meth:`close`), named like the node.
    """

    def __init__(self, cls: type[NodeLogic], params: Any, bus: Bus) -> None:
        super().__init__(bus)
        self.hosted = self.add(cls, params)
        """The node."""

    @property
    def node(self) -> NodeLogic:
        """The node's logic."""
        return self.hosted.node

    @property
    def wiring(self) -> Wiring:
        """The node's wiring."""
        return self.hosted.wiring

    @property
    def publishers(self) -> dict[str, Publisher]:
        """Relative topic -> the node's DDS writer."""
        return self.hosted.publishers

    @property
    def subscriptions(self) -> dict[str, Subscription]:
        """Relative topic -> the node's DDS reader."""
        return self.hosted.subscriptions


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
    return run_container(
        [(kind, params, node_name)],
        namespace=namespace,
        domain_id=domain_id,
        handle_signals=handle_signals,
    )


def run_container(
    nodes: Sequence[tuple[str, Any, str | None]],
    *,
    namespace: str = NAMESPACE,
    domain_id: int | None = None,
    handle_signals: bool = True,
) -> int:
    """Run nodes in one process (a :class:`ComponentContainer`) until SIGINT / SIGTERM, or
    until every node with ``exit_when_done`` is done.

    :param nodes: ``(kind, parameters, name)`` of each node; ``None`` names it by its class.
    :param namespace: the namespace of their topics.
    :param domain_id: the DDS domain; ``ROS_DOMAIN_ID`` by default.
    :param handle_signals: install SIGINT / SIGTERM handlers (main thread only).
    :return: the exit status (0).
    :raises ValueError: for no node, or two of one name.
    """
    if not nodes:
        raise ValueError('a container needs at least one node')
    classes = [node_class(kind) for kind, _params, _name in nodes]
    names = [name or cls.NAME for cls, (_k, _p, name) in zip(classes, nodes)]
    if len(set(names)) < len(names):
        raise ValueError(f'two nodes of one name in {names}: give them --name')
    if domain_id is not None:
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)  # what the policy's journal is keyed by
    bus = Bus(names[0], namespace=namespace, domain_id=domain_id)
    run = ComponentContainer(bus)
    try:
        for cls, (_kind, params, _name), name in zip(classes, nodes, names):
            run.add(cls, params, name)
    except BaseException:
        bus.close()
        raise
    previous: dict[int, Any] = {}
    if handle_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, lambda *_: run.stop())
    for name in names:
        logging.getLogger(f'bilinear_aod.node.{name}').info(
            f'{name} up on domain {bus.domain_id}, namespace {bus.namespace}'
            + (
                f' (in one process with {", ".join(n for n in names if n != name)})'
                if len(names) > 1
                else ''
            )
        )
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
    intra = f', {run.intra_process} messages handed over in process' if len(names) > 1 else ''
    run.log.info(
        f'{", ".join(names)} stopped after {time.monotonic() - started:.1f} s and '
        f'{bus.wakeups} wakeups{intra}; {time.process_time():.2f} s of CPU in all'
    )
    return 0
