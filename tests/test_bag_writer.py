"""BagWriter: the bag folder, metadata.yaml and the .mcap it writes, and what it refuses."""

from __future__ import annotations

from pathlib import Path

from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
import numpy as np
import pytest
import yaml

from bilinear_aod.episodes import (
    BagExistsError,
    BagReader,
    BagWriteError,
    BagWriter,
    OfferedQos,
    read_metadata,
)
from bilinear_aod.episodes.synthetic import fake_image
from bilinear_aod.interfaces import (
    TOPICS,
    UnknownTopicError,
    cdr_serialize,
    msgdef,
    rihs01,
    typestore,
)

T = typestore().types


def stamp(ns: int):
    return T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9),
        frame_id='camera',
    )


def image(i: int, size: int = 64):
    pixels = fake_image(i % 126, i, 0, (size, size))
    return T['sensor_msgs/msg/Image'](
        header=stamp(i),
        height=size,
        width=size,
        encoding='rgb8',
        is_bigendian=0,
        step=size * 3,
        data=pixels.reshape(-1),
    )


def viewpoint(i: int):
    return T['bilinear_aod_interfaces/msg/Viewpoint'](
        header=stamp(i),
        episode_id='ep0',
        step=i,
        scene_id='000001',
        index=i % 126,
        elevation_deg=15.0,
        azimuth_deg=20.0 * (i % 18),
        image_id=i,
    )


def event(i: int, kind: int = 1):
    return T['bilinear_aod_interfaces/msg/EpisodeEvent'](
        header=stamp(i),
        episode_id='ep0',
        event=kind,
        scene_id='000001',
        target_ids=np.array([3], np.uint16),
        step=i,
        view_index=i % 126,
        action_id=1,
        reward=0.0,
        identified=np.array([False]),
        success=False,
        path_length=0,
        policy='random',
        message='',
    )


def mcap_file(folder: Path) -> Path:
    return next(folder.glob('*.mcap'))


def test_round_trip_objects_and_cdr_bytes(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag) as writer:
        writer.write('/aod/image', image(1), 100)
        writer.write(
            '/aod/viewpoint',
            cdr_serialize(viewpoint(1), 'bilinear_aod_interfaces/msg/Viewpoint'),
            101,
        )
        writer.write('/aod/episode', event(1), 102)
    with BagReader(bag) as reader:
        got = list(reader.messages())
    assert [(m.topic, m.log_time) for m in got] == [
        ('/aod/image', 100),
        ('/aod/viewpoint', 101),
        ('/aod/episode', 102),
    ]
    np.testing.assert_array_equal(got[0].msg.data, image(1).data)
    assert got[1].msg.azimuth_deg == pytest.approx(20.0)
    assert got[2].msg.policy == 'random'
    assert got[0].typename == 'sensor_msgs/msg/Image'


def test_folder_holds_metadata_and_one_mcap_named_like_jazzy(tmp_path: Path) -> None:
    bag = tmp_path / 'run1'
    with BagWriter(bag) as writer:
        writer.write('/aod/episode', event(0, 0), 5)
    assert sorted(p.name for p in bag.iterdir()) == ['metadata.yaml', 'run1_0.mcap']


def test_metadata_yaml_is_version_9_and_counts_match(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag, custom_data={'scene_set': 'synthetic-0'}, ros_distro='jazzy') as w:
        for i in range(7):
            w.write('/aod/image', image(i, 8), 1_000 + 10 * i)
            w.write('/aod/viewpoint', viewpoint(i), 1_001 + 10 * i)
        w.write('/aod/episode', event(9), 1_200)
    doc = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert doc['version'] == 9
    assert doc['storage_identifier'] == 'mcap'
    assert doc['relative_file_paths'] == ['bag_0.mcap']
    assert doc['message_count'] == 15
    assert doc['starting_time'] == {'nanoseconds_since_epoch': 1_000}
    assert doc['duration'] == {'nanoseconds': 200}
    assert doc['compression_format'] == '' and doc['compression_mode'] == ''
    assert doc['custom_data'] == {'scene_set': 'synthetic-0'}
    assert doc['ros_distro'] == 'jazzy'
    assert doc['files'] == [
        {
            'path': 'bag_0.mcap',
            'starting_time': {'nanoseconds_since_epoch': 1_000},
            'duration': {'nanoseconds': 200},
            'message_count': 15,
        }
    ]
    topics = {t['topic_metadata']['name']: t for t in doc['topics_with_message_count']}
    assert {k: v['message_count'] for k, v in topics.items()} == {
        '/aod/image': 7,
        '/aod/viewpoint': 7,
        '/aod/episode': 1,
    }
    image_meta = topics['/aod/image']['topic_metadata']
    assert image_meta['type'] == 'sensor_msgs/msg/Image'
    assert image_meta['serialization_format'] == 'cdr'
    assert image_meta['type_description_hash'] == rihs01('sensor_msgs/msg/Image')
    (qos,) = image_meta['offered_qos_profiles']
    assert qos['history'] == 'keep_last' and qos['depth'] == 10
    assert qos['reliability'] == 'reliable' and qos['durability'] == 'volatile'
    assert qos['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    meta = read_metadata(bag)
    assert meta.message_count == 15 and meta.topics[0].offered_qos_profiles == (OfferedQos(),)


def test_mcap_is_ros2_profile_with_msgdef_schemas_qos_and_summary(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag, chunk_size=4096) as writer:
        for i in range(20):
            writer.write('/aod/image', image(i, 16), 10 + i)
        writer.write('/aod/episode', event(0, 0), 100)
    with open(mcap_file(bag), 'rb') as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
    assert header.profile == 'ros2'
    assert header.library.startswith('bilinear_aod/')
    schemas = {s.name: s for s in summary.schemas.values()}
    assert schemas['sensor_msgs/msg/Image'].encoding == 'ros2msg'
    assert schemas['sensor_msgs/msg/Image'].data.decode() == msgdef('sensor_msgs/msg/Image')
    channels = {c.topic: c for c in summary.channels.values()}
    image_channel = channels['/aod/image']
    assert image_channel.message_encoding == 'cdr'
    assert image_channel.metadata['topic_type_hash'] == rihs01('sensor_msgs/msg/Image')
    assert yaml.safe_load(image_channel.metadata['offered_qos_profiles'])[0]['depth'] == 10
    stats = summary.statistics
    assert stats.message_count == 21
    assert stats.channel_message_counts[image_channel.id] == 20
    assert (stats.message_start_time, stats.message_end_time) == (10, 100)
    assert stats.chunk_count == len(summary.chunk_indexes) > 1
    assert all(ci.compression == 'zstd' for ci in summary.chunk_indexes)
    assert all(ci.message_index_offsets for ci in summary.chunk_indexes)
    assert [m.name for m in summary.metadata_indexes] == ['rosbag2', 'rosbag2']


def test_chunks_carry_crcs_and_the_data_section_crc_is_written(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag) as writer:
        writer.write('/aod/episode', event(0, 0), 1)
    with open(mcap_file(bag), 'rb') as f:
        records = list(StreamReader(f, emit_chunks=True, validate_crcs=True).records)
    chunks = [r for r in records if type(r).__name__ == 'Chunk']
    data_end = [r for r in records if type(r).__name__ == 'DataEnd']
    assert chunks and all(c.uncompressed_crc != 0 for c in chunks)
    assert data_end[0].data_section_crc != 0


def test_finish_is_safe_twice_and_writing_after_it_fails(tmp_path: Path) -> None:
    writer = BagWriter(tmp_path / 'bag')
    writer.write('/aod/episode', event(0, 0), 1)
    writer.finish()
    first = (tmp_path / 'bag' / 'metadata.yaml').read_bytes()
    writer.finish()
    assert (tmp_path / 'bag' / 'metadata.yaml').read_bytes() == first
    with pytest.raises(BagWriteError, match='finished'):
        writer.write('/aod/episode', event(1), 2)


def test_exception_inside_with_block_still_leaves_a_valid_bag(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError), BagWriter(tmp_path / 'bag') as writer:
        writer.write('/aod/episode', event(0, 0), 1)
        raise RuntimeError('policy crashed')
    with BagReader(tmp_path / 'bag') as reader:
        assert reader.message_count == 1


def test_refuses_an_existing_path(tmp_path: Path) -> None:
    (tmp_path / 'bag').mkdir()
    with pytest.raises(BagExistsError, match='never overwritten'):
        BagWriter(tmp_path / 'bag')


def test_refuses_relative_topic_names(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag') as writer, pytest.raises(BagWriteError, match='absolute'):
        writer.write('aod/image', image(0, 4), 1)


def test_bytes_on_a_topic_outside_the_graph_need_a_type(tmp_path: Path) -> None:
    data = cdr_serialize(event(0), 'bilinear_aod_interfaces/msg/EpisodeEvent')
    with BagWriter(tmp_path / 'bag') as writer:
        with pytest.raises(UnknownTopicError, match='/debug/events'):
            writer.write('/debug/events', data, 1)
        writer.write('/debug/events', data, 1, typename='bilinear_aod_interfaces/msg/EpisodeEvent')
    with BagReader(tmp_path / 'bag') as reader:
        assert reader.topics['/debug/events'].typename.endswith('EpisodeEvent')


def test_wrong_message_type_for_the_topic_is_refused(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag') as writer, pytest.raises(BagWriteError, match='/aod/image'):
        writer.write('/aod/image', viewpoint(0), 1)


def test_bytes_without_a_cdr_header_are_refused(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'bag') as writer, pytest.raises(BagWriteError, match='not CDR'):
        writer.write('/aod/episode', b'\xff\xff\x00\x00garbage', 1)


def test_impossible_settings_are_value_errors(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match='chunk_size'):
        BagWriter(tmp_path / 'a', chunk_size=0)
    with pytest.raises(ValueError, match='compression'):
        BagWriter(tmp_path / 'b', compression='gzip')


def test_flush_closes_the_open_chunk(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    writer = BagWriter(bag)
    writer.write('/aod/episode', event(0, 0), 1)
    size = writer.mcap_path.stat().st_size
    writer.flush()
    assert writer.mcap_path.stat().st_size > size
    writer.finish()


def test_long_log_time_span_closes_chunks(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag, max_chunk_duration_ns=1_000) as writer:
        for i in range(5):
            writer.write('/aod/episode', event(i), 1 + 10_000 * i)
    with open(mcap_file(bag), 'rb') as f:
        assert make_reader(f).get_summary().statistics.chunk_count == 5


def test_every_graph_topic_can_be_written_by_name_alone(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag) as writer:
        for spec in TOPICS:
            writer.add_topic(spec.ros_name)
    with BagReader(bag) as reader:
        assert {t: i.typename for t, i in reader.topics.items()} == {
            s.ros_name: s.typename for s in TOPICS
        }


def test_a_thousand_images_come_back_one_by_one(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    n = 1000
    with BagWriter(bag) as writer:
        for i in range(n):
            t = 1_000_000 * i
            writer.write('/aod/image', image(i), t)
            writer.write('/aod/viewpoint', viewpoint(i), t + 1)
            writer.write('/aod/detection', detection(i), t + 2)
            writer.write('/aod/episode', event(i), t + 3)
    seen = {'/aod/image': 0, '/aod/viewpoint': 0, '/aod/detection': 0, '/aod/episode': 0}
    with BagReader(bag) as reader:
        assert reader.message_count == 4 * n
        for m in reader.messages():
            i = seen[m.topic]
            if m.topic == '/aod/image':
                pixels = np.asarray(m.msg.data).reshape(64, 64, 3)
                np.testing.assert_array_equal(pixels, fake_image(i % 126, i, 0, (64, 64)))
            else:
                assert m.msg.step == i
            seen[m.topic] += 1
    assert seen == dict.fromkeys(seen, n)


def detection(i: int):
    return T['bilinear_aod_interfaces/msg/Detection'](
        header=stamp(i),
        episode_id='ep0',
        step=i,
        scene_id='000001',
        view_index=i % 126,
        object_ids=np.array([3, 4], np.uint16),
        scores=np.array([0.5, 0.95], np.float32),
        identified=np.array([False, True]),
        boxes=[
            T['bilinear_aod_interfaces/msg/OrientedBox'](
                center_x=1.0, center_y=2.0, width=3.0, height=4.0, angle_deg=5.0
            )
        ]
        * 2,
        threshold=0.9,
    )
