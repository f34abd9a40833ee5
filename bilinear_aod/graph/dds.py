"""The DDS plumbing of the ROS-free runner: a participant, its topics, and a blocking spin.

A :class:`Bus` is one DDS participant, one ROS node as the graph sees it. It speaks ROS 2
Jazzy on the wire, as rmw_cyclonedds_cpp does:

- domain ``ROS_DOMAIN_ID`` (0 when unset) unless given; topic ``/aod/image`` is DDS topic
  ``rt/aod/image`` of type ``sensor_msgs::msg::dds_::Image_`` (XCDR1, final);
- QoS RELIABLE, VOLATILE, KEEP_LAST 10 unless a topic is given another
  :class:`~bilinear_aod.interfaces.QosProfile` (:func:`dds_qos`); every reader and writer
  carries USER_DATA ``typehash=RIHS01_<hex>;``;
- ``ROS_AUTOMATIC_DISCOVERY_RANGE`` (``SUBNET``, ``LOCALHOST``, ``OFF``, ``SYSTEM_DEFAULT``)
  and ``ROS_STATIC_PEERS`` shape discovery as in Jazzy; ``CYCLONEDDS_URI`` still applies on top;
- the participant announces its node on ``ros_discovery_info`` so that ``ros2 node list``
  shows it.

Messages are the typestore's (rosbags) objects. The payload is made by
:func:`bilinear_aod.interfaces.codec.encode` (rosbags' CDR: arrays as one buffer) and handed to
Cyclone as it is: cyclonedds-python's ``DataWriter.write`` is ``ddspy_write(writer, payload)``
after a per-member Python serialiser and ``DataReader.take`` is ``ddspy_take`` followed by a
per-member deserialiser; the Bus calls the same two C functions around the faster codec. The
topic's data type is still the IdlStruct of :mod:`bilinear_aod.graph.types`, so type name,
keys and XTypes information are those of the ROS type.

:meth:`Bus.spin` blocks in a Cyclone WaitSet (read conditions plus a guard condition), so an
idle bus wakes only when data arrives or once per :attr:`Bus.max_block` seconds (kept short so
that Ctrl-C is seen: Python handles signals only between C calls).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
import dataclasses
from dataclasses import dataclass, field
import enum
import logging
import os
import threading
import time
from typing import Any

from cyclonedds.core import (
    DDSStatus,
    GuardCondition,
    InstanceState,
    Policy,
    Qos,
    ReadCondition,
    SampleState,
    ViewState,
    WaitSet,
)
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration
import numpy as np

from bilinear_aod.graph.errors import BusClosedError, GraphError
from bilinear_aod.graph.types import idl_struct
from bilinear_aod.interfaces import (
    DEFAULT_QOS,
    NAMESPACE,
    TOPICS,
    QosProfile,
    UnknownTopicError,
    WireError,
    rihs01,
    typestore,
)
from bilinear_aod.interfaces.codec import decode, encode, prepare

try:  # the two C calls behind DataWriter.write / DataReader.take (see the module docstring)
    from cyclonedds._clayer import ddspy_take, ddspy_write
except ImportError as _exc:  # pragma: no cover - only with an incompatible cyclonedds
    raise ImportError(
        'bilinear_aod.graph needs cyclonedds-python >= 0.10 (cyclonedds._clayer.ddspy_write and '
        'ddspy_take); install the version pinned in pyproject.toml'
    ) from _exc

__all__ = [
    'DISCOVERY_INFO_TOPIC',
    'Bus',
    'DiscoveryRange',
    'Publisher',
    'Subscription',
    'dds_qos',
    'discovery_config',
    'resolve_topic',
]

_log = logging.getLogger(__name__)

DISCOVERY_INFO_TOPIC = 'ros_discovery_info'
"""DDS topic on which ROS 2 participants announce their nodes (no ``rt/`` prefix)."""

_DISCOVERY_INFO_TYPE = 'rmw_dds_common/msg/ParticipantEntitiesInfo'
_ANY_STATE = SampleState.Any | ViewState.Any | InstanceState.Any
_TAKE_BATCH = 64


def dds_qos(profile: QosProfile, user_data: bytes = b'', *, ignore_local: bool = False) -> Qos:
    """The Cyclone QoS rmw_cyclonedds_cpp would use for a profile.

    :param profile: the reader's or writer's profile.
    :param user_data: the USER_DATA value (``typehash=...;``).
    :param ignore_local: a reader that does not match the writers of its own participant
        (what rmw_cyclonedds_cpp sets for a subscription with ``ignore_local_publications``:
        Cyclone's IGNORELOCAL PARTICIPANT).
    :return: a reader/writer :class:`~cyclonedds.core.Qos`.
    """
    policies: list[Any] = [
        Policy.History.KeepLast(profile.depth),
        Policy.Reliability.Reliable(duration(infinite=True))
        if profile.reliable
        else Policy.Reliability.BestEffort,
        Policy.WriterDataLifecycle(autodispose=False),
        Policy.Liveliness.Automatic(duration(infinite=True)),
    ]
    if profile.transient_local:
        policies += [
            Policy.Durability.TransientLocal,
            Policy.DurabilityService(0, Policy.History.KeepLast(profile.depth), -1, -1, -1),
        ]
    else:
        policies.append(Policy.Durability.Volatile)
    if user_data:
        policies.append(Policy.Userdata(user_data))
    if ignore_local:
        policies.append(Policy.IgnoreLocal.Participant)
    return Qos(*policies)


_DISCOVERY_INFO_QOS = QosProfile(reliable=True, depth=1, transient_local=True)


class DiscoveryRange(enum.StrEnum):
    """How far discovery reaches, as Jazzy's ``ROS_AUTOMATIC_DISCOVERY_RANGE``."""

    SUBNET = 'SUBNET'
    """Multicast discovery on the network (Jazzy's default)."""
    LOCALHOST = 'LOCALHOST'
    """Unicast discovery of this host (and of static peers). Without static peers the
    participant is also pinned to the loopback interface, so that no packet leaves the host
    (rmw_cyclonedds keeps the default interface)."""
    OFF = 'OFF'
    """No discovery at all: the participant sees nobody (a unique domain tag)."""
    SYSTEM_DEFAULT = 'SYSTEM_DEFAULT'
    """Cyclone's own defaults and ``CYCLONEDDS_URI`` only."""


def _env_discovery_range() -> DiscoveryRange:
    value = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', '').strip().upper()
    if value:
        try:
            return DiscoveryRange(value)
        except ValueError:
            raise ValueError(
                f'ROS_AUTOMATIC_DISCOVERY_RANGE={value!r} is not one of '
                f'{", ".join(r.value for r in DiscoveryRange)}'
            ) from None
    if os.environ.get('ROS_LOCALHOST_ONLY', '') == '1':
        return DiscoveryRange.LOCALHOST
    return DiscoveryRange.SUBNET


def _env_static_peers() -> list[str]:
    return [p.strip() for p in os.environ.get('ROS_STATIC_PEERS', '').split(';') if p.strip()]


def discovery_config(
    discovery_range: DiscoveryRange, static_peers: Sequence[str] = (), *, tag: str = ''
) -> str:
    """The Cyclone configuration fragment for a discovery range, as rmw_cyclonedds_cpp builds it.

    :param discovery_range: the range.
    :param static_peers: extra unicast peers (host names or addresses); ignored for ``OFF`` and
        ``SYSTEM_DEFAULT`` as in Jazzy.
    :param tag: domain tag for ``OFF`` (a unique value isolates the participant).
    :return: an XML fragment (empty for ``SYSTEM_DEFAULT`` and ``SUBNET`` without peers).
    """
    if discovery_range is DiscoveryRange.SYSTEM_DEFAULT:
        return ''
    if discovery_range is DiscoveryRange.SUBNET and not static_peers:
        return ''
    general = ''
    discovery = '<ParticipantIndex>auto</ParticipantIndex>'
    discovery += '<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>'
    peers = list(static_peers)
    if discovery_range is DiscoveryRange.LOCALHOST:
        general = '<AllowMulticast>false</AllowMulticast>'
        if not peers:  # nothing to reach off this host: keep every packet on loopback
            general = '<Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>' + general
        peers.insert(0, '127.0.0.1')
    elif discovery_range is DiscoveryRange.OFF:
        general = '<AllowMulticast>false</AllowMulticast>'
        discovery = f'<ParticipantIndex>none</ParticipantIndex><Tag>{tag}</Tag>'
        peers = []
    if peers:
        discovery += '<Peers>' + ''.join(f'<Peer address="{p}"/>' for p in peers) + '</Peers>'
    general = f'<General>{general}</General>' if general else ''
    return f'<CycloneDDS><Domain>{general}<Discovery>{discovery}</Discovery></Domain></CycloneDDS>'


class _Domains:
    """Process-wide Cyclone domains: a domain's configuration is fixed by its first user."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._domains: dict[int, tuple[Domain | None, str, int]] = {}

    def acquire(self, domain_id: int, config: str) -> None:
        with self._lock:
            if domain_id in self._domains:
                domain, existing, users = self._domains[domain_id]
                if existing != config:
                    raise ValueError(
                        f'DDS domain {domain_id} is already in use in this process with another '
                        'discovery configuration; use the same discovery range and peers for '
                        'every Bus on one domain'
                    )
                self._domains[domain_id] = (domain, existing, users + 1)
                return
            domain = Domain(domain_id, config) if config else None
            self._domains[domain_id] = (domain, config, 1)

    def release(self, domain_id: int) -> None:
        with self._lock:
            domain, config, users = self._domains.pop(domain_id)
            if users > 1:
                self._domains[domain_id] = (domain, config, users - 1)
            elif domain is not None:
                _delete(domain)


_DOMAINS = _Domains()


def _delete(entity: Any) -> None:
    """Delete a Cyclone entity now (cyclonedds-python deletes in ``__del__``; idempotent)."""
    entity.__del__()


def resolve_topic(name: str, namespace: str = NAMESPACE) -> str:
    """The absolute ROS name of a topic.

    :param name: a relative name (``image``) or an absolute one (``/other/image``).
    :param namespace: the namespace relative names resolve in, e.g. ``/aod`` or ``/``.
    :return: e.g. ``/aod/image``.
    :raises ValueError: for an empty name or a malformed namespace.
    """
    if not name or name.endswith('/') or '//' in name:
        raise ValueError(f'{name!r} is not a valid topic name')
    if not namespace.startswith('/') or (namespace != '/' and namespace.endswith('/')):
        raise ValueError(f'namespace {namespace!r} must start with / and not end with one')
    if name.startswith('/'):
        return name
    return f'{namespace.rstrip("/")}/{name}'


def _typename_for(name: str, namespace: str, typename: str | None) -> str:
    if typename is not None:
        if typename not in typestore().types:
            raise GraphError(f'type {typename!r} of topic {name!r} is not in the typestore')
        return typename
    ros_name = resolve_topic(name, namespace)
    for spec in TOPICS:
        if resolve_topic(spec.name, namespace) == ros_name:
            return spec.typename
    raise UnknownTopicError(name, [spec.name for spec in TOPICS])


def _user_data(typename: str) -> bytes:
    return f'typehash={rihs01(typename)};'.encode('ascii')


def _wait_for(
    entity: Any, status: int, count: Callable[[], int], want: int, timeout: float
) -> bool:
    if count() >= want:
        return True
    waitset = WaitSet(entity.participant)
    entity.set_status_mask(status)
    waitset.attach(entity)
    deadline = time.monotonic() + timeout
    try:
        while (left := deadline - time.monotonic()) > 0:
            waitset.wait(duration(seconds=min(left, 0.5)))
            if count() >= want:
                return True
        return count() >= want
    finally:
        waitset.detach(entity)
        entity.set_status_mask(0)
        _delete(waitset)


class Publisher:
    """A writer on one topic; made by :meth:`Bus.publisher`."""

    def __init__(self, bus: Bus, topic: str, typename: str, writer: DataWriter) -> None:
        self._bus = bus
        self.topic = topic
        """Absolute ROS topic name, e.g. ``/aod/image``."""
        self.typename = typename
        """Full ROS type name of the messages."""
        self._writer: DataWriter | None = writer
        self.published = 0
        """Samples written so far."""

    @property
    def gid(self) -> bytes:
        """The writer's 16-byte DDS GUID (its ROS gid)."""
        return self._live('read the gid of').guid.bytes

    def _live(self, what: str) -> DataWriter:
        if self._writer is None:
            raise BusClosedError(f'{what} publisher {self.topic}')
        return self._writer

    def publish(self, msg: Any) -> None:
        """Write one message.

        :param msg: a typestore message object of :attr:`typename`.
        :raises WireError: when ``msg`` does not fit the type.
        :raises BusClosedError: after :meth:`close` or :meth:`Bus.close`.
        """
        self.publish_raw(encode(msg, self.typename))

    def publish_raw(self, payload: bytes) -> None:
        """Write one already-serialised sample (e.g. a CDR message from a bag).

        :param payload: an XCDR1 payload with its 4-byte header, as in a ROS 2 bag.
        :raises WireError: for a payload Cyclone rejects.
        :raises BusClosedError: after :meth:`close` or :meth:`Bus.close`.
        """
        writer = self._live('publish on')
        pad = -len(payload) % 4
        ret = ddspy_write(writer._ref, bytes(payload) + b'\0' * pad)
        if ret < 0:
            raise WireError(self.typename, f'Cyclone refused a sample on {self.topic} ({ret})')
        self.published += 1

    def flush(self, timeout: float = 5.0) -> bool:
        """Block until every matched reliable reader has acknowledged what was written.

        Acknowledged means in the reader's cache, not yet taken: a KEEP_LAST reader that falls
        more than ``depth`` samples behind still drops the oldest, as in ROS 2.

        :param timeout: seconds.
        :return: whether all samples were acknowledged in time.
        """
        writer = self._live('flush')
        try:
            return bool(writer.wait_for_acks(duration(seconds=timeout)))
        except AttributeError:
            # cyclonedds-python 11 raises AttributeError (a missing DDS_RETCODE_TIMEOUT
            # constant) instead of returning False when the acknowledgements time out.
            return False

    def matched(self) -> int:
        """Number of readers this writer is matched with now."""
        return self._live('query').get_publication_matched_status().current_count

    def wait_for_subscribers(self, count: int = 1, timeout: float = 5.0) -> bool:
        """Block until ``count`` readers have matched (VOLATILE samples sent before are lost).

        :param count: readers to wait for.
        :param timeout: seconds.
        :return: whether they matched in time.
        """
        return _wait_for(
            self._live('wait on'), DDSStatus.PublicationMatched, self.matched, count, timeout
        )

    def close(self) -> None:
        """Delete the writer; safe to call twice."""
        if self._writer is not None:
            writer, self._writer = self._writer, None
            self._bus._forget(self, writer)


class Subscription:
    """A reader on one topic with its callback; made by :meth:`Bus.subscribe`."""

    def __init__(
        self,
        bus: Bus,
        topic: str,
        typename: str,
        reader: DataReader,
        callback: Callable[[Any], None],
        raw: bool,
        screen: Callable[[int], bool] | None = None,
        on_undecodable: Callable[[Exception], None] | None = None,
    ) -> None:
        self._bus = bus
        self.topic = topic
        """Absolute ROS topic name."""
        self.typename = typename
        """Full ROS type name of the messages."""
        self.callback = callback
        """Called in :meth:`Bus.spin` with each message (or payload, when :attr:`raw`)."""
        self.raw = raw
        """Whether the callback gets the CDR payload (``bytes``) instead of a message object."""
        self._reader: DataReader | None = reader
        self.condition = ReadCondition(reader, _ANY_STATE)
        self.received = 0
        """Samples handed to the callback so far."""
        self.rejected = 0
        """Samples that could not be decoded, or that ``screen`` refused (dropped)."""
        self._screen = screen
        self._on_undecodable = on_undecodable

    @property
    def gid(self) -> bytes:
        """The reader's 16-byte DDS GUID (its ROS gid)."""
        return self._live('read the gid of').guid.bytes

    def _live(self, what: str) -> DataReader:
        if self._reader is None:
            raise BusClosedError(f'{what} subscription {self.topic}')
        return self._reader

    def matched(self) -> int:
        """Number of writers this reader is matched with now."""
        return self._live('query').get_subscription_matched_status().current_count

    def loss_counts(self) -> dict[str, int]:
        """What the reader's DDS statuses count as lost since it was created.

        :return: ``sample_lost`` (SAMPLE_LOST: samples that never reached the reader, e.g. a
            writer's history overwrote them before they were resent) and ``sample_rejected``
            (SAMPLE_REJECTED: samples refused for lack of resources) totals.
        """
        reader = self._live('query')
        return {
            'sample_lost': int(reader.get_sample_lost_status().total_count),
            'sample_rejected': int(reader.get_sample_rejected_status().total_count),
        }

    def wait_for_publishers(self, count: int = 1, timeout: float = 5.0) -> bool:
        """Block until ``count`` writers have matched.

        :param count: writers to wait for.
        :param timeout: seconds.
        :return: whether they matched in time.
        """
        return _wait_for(
            self._live('wait on'), DDSStatus.SubscriptionMatched, self.matched, count, timeout
        )

    def _dispatch(self) -> int:
        reader = self._reader
        if reader is None:
            return 0
        handled = 0
        while True:
            batch = ddspy_take(reader._ref, _ANY_STATE, _TAKE_BATCH)
            if isinstance(batch, int):
                raise GraphError(f'taking samples from {self.topic} failed ({batch})')
            for payload, info in batch:
                if not info.valid_data:
                    continue
                if self._screen is not None and not self._screen(len(payload)):
                    self.rejected += 1  # too large: not decoded
                    continue
                if self.raw:
                    item = payload
                else:
                    try:
                        item = decode(payload, self.typename)
                    except WireError as exc:
                        self.rejected += 1
                        if self._on_undecodable is not None:
                            self._on_undecodable(exc)
                        else:
                            _log.warning('dropped a sample on %s: %s', self.topic, exc)
                        continue
                self.received += 1
                handled += 1
                self.callback(item)
            if len(batch) < _TAKE_BATCH:
                return handled

    def close(self) -> None:
        """Delete the reader; safe to call twice."""
        if self._reader is not None:
            reader, self._reader = self._reader, None
            self._bus._forget(self, reader)


@dataclass
class _NodeInfo:
    writers: list[Publisher] = field(default_factory=list)
    readers: list[Subscription] = field(default_factory=list)


class Bus:
    """One DDS participant that publishes and subscribes typestore messages like a ROS 2 node.

    Usable as a context manager; :meth:`close` is safe to call twice.

    :param node_name: the node name announced on ``ros_discovery_info``.
    :param namespace: namespace relative topic names resolve in (``/aod``; ``/`` for none).
    :param domain_id: DDS domain; ``ROS_DOMAIN_ID`` (0 when unset) by default.
    :param discovery_range: ``ROS_AUTOMATIC_DISCOVERY_RANGE`` (``SUBNET`` when unset) by
        default.
    :param static_peers: extra unicast peers; ``ROS_STATIC_PEERS`` by default.
    :param qos: QoS per topic (relative or absolute name) instead of :data:`DEFAULT_QOS`.
    :param discovery_info: whether to announce the node on ``ros_discovery_info``.
    :raises ValueError: for a bad namespace, domain id or discovery range.
    """

    max_block: float = 0.5
    """Longest single wait in :meth:`spin`, seconds (the Ctrl-C latency of an idle bus)."""

    def __init__(
        self,
        node_name: str = 'aod_graph',
        *,
        namespace: str = NAMESPACE,
        domain_id: int | None = None,
        discovery_range: DiscoveryRange | str | None = None,
        static_peers: Iterable[str] | None = None,
        qos: dict[str, QosProfile] | None = None,
        discovery_info: bool = True,
    ) -> None:
        resolve_topic('x', namespace)
        if domain_id is None:
            env = os.environ.get('ROS_DOMAIN_ID', '').strip()
            domain_id = int(env) if env else 0
        if not 0 <= domain_id <= 232:
            raise ValueError(f'domain id {domain_id} is outside 0..232 (the RTPS port range)')
        self.node_name = node_name
        """Node name announced on ``ros_discovery_info``."""
        self.namespace = namespace
        """Namespace of relative topic names."""
        self.domain_id = domain_id
        """DDS domain id."""
        self.discovery_range = (
            DiscoveryRange(
                discovery_range.upper() if isinstance(discovery_range, str) else discovery_range
            )
            if discovery_range is not None
            else _env_discovery_range()
        )
        """The discovery range in force."""
        peers = list(static_peers) if static_peers is not None else _env_static_peers()
        config = discovery_config(
            self.discovery_range, peers, tag=f'bilinear_aod_off_{os.getpid()}_{id(self)}'
        )
        env_uri = os.environ.get('CYCLONEDDS_URI', '')
        if config and env_uri:
            config = f'{config},{env_uri}'
        self._qos = {resolve_topic(k, namespace): v for k, v in (qos or {}).items()}
        self.wakeups = 0
        """Returns from the WaitSet in :meth:`spin`/:meth:`spin_once` (a logical idle check)."""
        self._lock = threading.RLock()
        self._topics: dict[str, Topic] = {}
        self._nodes: dict[str, _NodeInfo] = {node_name: _NodeInfo()}
        self._stop = False
        _DOMAINS.acquire(domain_id, config)
        self._domain_held = True
        try:
            # rmw_cyclonedds_cpp puts the security enclave in the participant's USER_DATA
            enclave = Qos(Policy.Userdata(b'enclave=/;'))
            self._participant: DomainParticipant | None = DomainParticipant(domain_id, enclave)
            self._waitset = WaitSet(self._participant)
            self._guard = GuardCondition(self._participant)
            self._waitset.attach(self._guard)
            self._info_writer: DataWriter | None = None
            if discovery_info:
                self._info_writer = DataWriter(
                    self._participant,
                    self._topic(DISCOVERY_INFO_TOPIC, _DISCOVERY_INFO_TYPE),
                    dds_qos(_DISCOVERY_INFO_QOS, _user_data(_DISCOVERY_INFO_TYPE)),
                )
                self._announce()
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = 'closed' if self.closed else f'domain {self.domain_id}'
        return f'<Bus {self.namespace.rstrip("/")}/{self.node_name} {state}>'

    @property
    def node_names(self) -> list[str]:
        """The nodes announced on ``ros_discovery_info``: :attr:`node_name` first, then those
        of :meth:`add_node`."""
        return list(self._nodes)

    def add_node(self, name: str) -> None:
        """Host one more node on this participant, as an rclcpp component container does: its
        endpoints (``node=name`` in :meth:`publisher` and :meth:`subscribe`) are announced
        under its own name.

        :param name: the node's name.
        :raises ValueError: for a name the bus already hosts.
        """
        with self._lock:
            if name in self._nodes:
                raise ValueError(f'{self} already hosts a node named {name!r}')
            self._nodes[name] = _NodeInfo()
            self._announce()

    def _node_info(self, node: str | None) -> _NodeInfo:
        try:
            return self._nodes[self.node_name if node is None else node]
        except KeyError:
            raise ValueError(
                f'{self} hosts no node named {node!r} (it hosts {", ".join(self._nodes)}); '
                'add it with add_node() first'
            ) from None

    def _readers(self) -> list[Subscription]:
        return [sub for info in self._nodes.values() for sub in info.readers]

    def _writers(self) -> list[Publisher]:
        return [pub for info in self._nodes.values() for pub in info.writers]

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return getattr(self, '_participant', None) is None

    @property
    def gid(self) -> bytes:
        """The participant's 16-byte DDS GUID (its ROS gid)."""
        return self._live('read the gid').guid.bytes

    def _live(self, what: str) -> DomainParticipant:
        participant = getattr(self, '_participant', None)
        if participant is None:
            raise BusClosedError(what)
        return participant

    def resolve(self, topic: str) -> str:
        """The absolute ROS name of a topic on this bus, e.g. ``image`` -> ``/aod/image``."""
        return resolve_topic(topic, self.namespace)

    def dds_topic_name(self, topic: str) -> str:
        """The DDS topic name of a ROS topic, e.g. ``image`` -> ``rt/aod/image``."""
        return 'rt' + self.resolve(topic)

    def _topic(self, dds_name: str, typename: str) -> Topic:
        with self._lock:
            existing = self._topics.get(dds_name)
            if existing is not None:
                if existing.data_type is not idl_struct(typename):
                    raise GraphError(
                        f'topic {dds_name} is already used with type {existing.typename}, '
                        f'not {typename}'
                    )
                return existing
            topic = Topic(self._live('create a topic'), dds_name, idl_struct(typename))
            self._topics[dds_name] = topic
            return topic

    def _qos_for(self, ros_name: str, qos: QosProfile | None) -> QosProfile:
        return qos if qos is not None else self._qos.get(ros_name, DEFAULT_QOS)

    def publisher(
        self,
        topic: str,
        *,
        typename: str | None = None,
        qos: QosProfile | None = None,
        node: str | None = None,
    ) -> Publisher:
        """Create a writer.

        :param topic: topic name, relative to :attr:`namespace` or absolute.
        :param typename: full type name; looked up in ``TOPICS`` when omitted.
        :param qos: QoS; the bus's per-topic profile or :data:`DEFAULT_QOS` when omitted.
        :param node: the hosted node it belongs to (:meth:`add_node`); :attr:`node_name` when
            omitted.
        :return: the publisher.
        :raises UnknownTopicError: for a topic outside ``TOPICS`` without ``typename``.
        """
        ros_name = self.resolve(topic)
        typename = _typename_for(topic, self.namespace, typename)
        profile = self._qos_for(ros_name, qos)
        prepare(typename)
        with self._lock:
            info = self._node_info(node)
            writer = DataWriter(
                self._live(f'publish {ros_name}'),
                self._topic('rt' + ros_name, typename),
                dds_qos(profile, _user_data(typename)),
            )
            pub = Publisher(self, ros_name, typename, writer)
            info.writers.append(pub)
            self._announce()
        return pub

    def subscribe(
        self,
        topic: str,
        callback: Callable[[Any], None],
        *,
        typename: str | None = None,
        qos: QosProfile | None = None,
        raw: bool = False,
        depth: int | None = None,
        screen: Callable[[int], bool] | None = None,
        on_undecodable: Callable[[Exception], None] | None = None,
        ignore_local: bool = False,
        node: str | None = None,
    ) -> Subscription:
        """Create a reader whose samples :meth:`spin` hands to ``callback``.

        :param topic: topic name, relative to :attr:`namespace` or absolute.
        :param callback: called with each message object (the CDR payload when ``raw``).
        :param typename: full type name; looked up in ``TOPICS`` when omitted.
        :param qos: QoS; the bus's per-topic profile or :data:`DEFAULT_QOS` when omitted.
        :param raw: pass the undecoded payload (``bytes``, XCDR1 with header) to ``callback``.
        :param depth: the reader's history depth instead of the profile's (a node that takes
            bursts, e.g. the recorder).
        :param screen: ``screen(nbytes)`` is asked before a sample is decoded; ``False``
            drops it (the node's size bound; the node counts and logs it).
        :param on_undecodable: called with the error for a sample that does not decode
            (default: a warning on this module's logger).
        :param ignore_local: neither match nor receive this bus's own writers (ROS 2's
            ``ignore_local_publications``); their match counts then leave each other out.
        :param node: the hosted node it belongs to (:meth:`add_node`); :attr:`node_name` when
            omitted.
        :return: the subscription.
        :raises UnknownTopicError: for a topic outside ``TOPICS`` without ``typename``.
        """
        ros_name = self.resolve(topic)
        typename = _typename_for(topic, self.namespace, typename)
        profile = self._qos_for(ros_name, qos)
        if depth is not None:
            profile = dataclasses.replace(profile, depth=depth)
        if not raw:
            prepare(typename)
        with self._lock:
            info = self._node_info(node)
            reader = DataReader(
                self._live(f'subscribe {ros_name}'),
                self._topic('rt' + ros_name, typename),
                dds_qos(profile, _user_data(typename), ignore_local=ignore_local),
            )
            sub = Subscription(
                self, ros_name, typename, reader, callback, raw, screen, on_undecodable
            )
            self._waitset.attach(sub.condition)
            info.readers.append(sub)
            self._announce()
        return sub

    def _forget(self, endpoint: Publisher | Subscription, entity: Any) -> None:
        with self._lock:
            for info in self._nodes.values():
                if isinstance(endpoint, Subscription) and endpoint in info.readers:
                    self._waitset.detach(endpoint.condition)
                    _delete(endpoint.condition)
                    info.readers.remove(endpoint)
                elif isinstance(endpoint, Publisher) and endpoint in info.writers:
                    info.writers.remove(endpoint)
            _delete(entity)
            if not self.closed:
                self._announce()

    def _announce(self) -> None:
        if self._info_writer is None:
            return
        types = typestore().types
        gid = types['rmw_dds_common/msg/Gid']

        def gids(guids: Iterable[bytes]) -> list[Any]:
            return [gid(data=_gid_array(g)) for g in guids]

        nodes = [
            types['rmw_dds_common/msg/NodeEntitiesInfo'](
                node_namespace=self.namespace,
                node_name=name,
                reader_gid_seq=gids(s.gid for s in node.readers),
                writer_gid_seq=gids(p.gid for p in node.writers),
            )
            for name, node in self._nodes.items()
        ]
        info = types[_DISCOVERY_INFO_TYPE](
            gid=gid(data=_gid_array(self.gid)), node_entities_info_seq=nodes
        )
        ddspy_write(self._info_writer._ref, encode(info, _DISCOVERY_INFO_TYPE))

    def spin_once(self, timeout: float | None = None) -> int:
        """Wait until data arrives (or ``timeout``) and run the callbacks of what arrived.

        :param timeout: seconds to wait at most; ``None`` waits until data or :meth:`interrupt`.
        :return: number of samples handed to callbacks (0 on timeout or interrupt).
        :raises BusClosedError: on a closed bus.
        """
        self._live('spin')
        deadline = None if timeout is None else time.monotonic() + max(timeout, 0.0)
        while True:
            left = self.max_block if deadline is None else deadline - time.monotonic()
            triggered = self._waitset.wait(duration(seconds=min(max(left, 0.0), self.max_block)))
            self.wakeups += 1
            # the guard can only be set when something triggered (one C call less a round)
            if triggered and self._guard.take():
                return 0
            if triggered:
                handled = 0
                with self._lock:
                    subs = self._readers()
                for sub in subs:
                    handled += sub._dispatch()
                return handled
            if deadline is not None and time.monotonic() >= deadline:
                return 0

    def spin(self, timeout: float | None = None) -> int:
        """Run callbacks until :meth:`interrupt` is called or ``timeout`` seconds have passed.

        :param timeout: seconds; ``None`` spins until interrupted.
        :return: number of samples handed to callbacks.
        :raises BusClosedError: on a closed bus.
        """
        deadline = None if timeout is None else time.monotonic() + timeout
        handled = 0
        self._stop = False
        while not self._stop:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                break
            handled += self.spin_once(left)
        self._stop = False
        return handled

    def interrupt(self) -> None:
        """Make a running :meth:`spin` (or :meth:`spin_once`) return; thread- and signal-safe."""
        self._stop = True
        guard = getattr(self, '_guard', None)
        if guard is not None and not self.closed:
            guard.set(True)

    def close(self) -> None:
        """Delete every reader, writer and the participant; safe to call twice."""
        with self._lock:
            participant = getattr(self, '_participant', None)
            if participant is None and not getattr(self, '_domain_held', False):
                return
            self._participant = None
            if hasattr(self, '_nodes'):
                for sub in self._readers():
                    sub.close()
                for pub in self._writers():
                    pub.close()
            for entity in (
                getattr(self, '_info_writer', None),
                *getattr(self, '_topics', {}).values(),
                getattr(self, '_guard', None),
                getattr(self, '_waitset', None),
                participant,
            ):
                if entity is not None:
                    _delete(entity)
            self._topics = {}
            self._info_writer = None
            if self._domain_held:
                self._domain_held = False
                _DOMAINS.release(self.domain_id)


def _gid_array(guid: bytes) -> np.ndarray:
    return np.frombuffer(guid, dtype=np.uint8).copy()
