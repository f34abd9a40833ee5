"""Independent readers agree with ours, and ours reads other writers' bags."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import NonSeekingReader, make_reader
from mcap_ros2.decoder import DecoderFactory
from mcap_ros2.writer import Writer as McapRos2Writer
import numpy as np
import pytest
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter

from bilinear_aod.episodes import BagReader, check_bag, iter_episodes
from bilinear_aod.episodes.synthetic import write_synthetic_bag
from bilinear_aod.interfaces import msgdef, rihs01, typestore

OUTCOMES = ['success', 'failure', 'aborted', 'success']


@pytest.fixture(scope='module')
def ours(tmp_path_factory: pytest.TempPathFactory) -> Path:
    bag = tmp_path_factory.mktemp('interop') / 'ours'
    write_synthetic_bag(bag, OUTCOMES, seed=3, jitter_ns=2_000_000, chunk_size=8 * 1024)
    return bag


def our_messages(bag: Path) -> list[tuple[str, int, bytes]]:
    with BagReader(bag) as reader:
        return [(m.topic, m.log_time, m.data) for m in reader.messages(raw=True)]


def test_rosbags_reader_reads_ours_with_the_same_content(ours: Path) -> None:
    store = typestore()
    with RosbagsReader(ours) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        got = []
        for connection, log_time, data in reader.messages():
            store.deserialize_cdr(data, connection.msgtype)  # decodes with the bag's types
            got.append((connection.topic, log_time, bytes(data)))
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
        digests = {c.topic: c.digest for c in reader.connections}
    assert sorted(got) == sorted(our_messages(ours))
    with BagReader(ours) as reader:
        assert counts == {t: i.message_count for t, i in reader.topics.items()}
    assert qos['/aod/image'][0].reliability == QosReliability.RELIABLE
    assert qos['/aod/image'][0].depth == 10
    assert digests['/aod/image'] == rihs01('sensor_msgs/msg/Image')


def test_plain_mcap_reader_validates_every_crc_and_decodes_ours(ours: Path) -> None:
    mcap = next(ours.glob('*.mcap'))
    with open(mcap, 'rb') as f:
        # The non-seeking reader checks every chunk CRC and the data-section CRC.
        streamed = [
            (c.topic, m.log_time, m.data)
            for _, c, m in NonSeekingReader(f, validate_crcs=True).iter_messages(
                log_time_order=False
            )
        ]
    with open(mcap, 'rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        decoded = [(c.topic, d) for _, c, _, d in reader.iter_decoded_messages()]
    assert sorted(streamed) == sorted(our_messages(ours))
    images = [d for t, d in decoded if t == '/aod/image']
    assert images and all(d.encoding == 'rgb8' for d in images)


def test_check_finds_nothing_wrong_with_ours(ours: Path) -> None:
    report = check_bag(ours)
    assert report.ok, report.describe()
    assert report.all_problems == []


def _jazzy_qos() -> Qos:
    forever = QosTime(sec=9223372036, nsec=854775807)
    return Qos(
        history=QosHistory.KEEP_LAST,
        depth=10,
        reliability=QosReliability.RELIABLE,
        durability=QosDurability.VOLATILE,
        deadline=forever,
        lifespan=forever,
        liveliness=QosLiveliness.AUTOMATIC,
        liveliness_lease_duration=forever,
        avoid_ros_namespace_conventions=False,
    )


def test_our_reader_reads_a_rosbags_written_bag(ours: Path, tmp_path: Path) -> None:
    store = typestore()
    with BagReader(ours) as reader:
        topics = reader.topics
        source = list(reader.messages(raw=True))
    theirs = tmp_path / 'rosbags_bag'
    with RosbagsWriter(theirs, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        connections = {
            name: writer.add_connection(
                name, info.typename, typestore=store, offered_qos_profiles=[_jazzy_qos()]
            )
            for name, info in topics.items()
        }
        for m in source:
            writer.write(connections[m.topic], m.log_time, m.data)
    with BagReader(theirs) as reader:
        got = [(m.topic, m.log_time, m.data) for m in reader.messages(raw=True)]
    assert got == [(m.topic, m.log_time, m.data) for m in source]
    episodes = {e.episode_id: e.outcome.value for e in iter_episodes(theirs)}
    assert sorted(episodes.values()) == sorted(OUTCOMES)
    assert check_bag(theirs).ok, check_bag(theirs).describe()


def test_our_reader_reads_an_mcap_ros2_written_bag(tmp_path: Path) -> None:
    path = tmp_path / 'mcap_ros2.mcap'
    pixels = np.arange(4 * 5 * 3, dtype=np.uint8)
    with open(path, 'wb') as f, McapRos2Writer(f) as writer:
        schemas = {
            name: writer.register_msgdef(name, msgdef(name))
            for name in ('sensor_msgs/msg/Image', 'bilinear_aod_interfaces/msg/Viewpoint')
        }
        for i in range(3):
            header = {'stamp': {'sec': i, 'nanosec': 7}, 'frame_id': 'camera'}
            writer.write_message(
                '/aod/image',
                schemas['sensor_msgs/msg/Image'],
                {
                    'header': header,
                    'height': 4,
                    'width': 5,
                    'encoding': 'rgb8',
                    'is_bigendian': 0,
                    'step': 15,
                    'data': bytes(pixels),
                },
                log_time=10 * i,
                publish_time=10 * i,
            )
            writer.write_message(
                '/aod/viewpoint',
                schemas['bilinear_aod_interfaces/msg/Viewpoint'],
                {
                    'header': header,
                    'episode_id': 'ep0',
                    'step': i,
                    'scene_id': '000001',
                    'index': 40 + i,
                    'elevation_deg': 35.0,
                    'azimuth_deg': 80.0,
                    'image_id': i,
                },
                log_time=10 * i + 1,
                publish_time=10 * i + 1,
            )
    with BagReader(path) as reader:
        got = list(reader.messages())
    assert [m.topic for m in got] == ['/aod/image', '/aod/viewpoint'] * 3
    np.testing.assert_array_equal(got[4].msg.data, pixels)
    assert [m.msg.index for m in got if m.topic == '/aod/viewpoint'] == [40, 41, 42]
    assert [m.msg.header.stamp.sec for m in got[::2]] == [0, 1, 2]
