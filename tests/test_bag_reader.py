"""BagReader: streaming in flat memory, topic filters, ordering, bags in any layout."""

from __future__ import annotations

from pathlib import Path
import tracemalloc

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from bilinear_aod.episodes import BagReader, BagWriter
from bilinear_aod.interfaces import typestore

T = typestore().types


def header(i: int):
    return T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=i, nanosec=0), frame_id='camera'
    )


def noise_image(i: int, rng: np.random.Generator):
    return T['sensor_msgs/msg/Image'](
        header=header(i),
        height=64,
        width=64,
        encoding='rgb8',
        is_bigendian=0,
        step=192,
        data=rng.integers(0, 256, 64 * 64 * 3, dtype=np.uint8),
    )


def viewpoint(i: int):
    return T['bilinear_aod_interfaces/msg/Viewpoint'](
        header=header(i),
        episode_id='e',
        step=i,
        scene_id='s',
        index=i % 126,
        elevation_deg=15.0,
        azimuth_deg=0.0,
        image_id=i,
    )


BUDGET = 1 << 20  # bytes of Python allocations the reader may hold at once


def test_memory_stays_flat_on_a_bag_many_times_the_budget(tmp_path: Path) -> None:
    bag = tmp_path / 'big'
    rng = np.random.default_rng(0)
    n = 900  # noise does not compress: about 11 MB of chunk data
    with BagWriter(bag, chunk_size=64 * 1024) as writer:
        for i in range(n):
            writer.write('/aod/image', noise_image(i, rng), 1_000 * i)
            writer.write('/aod/viewpoint', viewpoint(i), 1_000 * i + 1)
    size = next(bag.glob('*.mcap')).stat().st_size
    assert size > 10 * BUDGET
    with BagReader(bag) as reader:
        tracemalloc.start()
        try:
            base, _ = tracemalloc.get_traced_memory()
            count = 0
            checksum = 0
            for m in reader.messages():
                count += 1
                if m.topic == '/aod/image':
                    checksum += int(m.msg.data[0])
            _, peak = tracemalloc.get_traced_memory()
        finally:
            tracemalloc.stop()
    assert count == 2 * n and checksum > 0
    print(f'peak {peak - base} bytes while reading a {size}-byte bag')
    assert peak - base < BUDGET, f'peak {peak - base} bytes while reading a {size}-byte bag'


def test_topic_filter_reads_only_those_topics(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    rng = np.random.default_rng(1)
    with BagWriter(bag, chunk_size=2048) as writer:
        for i in range(30):
            writer.write('/aod/image', noise_image(i, rng), 10 * i)
            writer.write('/aod/viewpoint', viewpoint(i), 10 * i + 1)
    with BagReader(bag) as reader:
        got = list(reader.messages('/aod/viewpoint'))
        assert [m.msg.step for m in got] == list(range(30))
        assert {m.topic for m in reader.messages(['/aod/image'], raw=True)} == {'/aod/image'}
        assert all(m.msg is None for m in reader.messages(['/aod/image'], raw=True))
        assert list(reader.messages(['/no/such/topic'])) == []
        assert list(reader.messages([])) == []


def test_log_time_order_across_overlapping_chunks(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    times = [50, 10, 40, 20, 30, 5, 45, 15, 35, 25, 0, 55]
    with BagWriter(bag, chunk_size=200, max_chunk_duration_ns=None) as writer:
        for i, t in enumerate(times):
            writer.write('/aod/viewpoint', viewpoint(i), t)
    with BagReader(bag) as reader:
        assert [m.log_time for m in reader.messages()] == sorted(times)
        assert [m.log_time for m in reader.messages(log_time_order=False)] == times


def test_reads_a_bare_mcap_and_the_folder_alike(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag) as writer:
        for i in range(4):
            writer.write('/aod/viewpoint', viewpoint(i), i)
    with BagReader(bag) as a, BagReader(bag / 'bag_0.mcap') as b:
        assert [m.data for m in a.messages()] == [m.data for m in b.messages()]
        assert a.metadata is not None and b.metadata is None
        assert a.topics == b.topics
        assert (a.start_time_ns, a.end_time_ns, a.duration_ns) == (0, 3, 3)


def test_reading_twice_gives_the_same_messages(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag, chunk_size=300) as writer:
        for i in range(10):
            writer.write('/aod/viewpoint', viewpoint(i), i)
    with BagReader(bag) as reader:
        assert list(reader.messages(raw=True)) == list(reader.messages(raw=True))


def test_types_we_do_not_define_are_decoded_from_the_bag_schema(tmp_path: Path) -> None:
    text = 'float64 x\nfloat64 y\nstring label\n'
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, 'my_msgs/msg/Mark'))
    mark = store.types['my_msgs/msg/Mark'](x=1.5, y=-2.0, label='cup')
    data = bytes(store.serialize_cdr(mark, 'my_msgs/msg/Mark'))
    bag = tmp_path / 'bag'
    with BagWriter(bag) as writer:
        writer.add_topic('/marks', 'my_msgs/msg/Mark', schema_text=text)
        writer.write('/marks', data, 7)
    with BagReader(bag) as reader:
        (m,) = list(reader.messages())
    assert (m.msg.x, m.msg.y, m.msg.label) == (1.5, -2.0, 'cup')


def test_on_damage_must_be_known(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match='on_damage'):
        BagReader(tmp_path, on_damage='hope')
