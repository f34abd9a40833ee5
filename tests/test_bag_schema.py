"""A bag whose schema disagrees with our .msg files: a clear error naming topic and field."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from bilinear_aod.episodes import (
    BagDecodeWarning,
    BagReader,
    BagWriter,
    SchemaMismatchError,
    check_bag,
)
from bilinear_aod.episodes.schema import schema_differences
from bilinear_aod.interfaces import cdr_serialize, msgdef, typestore

NEXT_VIEW = 'bilinear_aod_interfaces/msg/NextView'
T = typestore().types


def next_view(i: int) -> bytes:
    msg = T[NEXT_VIEW](
        header=T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=i, nanosec=0), frame_id=''
        ),
        episode_id='ep0',
        step=i,
        scene_id='000001',
        current_index=3,
        action_id=1,
        direction=1,
        step_size=1,
        requested_index=4,
        q_values=np.zeros(4, np.float32),
    )
    return cdr_serialize(msg, NEXT_VIEW)


def bag_with_schema(tmp_path: Path, text: str) -> Path:
    bag = tmp_path / 'bag'
    with BagWriter(bag) as writer:
        writer.add_topic('/aod/next_view', NEXT_VIEW, schema_text=text, type_hash='')
        for i in range(3):
            writer.write('/aod/next_view', next_view(i), i)
    return bag


def test_a_retyped_field_is_an_error_naming_topic_and_field(tmp_path: Path) -> None:
    text = msgdef(NEXT_VIEW).replace('uint32 step', 'int32 step', 1)
    bag = bag_with_schema(tmp_path, text)
    with BagReader(bag) as reader, pytest.raises(SchemaMismatchError) as info:
        reader.messages()
    message = str(info.value)
    assert '/aod/next_view' in message
    assert 'NextView.step: uint32 in our .msg, int32 in the bag' in message
    assert info.value.topic == '/aod/next_view'


def test_a_renamed_field_names_both_names(tmp_path: Path) -> None:
    text = msgdef(NEXT_VIEW).replace('requested_index', 'target_index', 1)
    bag = bag_with_schema(tmp_path, text)
    with BagReader(bag) as reader, pytest.raises(SchemaMismatchError, match='requested') as info:
        list(reader.messages('/aod/next_view'))
    assert 'target_index' in str(info.value)


def test_a_changed_nested_type_is_found(tmp_path: Path) -> None:
    text = msgdef(NEXT_VIEW).replace('uint32 nanosec', 'int32 nanosec', 1)
    diffs = schema_differences(NEXT_VIEW, text)
    assert diffs == ['Time.nanosec: uint32 in our .msg, int32 in the bag']


def test_raw_reading_still_works_and_check_reports_the_mismatch(tmp_path: Path) -> None:
    bag = bag_with_schema(tmp_path, msgdef(NEXT_VIEW).replace('uint32 step', 'int32 step', 1))
    with BagReader(bag) as reader:
        assert len(list(reader.messages(raw=True))) == 3
        assert list(reader.schema_problems()) == ['/aod/next_view']
    report = check_bag(bag)
    assert not report.ok
    (problem,) = [p for p in report.errors if p.kind == 'schema']
    assert '/aod/next_view' in problem.text and 'NextView.step' in problem.text


def test_comments_and_blank_lines_do_not_count(tmp_path: Path) -> None:
    text = '# recorded by an older build\n\n' + msgdef(NEXT_VIEW)
    with BagReader(bag_with_schema(tmp_path, text)) as reader:
        assert [m.msg.step for m in reader.messages()] == [0, 1, 2]
    assert schema_differences(NEXT_VIEW, text) == []


def test_a_changed_constant_is_a_difference() -> None:
    text = msgdef('bilinear_aod_interfaces/msg/EpisodeEvent').replace('END=2', 'END=7', 1)
    (diff,) = schema_differences('bilinear_aod_interfaces/msg/EpisodeEvent', text)
    assert diff.startswith('EpisodeEvent.END: constant')


def test_a_standard_type_from_another_distro_is_read_with_the_bag_schema(tmp_path: Path) -> None:
    # Like rcl_interfaces/msg/Log recorded under an older distro: not ours, so not an error.
    text = 'string data\nuint32 extra\n'
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, 'std_msgs/msg/String'))
    data = bytes(
        store.serialize_cdr(
            store.types['std_msgs/msg/String'](data='hi', extra=7), 'std_msgs/msg/String'
        )
    )
    bag = tmp_path / 'bag'
    with BagWriter(bag) as writer:
        writer.add_topic('/chatter', 'std_msgs/msg/String', schema_text=text, type_hash='')
        writer.write('/chatter', data, 1)
    with BagReader(bag) as reader:
        (m,) = list(reader.messages())
    assert (m.msg.data, m.msg.extra) == ('hi', 7)
    report = check_bag(bag)
    assert report.ok
    (warning,) = [p for p in report.all_problems if p.kind == 'schema']
    assert warning.severity == 'warning' and 'String.extra' in warning.text


def test_an_old_style_type_name_is_understood(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag) as writer:
        writer.add_topic(
            '/aod/next_view',
            'bilinear_aod_interfaces/NextView',
            schema_text=msgdef(NEXT_VIEW),
            type_hash='',
        )
        writer.write('/aod/next_view', next_view(4), 1)
    with BagReader(bag) as reader:
        assert [m.msg.step for m in reader.messages()] == [4]


def test_a_schema_that_does_not_parse_gives_raw_messages_and_a_warning(tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    with BagWriter(bag) as writer:
        writer.add_topic('/odd', 'odd_msgs/msg/Odd', schema_text='uint32 [', type_hash='')
        writer.write('/odd', b'\x00\x01\x00\x00abcd', 1)
        writer.write('/aod/next_view', next_view(1), 2)
    with BagReader(bag) as reader, pytest.warns(BagDecodeWarning, match='/odd'):
        got = list(reader.messages())
    assert got[0].msg is None and got[0].data == b'\x00\x01\x00\x00abcd'
    assert got[1].msg.step == 1
