"""The DDS wire: types from the typestore, byte-identical CDR, IDL text, and the Bus."""

from __future__ import annotations

from collections.abc import Iterator
import json
import os
import re
import subprocess
import sys
import threading
import time
from typing import Any
import zlib

from conftest import announced, private_domain
from cyclonedds.builtin import (
    BuiltinDataReader,
    BuiltinTopicDcpsParticipant,
    BuiltinTopicDcpsPublication,
    BuiltinTopicDcpsSubscription,
)
from cyclonedds.core import Policy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from bilinear_aod.graph import dds, idl, samples, types
from bilinear_aod.interfaces import (
    TOPICS,
    QosProfile,
    UnknownTopicError,
    WireError,
    codec,
    messages,
    rihs01,
    typestore,
)
from bilinear_aod.interfaces import topic as topic_spec

EXPECTED_TYPES = {
    'builtin_interfaces/msg/Time': 'builtin_interfaces::msg::dds_::Time_',
    'std_msgs/msg/Header': 'std_msgs::msg::dds_::Header_',
    'sensor_msgs/msg/Image': 'sensor_msgs::msg::dds_::Image_',
    'bilinear_aod_interfaces/msg/ViewRequest': 'bilinear_aod_interfaces::msg::dds_::ViewRequest_',
    'bilinear_aod_interfaces/msg/NextView': 'bilinear_aod_interfaces::msg::dds_::NextView_',
    'bilinear_aod_interfaces/msg/Viewpoint': 'bilinear_aod_interfaces::msg::dds_::Viewpoint_',
    'bilinear_aod_interfaces/msg/OrientedBox': 'bilinear_aod_interfaces::msg::dds_::OrientedBox_',
    'bilinear_aod_interfaces/msg/Detection': 'bilinear_aod_interfaces::msg::dds_::Detection_',
    'bilinear_aod_interfaces/msg/EpisodeEvent': (
        'bilinear_aod_interfaces::msg::dds_::EpisodeEvent_'
    ),
}
# Jazzy types with fixed arrays of char, bounded strings and sequences of structs.
EXTRA_TYPES = ('rmw_dds_common/msg/ParticipantEntitiesInfo',)
IMAGE = 'sensor_msgs/msg/Image'
HEADER = b'\x00\x01\x00\x00'


def _rosbags_bytes(msg: Any, typename: str) -> bytes:
    return bytes(typestore().serialize_cdr(msg, typename))


def _padded(data: bytes) -> bytes:
    return data + b'\0' * (-len(data) % 4)


# ---- hypothesis strategies for any message type, from its wire fields ----

_INT_BITS = {'int8': 8, 'int16': 16, 'int32': 32, 'int64': 64}
_UINT_BITS = {'uint8': 8, 'byte': 8, 'char': 8, 'uint16': 16, 'uint32': 32, 'uint64': 64}
_TEXT = st.text(
    alphabet=st.characters(blacklist_categories=('Cs',), blacklist_characters='\x00'),
    max_size=16,
)


def _scalar_strategy(field: codec.WireField) -> st.SearchStrategy[Any]:
    element = field.element
    if element == 'string':
        if field.string_bound:
            ascii_text = st.characters(min_codepoint=1, max_codepoint=127)
            return st.text(alphabet=ascii_text, max_size=field.string_bound)
        return _TEXT
    if element == 'bool':
        return st.booleans()
    if element == 'float32':
        return st.floats(width=32, allow_nan=False)
    if element == 'float64':
        return st.floats(allow_nan=False)
    if element in _INT_BITS:
        bits = _INT_BITS[element]
        return st.integers(-(2 ** (bits - 1)), 2 ** (bits - 1) - 1)
    return st.integers(0, 2 ** _UINT_BITS[element] - 1)


def _field_strategy(field: codec.WireField) -> st.SearchStrategy[Any]:
    if field.nested:
        element = st.deferred(lambda: message_strategy(field.element))
    else:
        element = _scalar_strategy(field)
    if not field.container:
        return element
    if field.container == 'array':
        items = st.lists(element, min_size=field.length, max_size=field.length)
    else:
        items = st.lists(element, max_size=min(field.length, 5) if field.length else 5)
    if field.nested or field.element == 'string':
        return items
    dtype = np.uint8 if field.element in ('byte', 'char') else np.dtype(field.element)
    if field.element == 'bool':
        dtype = np.bool_
    return items.map(lambda values: np.array(values, dtype=dtype))


def message_strategy(typename: str) -> st.SearchStrategy[Any]:
    """Messages of any typestore type with every member drawn by hypothesis."""
    cls = typestore().types[typename]
    fields = {f.name: _field_strategy(f) for f in codec.wire_fields(typename)}
    return st.fixed_dictionaries(fields).map(lambda values: cls(**values))


def _all_types() -> list[str]:
    return list(codec.graph_typenames()) + list(EXTRA_TYPES)


# ---- types ----


def test_every_type_reachable_from_topics_has_its_ros_dds_name() -> None:
    assert set(codec.graph_typenames()) == set(EXPECTED_TYPES)
    for typename, dds_name in EXPECTED_TYPES.items():
        assert codec.dds_typename(typename) == dds_name
        assert types.idl_struct(typename).__idl_typename__ == dds_name
    order = codec.graph_typenames()
    assert order.index('builtin_interfaces/msg/Time') < order.index('std_msgs/msg/Header')
    assert order.index('std_msgs/msg/Header') < order.index(IMAGE)


@pytest.mark.parametrize('typename', _all_types())
def test_idl_struct_is_final_keyless_xcdr1_without_constants(typename: str) -> None:
    cls = types.idl_struct(typename)
    cls.__idl__.populate()
    assert cls.__idl__.default_version == 1  # final, no optionals: XCDR1
    assert cls.__idl__.keyless
    members = list(cls.__annotations__)
    assert members == [f.name for f in codec.wire_fields(typename)]
    assert not {name for name, _, _ in codec.constants(typename)} & set(members)


def test_ros_type_mapping_of_fixed_arrays_bounded_strings_and_nested_sequences() -> None:
    gid = codec.wire_fields('rmw_dds_common/msg/Gid')
    assert [f.msg_type for f in gid] == ['char[16]']
    node = codec.wire_fields('rmw_dds_common/msg/NodeEntitiesInfo')
    assert [f.msg_type for f in node] == [
        'string<=256',
        'string<=256',
        'rmw_dds_common/Gid[]',
        'rmw_dds_common/Gid[]',
    ]
    assert 'uint8 data[16];' in idl.idl_text(['rmw_dds_common/msg/Gid'])
    assert 'string<256> node_name;' in idl.idl_text(['rmw_dds_common/msg/NodeEntitiesInfo'])


@pytest.mark.parametrize('typename', _all_types())
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_wire_bytes_equal_rosbags_and_idlstruct_bytes(typename: str, data: st.DataObject) -> None:
    msg = data.draw(message_strategy(typename))
    reference = _rosbags_bytes(msg, typename)
    assert reference[:4] == HEADER
    assert codec.encode(msg, typename) == _padded(reference)
    assert types.to_idl(msg, typename).serialize() == reference


@pytest.mark.parametrize('typename', _all_types())
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_wire_round_trips(typename: str, data: st.DataObject) -> None:
    msg = data.draw(message_strategy(typename))
    payload = codec.encode(msg, typename)
    assert len(payload) % 4 == 0
    assert codec.messages_equal(codec.decode(payload, typename), msg, typename)
    generic = types.idl_struct(typename).deserialize(payload)
    assert codec.messages_equal(types.from_idl(generic, typename), msg, typename)


def test_image_data_travels_as_one_buffer() -> None:
    image = samples.example_image(640, 480, seed=3)
    payload = codec.encode(image, IMAGE)
    assert payload == _padded(_rosbags_bytes(image, IMAGE))
    # the data member is the length (uint32) followed by the pixel bytes, at the very end
    assert payload[-921600 - 4 : -921600] == (921600).to_bytes(4, 'little')
    assert payload[-921600:] == image.data.tobytes()
    decoded = codec.decode(payload, IMAGE)
    # a view of one buffer (rosbags copies the payload once), not built from a list of ints
    assert isinstance(decoded.data, np.ndarray) and decoded.data.dtype == np.uint8
    assert not decoded.data.flags.owndata
    assert np.array_equal(decoded.data, image.data)


def test_generic_idlstruct_path_matches_on_a_small_image() -> None:
    image = samples.example_image(64, 64, seed=1)
    assert types.to_idl(image, IMAGE).serialize() == _rosbags_bytes(image, IMAGE)


def test_bad_payloads_and_messages_raise_wire_errors() -> None:
    with pytest.raises(WireError, match='NextView'):
        codec.decode(b'\x00\x01\x00\x00\x05', 'bilinear_aod_interfaces/msg/NextView')
    with pytest.raises(WireError, match='header'):
        codec.decode(b'garbage!', 'bilinear_aod_interfaces/msg/NextView')
    with pytest.raises(WireError, match='ViewRequest'):
        codec.encode(object(), 'bilinear_aod_interfaces/msg/ViewRequest')
    wrong = messages.next_view(
        1, episode_id='e', step=0, scene_id='s', current_index=0, action_id=0, direction=0,
        step_size=1, requested_index=1,
    )  # fmt: skip
    wrong.step = 'seven'  # the struct packer's error is a WireError too
    with pytest.raises(WireError, match='NextView'):
        codec.encode(wrong, 'bilinear_aod_interfaces/msg/NextView')


def test_endpoints_build_their_serialisers_when_created(bus: dds.Bus) -> None:
    """The first message a node sends does not wait for rosbags to generate code."""
    from bilinear_aod.interfaces.codec import prepare
    from bilinear_aod.interfaces.types import typestore

    cache = typestore().cache
    image, header = 'sensor_msgs/msg/Image', 'std_msgs/msg/Header'
    viewpoint = topic_spec('viewpoint').typename
    for name in (image, header, viewpoint):
        cache.pop(name, None)
    bus.publisher('image')
    assert image in cache and header in cache  # nested types too
    bus.subscribe('viewpoint', lambda _m: None, raw=True)  # raw: nothing to decode
    assert viewpoint not in cache
    bus.subscribe('viewpoint', lambda _m: None)
    assert viewpoint in cache
    prepare('no_such/msg/Type')  # left to encode and decode to report
    with pytest.raises(WireError):
        codec.encode(object(), 'no_such/msg/Type')


def test_type_hash_is_jazzys() -> None:
    assert rihs01(IMAGE) == (
        'RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47'
    )
    assert re.fullmatch(rb'typehash=RIHS01_[0-9a-f]{64};', dds._user_data(IMAGE))


# ---- IDL ----


def test_idl_declares_every_type_after_its_dependencies_with_ros_names() -> None:
    text = idl.idl_text()
    assert text.count('{') == text.count('}')
    positions = {}
    for typename in EXPECTED_TYPES:
        pkg, _, name = typename.split('/')
        match = re.search(rf'struct {name}_ \{{(.*?)\}};', text, re.S)
        assert match, typename
        members = [line.split()[-1].rstrip(';') for line in match.group(1).strip().splitlines()]
        assert members == [f.name for f in codec.wire_fields(typename)]
        positions[typename] = match.start()
        enclosing = text[: match.start()].rsplit(f'module {pkg} {{', 1)
        assert len(enclosing) == 2 and 'module msg {\n    module dds_ {' in enclosing[1]
    assert positions['builtin_interfaces/msg/Time'] < positions['std_msgs/msg/Header']
    assert (
        positions['bilinear_aod_interfaces/msg/OrientedBox']
        < positions['bilinear_aod_interfaces/msg/Detection']
    )
    assert 'sequence<uint8> data;' in text
    assert 'sequence<bilinear_aod_interfaces::msg::dds_::OrientedBox_> boxes;' in text
    assert 'module NextView_Constants {\n' in text and 'const uint8 DOWN = 3;' in text


def test_write_idl_writes_only_on_change(tmp_path: Any) -> None:
    path = idl.write_idl(tmp_path / 'gen' / 'aod.idl')
    stamp = path.stat().st_mtime_ns
    time.sleep(0.01)
    idl.write_idl(path)
    assert path.stat().st_mtime_ns == stamp
    assert idl.main([str(tmp_path / 'x.idl'), IMAGE]) == 0
    assert 'struct Image_' in (tmp_path / 'x.idl').read_text()


# ---- discovery, names, QoS ----


def test_discovery_config_follows_jazzy_ranges(monkeypatch: pytest.MonkeyPatch) -> None:
    local = dds.discovery_config(dds.DiscoveryRange.LOCALHOST)
    assert '<AllowMulticast>false</AllowMulticast>' in local
    assert '<Peer address="127.0.0.1"/>' in local
    assert '<NetworkInterface address="127.0.0.1"/>' in local
    with_peer = dds.discovery_config(dds.DiscoveryRange.LOCALHOST, ['robot.local'])
    assert 'NetworkInterface' not in with_peer and '<Peer address="robot.local"/>' in with_peer
    assert dds.discovery_config(dds.DiscoveryRange.SUBNET) == ''
    assert '<Peer address="10.0.0.7"/>' in dds.discovery_config(
        dds.DiscoveryRange.SUBNET, ['10.0.0.7']
    )
    assert '<Tag>t</Tag>' in dds.discovery_config(dds.DiscoveryRange.OFF, ['x'], tag='t')
    assert 'Peer' not in dds.discovery_config(dds.DiscoveryRange.OFF, ['x'], tag='t')
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'localhost')
    assert dds._env_discovery_range() is dds.DiscoveryRange.LOCALHOST
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'everywhere')
    with pytest.raises(ValueError, match='ROS_AUTOMATIC_DISCOVERY_RANGE'):
        dds._env_discovery_range()


def test_topic_names_resolve_in_the_namespace() -> None:
    assert dds.resolve_topic('image') == '/aod/image'
    assert dds.resolve_topic('image', '/robot1/aod') == '/robot1/aod/image'
    assert dds.resolve_topic('image', '/') == '/image'
    assert dds.resolve_topic('/other/image') == '/other/image'
    for bad in ('', 'image/', 'a//b'):
        with pytest.raises(ValueError):
            dds.resolve_topic(bad)
    with pytest.raises(ValueError, match='namespace'):
        dds.resolve_topic('image', 'aod')


def test_qos_profiles_reject_impossible_depths() -> None:
    with pytest.raises(ValueError, match='depth'):
        QosProfile(depth=0)


# ---- the Bus ----


@pytest.fixture
def bus() -> Iterator[dds.Bus]:
    with dds.Bus('test_node', domain_id=private_domain(), discovery_range='LOCALHOST') as b:
        yield b


def _endpoints(bus: dds.Bus, builtin: Any, count: int) -> dict[str, Any]:
    """Discovered writers or readers (``builtin``) by DDS topic name, once ``count`` are seen."""
    reader = BuiltinDataReader(bus._participant, builtin)
    found: dict[str, Any] = {}
    deadline = time.monotonic() + 5
    while len(found) < count and time.monotonic() < deadline:
        for sample in reader.take(N=20):
            found[sample.topic_name] = sample
        time.sleep(0.05)
    return found


def test_endpoints_carry_ros_names_qos_and_type_hash(bus: dds.Bus) -> None:
    bus.publisher('image')
    bus.publisher('next_view', qos=QosProfile(depth=3, transient_local=True))
    found = _endpoints(bus, BuiltinTopicDcpsPublication, 3)
    image = found['rt/aod/image']
    assert image.type_name == 'sensor_msgs::msg::dds_::Image_'
    assert image.qos[Policy.Reliability].__class__ is Policy.Reliability.Reliable
    assert image.qos[Policy.Durability] == Policy.Durability.Volatile
    assert image.qos[Policy.History] == Policy.History.KeepLast(10)
    assert image.qos[Policy.Userdata].data == f'typehash={rihs01(IMAGE)};'.encode()
    next_view = found['rt/aod/next_view']
    assert next_view.qos[Policy.History] == Policy.History.KeepLast(3)
    assert next_view.qos[Policy.Durability] == Policy.Durability.TransientLocal
    assert next_view.type_name == EXPECTED_TYPES['bilinear_aod_interfaces/msg/NextView']
    assert 'ros_discovery_info' in found


def test_participant_carries_the_ros_enclave(bus: dds.Bus) -> None:
    reader = BuiltinDataReader(bus._participant, BuiltinTopicDcpsParticipant)
    mine = None
    deadline = time.monotonic() + 5
    while mine is None and time.monotonic() < deadline:
        mine = next((p for p in reader.take(N=20) if p.key.bytes == bus.gid), None)
        time.sleep(0.05)
    assert mine is not None
    assert mine.qos[Policy.Userdata].data == b'enclave=/;'


def test_node_is_announced_on_ros_discovery_info(bus: dds.Bus) -> None:
    pub = bus.publisher('next_view')
    sub = bus.subscribe('image', lambda msg: None)
    latest = announced(bus)
    assert bytes(latest.gid.data) == bus.gid
    (node,) = latest.node_entities_info_seq
    assert (node.node_namespace, node.node_name) == ('/aod', 'test_node')
    assert [bytes(g.data) for g in node.writer_gid_seq] == [pub.gid]
    assert [bytes(g.data) for g in node.reader_gid_seq] == [sub.gid]


def test_idle_spin_blocks_instead_of_polling(bus: dds.Bus) -> None:
    bus.subscribe('image', lambda msg: None)
    before = bus.wakeups
    assert bus.spin(timeout=1.0) == 0
    assert bus.wakeups - before <= 1 / bus.max_block + 2  # a handful, not a busy loop


def test_interrupt_wakes_a_blocked_spin(bus: dds.Bus) -> None:
    timer = threading.Timer(0.2, bus.interrupt)
    timer.start()
    before = bus.wakeups
    assert bus.spin() == 0
    timer.join()
    assert bus.wakeups - before <= 2


def test_unknown_topics_need_a_type(bus: dds.Bus) -> None:
    with pytest.raises(UnknownTopicError, match='not_a_topic'):
        bus.publisher('not_a_topic')
    pub = bus.publisher('/elsewhere/image_copy', typename=IMAGE)
    assert pub.topic == '/elsewhere/image_copy'


def test_close_is_idempotent_and_final() -> None:
    bus = dds.Bus('n', domain_id=private_domain(), discovery_range='LOCALHOST')
    pub = bus.publisher('image')
    bus.close()
    bus.close()
    with pytest.raises(dds.BusClosedError):
        pub.publish(samples.example_image(2, 2))
    with pytest.raises(dds.BusClosedError):
        bus.spin_once(0)


def test_same_process_buses_exchange_images(bus: dds.Bus) -> None:
    other = dds.Bus('other', domain_id=bus.domain_id, discovery_range='LOCALHOST')
    try:
        got: list[Any] = []
        other.subscribe('image', got.append)
        pub = bus.publisher('image')
        assert pub.wait_for_subscribers(1, 10)
        image = samples.example_image(640, 480, seed=5)
        pub.publish(image)
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            other.spin_once(1.0)
        assert codec.messages_equal(got[0], image, IMAGE)
    finally:
        other.close()


def test_an_ignore_local_reader_skips_its_own_bus_and_its_match_counts(bus: dds.Bus) -> None:
    other = dds.Bus('other', domain_id=bus.domain_id, discovery_range='LOCALHOST')
    try:
        own: list[Any] = []
        everyone: list[Any] = []
        from_other: list[Any] = []
        mine = bus.subscribe('episode', own.append, ignore_local=True)
        plain = bus.subscribe('viewpoint', everyone.append)
        pub = bus.publisher('episode')
        vp_pub = bus.publisher('viewpoint')
        other.subscribe('episode', from_other.append)
        other_pub = other.publisher('episode')
        assert pub.wait_for_subscribers(1, 10) and mine.wait_for_publishers(1, 10)
        assert plain.wait_for_publishers(1, 10)
        time.sleep(0.3)  # let a wrong local match show itself, if Cyclone made one
        # the own writer is not matched: one reader (the other bus's), one writer (its)
        assert pub.matched() == 1 and mine.matched() == 1
        assert plain.matched() == 1 and vp_pub.matched() == 1  # a plain reader has its own
        event = samples.example_message(messages.EPISODE_EVENT, seed=1)
        pub.publish(event)
        other_pub.publish(samples.example_message(messages.EPISODE_EVENT, seed=2))
        vp_pub.publish(samples.example_message(topic_spec('viewpoint').typename, seed=3))
        deadline = time.monotonic() + 10
        while (not own or not everyone or not from_other) and time.monotonic() < deadline:
            bus.spin_once(0.2)
            other.spin_once(0.0)
        bus.spin_once(0.3)  # and nothing more comes
        assert [m.episode_id for m in own] == [
            samples.example_message(messages.EPISODE_EVENT, seed=2).episode_id
        ]
        assert len(everyone) == 1  # its own viewpoint, as ROS 2 delivers it by default
        assert codec.messages_equal(from_other[0], event, messages.EPISODE_EVENT)
    finally:
        other.close()


# ---- two processes ----

# KEEP_LAST 10 on both sides: a reader that has not taken its samples yet drops the oldest of
# more than 10, whatever the writer does (an acknowledgement means cached, not taken). Ten per
# topic is the most the default QoS delivers without depending on the reader's speed.
N_PER_TOPIC = 10


def _probe(mode: str, domain: int, *extra: str) -> subprocess.Popen[str]:
    env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    cmd = [sys.executable, '-m', 'bilinear_aod.graph.probe', mode, '--domain', str(domain)]
    return subprocess.Popen(
        [*cmd, '--count', str(N_PER_TOPIC), '--timeout', '60', *extra],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )


def _lines(proc: subprocess.Popen[str]) -> list[dict[str, Any]]:
    out, _ = proc.communicate(timeout=90)
    return [json.loads(line) for line in out.splitlines() if line.strip()]


@pytest.mark.slow
def test_another_process_receives_every_type_without_loss(bus: dds.Bus) -> None:
    listener = _probe('listen', bus.domain_id)
    try:
        pubs = [bus.publisher(spec.name) for spec in TOPICS]
        for pub in pubs:
            assert pub.wait_for_subscribers(1, 30), pub.topic
        sent: dict[str, set[tuple[int, int]]] = {}
        for pub in pubs:
            for seed in range(N_PER_TOPIC):
                msg = samples.example_message(pub.typename, seed)
                payload = codec.encode(msg, pub.typename)
                pub.publish(msg)
                sent.setdefault(pub.topic, set()).add((len(payload), zlib.crc32(payload)))
            assert pub.flush(10)
        records = _lines(listener)
    finally:
        if listener.poll() is None:
            listener.kill()
    assert listener.returncode == 0, records[-1:]
    received: dict[str, set[tuple[int, int]]] = {}
    for r in records:
        if 'payload_crc32' in r:
            received.setdefault(r['topic'], set()).add((r['payload_size'], r['payload_crc32']))
    assert received == sent


@pytest.mark.slow
def test_every_type_from_another_process_arrives_intact(bus: dds.Bus) -> None:
    got: dict[str, list[Any]] = {}
    for spec in TOPICS:
        bus.subscribe(spec.name, got.setdefault(spec.ros_name, []).append)
    sender = _probe('send', bus.domain_id, '--image-size', '640x480')
    try:
        deadline = time.monotonic() + 60
        while sum(map(len, got.values())) < N_PER_TOPIC * len(TOPICS):
            assert time.monotonic() < deadline, {k: len(v) for k, v in got.items()}
            bus.spin_once(1.0)
        records = _lines(sender)
    finally:
        if sender.poll() is None:
            sender.kill()
    assert sender.returncode == 0, records[-1:]
    for spec in TOPICS:
        msgs = got[spec.ros_name]
        assert len(msgs) == N_PER_TOPIC
        for seed, msg in enumerate(msgs):  # RELIABLE keeps the order of one writer
            if spec.typename == IMAGE:
                expected = samples.example_image(640, 480, seed)
            else:
                expected = samples.example_message(spec.typename, seed)
            assert codec.messages_equal(msg, expected, spec.typename), (spec.name, seed)


def test_what_a_dds_reader_receives_is_rosbags_cdr(bus: dds.Bus) -> None:
    # Not encode() against rosbags (encode is rosbags' serializer): the payload a second
    # participant's reader takes off the wire, against rosbags' CDR of the same message.
    sent = {spec.name: samples.example_message(spec.typename, seed=5) for spec in TOPICS}
    sent['image'] = samples.example_image(64, 48, seed=6)
    got: dict[str, list[bytes]] = {name: [] for name in sent}
    with dds.Bus('peer', domain_id=bus.domain_id, discovery_range='LOCALHOST') as peer:
        subs = [
            peer.subscribe(name, lambda payload, n=name: got[n].append(bytes(payload)), raw=True)
            for name in sent
        ]
        pubs = {name: bus.publisher(name) for name in sent}
        for name, pub in pubs.items():
            assert pub.wait_for_subscribers(1, 10), name
        for sub in subs:
            assert sub.wait_for_publishers(1, 10)
        for name, msg in sent.items():
            pubs[name].publish(msg)
            assert pubs[name].flush(10), name
        deadline = time.monotonic() + 10
        while any(not v for v in got.values()) and time.monotonic() < deadline:
            peer.spin_once(0.2)
    for name, msg in sent.items():
        typename = msg.__msgtype__
        assert got[name], f'nothing arrived on {name}'
        payload = got[name][0]
        reference = _rosbags_bytes(msg, typename)
        # DDS may pad the serialized data to a multiple of 4 (the options bytes say how much)
        assert payload[:4] == HEADER[:2] + payload[2:4]
        assert payload[4 : len(reference)] == reference[4:], name
        assert payload == _padded(reference), name


def test_a_reader_can_hold_a_deeper_history_than_the_graph_default(
    bus: dds.Bus, tmp_path: Any
) -> None:
    from bilinear_aod.nodes import RecordingPorts, wire
    from bilinear_aod.nodes.recorder import EpisodeRecorder, RecorderParams

    bus.subscribe('image', lambda _p: None, raw=True, depth=1000)
    bus.subscribe('viewpoint', lambda _m: None)
    found = _endpoints(bus, BuiltinTopicDcpsSubscription, 2)
    assert found['rt/aod/image'].qos[Policy.History] == Policy.History.KeepLast(1000)
    assert found['rt/aod/viewpoint'].qos[Policy.History] == Policy.History.KeepLast(10)
    # the recorder asks for that depth through the shell contract
    assert EpisodeRecorder.SUBSCRIPTION_DEPTH == 1000
    recorder = EpisodeRecorder(RecorderParams(output=str(tmp_path / 'bag')), RecordingPorts())
    assert wire(recorder).subscription_depth == 1000
    recorder.close()
