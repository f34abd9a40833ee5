"""Damaged bags: truncated anywhere, flipped bytes, a killed writer; check, read, salvage."""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path
import signal
import subprocess
import sys
import textwrap
import warnings

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk
from mcap.stream_reader import breakup_chunk
import pytest
from rosbags.rosbag2 import Reader as RosbagsReader

from bilinear_aod.episodes import (
    BagDamageWarning,
    BagExistsError,
    BagNotFoundError,
    BagReader,
    BagWriter,
    CorruptBagError,
    NotABagError,
    check_bag,
    salvage_bag,
)
from bilinear_aod.interfaces import typestore

T = typestore().types


def viewpoint(i: int):
    return T['bilinear_aod_interfaces/msg/Viewpoint'](
        header=T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=i, nanosec=0), frame_id=''
        ),
        episode_id='e',
        step=i,
        scene_id='s',
        index=i,
        elevation_deg=15.0,
        azimuth_deg=0.0,
        image_id=i,
    )


@pytest.fixture(scope='module')
def tiny(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """A finished bag of 6 messages in 4 chunks (about 4 kB)."""
    folder = tmp_path_factory.mktemp('tiny') / 'tiny'
    with BagWriter(folder, chunk_size=100) as writer:
        for i in range(6):
            writer.write('/aod/viewpoint', viewpoint(i), i + 1)
    return next(folder.glob('*.mcap')).read_bytes()


def chunk_layout(data: bytes) -> list[tuple[int, int, int]]:
    """(start, end, messages) of each chunk, found with the plain mcap reader."""
    reader = make_reader(io.BytesIO(data))
    out = []
    for index in reader.get_summary().chunk_indexes:
        stream = io.BytesIO(data)
        stream.seek(index.chunk_start_offset + 9)  # past the record's opcode and length
        chunk = Chunk.read(ReadDataStream(stream))
        n = sum(type(r).__name__ == 'Message' for r in breakup_chunk(chunk))
        out.append((index.chunk_start_offset, index.chunk_start_offset + index.chunk_length, n))
    return out


def complete_messages(layout: list[tuple[int, int, int]], size: int) -> int:
    return sum(n for _, end, n in layout if end <= size)


def test_truncation_at_every_offset_is_reported_and_counted(tiny: bytes, tmp_path: Path) -> None:
    layout = chunk_layout(tiny)
    assert len(layout) == 4
    path = tmp_path / 'cut.mcap'
    path.write_bytes(tiny)
    for size in reversed(range(len(tiny))):
        os.truncate(path, size)
        report = check_bag(path)  # never raises on damage
        assert not report.ok, size
        kinds = {p.kind for p in report.errors}
        assert kinds & {'truncated', 'format', 'summary'}, (size, report.describe())
        assert sum(report.recovered().values()) == complete_messages(layout, size), size
        text = report.describe()
        assert 'DAMAGED' in text and 'offset' in text


def _salvage_and_verify(tiny: bytes, size: int, folder: Path) -> None:
    layout = chunk_layout(tiny)
    source = folder / 'cut.mcap'
    source.write_bytes(tiny[:size])
    out = folder / f'salvaged_{size}'
    report = check_bag(source)
    if not report.files[0].profile:  # not even the MCAP header survived
        with pytest.raises(Exception, match='nothing to salvage'):
            salvage_bag(source, out, report=report)
        return
    result = salvage_bag(source, out, report=report)
    expected = complete_messages(layout, size)
    assert sum(result.messages.values()) == expected
    again = check_bag(out)
    assert again.ok, again.describe()
    with RosbagsReader(out) as reader:
        steps = [typestore().deserialize_cdr(d, c.msgtype).step for c, _, d in reader.messages()]
    assert steps == list(range(expected))
    assert source.read_bytes() == tiny[:size]  # the input is never modified


def test_salvage_keeps_every_complete_chunk_at_each_chunk_boundary(
    tiny: bytes, tmp_path: Path
) -> None:
    sizes = {0, 7, 8, 30, len(tiny) - 1}
    for start, end, _ in chunk_layout(tiny):
        sizes.update({start, start + 1, end - 1, end, end + 1})
    for size in sorted(sizes):
        _salvage_and_verify(tiny, size, tmp_path)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(data=st.data())
def test_salvage_of_a_bag_cut_anywhere_is_valid(tiny: bytes, tmp_path_factory, data) -> None:
    size = data.draw(st.integers(0, len(tiny) - 1))
    _salvage_and_verify(tiny, size, tmp_path_factory.mktemp('cut'))


def test_a_flipped_byte_inside_a_chunk_names_the_chunk(tiny: bytes, tmp_path: Path) -> None:
    layout = chunk_layout(tiny)
    start, end, lost = layout[2]
    damaged = bytearray(tiny)
    damaged[(start + end) // 2] ^= 0x01
    path = tmp_path / 'flipped.mcap'
    path.write_bytes(bytes(damaged))
    report = check_bag(path)
    assert not report.ok
    chunk_problems = [p for p in report.errors if p.chunk == 2]
    assert chunk_problems and chunk_problems[0].offset == start
    assert chunk_problems[0].kind in ('crc', 'corrupt')
    assert not report.files[0].chunks[2].ok
    assert all(c.ok for i, c in enumerate(report.files[0].chunks) if i != 2)
    assert sum(report.recovered().values()) == 6 - lost
    assert report.lost()[0] == {'/aod/viewpoint': lost}
    result = salvage_bag(path, tmp_path / 'salvaged')
    assert result.chunks_dropped == 1 and sum(result.messages.values()) == 6 - lost
    with pytest.raises(CorruptBagError, match='chunk #2'), BagReader(path, on_damage='raise') as r:
        list(r.messages())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter('always')
        with BagReader(path) as reader:
            assert len(list(reader.messages())) == 6 - lost
    assert any(issubclass(w.category, BagDamageWarning) for w in caught)


def test_a_flipped_byte_anywhere_is_detected(tiny: bytes, tmp_path: Path) -> None:
    path = tmp_path / 'flipped.mcap'
    path.write_bytes(tiny)
    with open(path, 'r+b', buffering=0) as f:
        for offset in range(0, len(tiny), 3):
            f.seek(offset)
            f.write(bytes([tiny[offset] ^ 0x55]))
            assert not check_bag(path).ok, offset
            f.seek(offset)
            f.write(tiny[offset : offset + 1])


def test_check_and_salvage_never_modify_the_input(tiny: bytes, tmp_path: Path) -> None:
    path = tmp_path / 'cut.mcap'
    path.write_bytes(tiny[:3000])
    before = (hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns)
    check_bag(path)
    salvage_bag(path, tmp_path / 'out')
    with BagReader(path, on_damage='ignore') as reader:
        list(reader.messages())
    assert (hashlib.sha256(path.read_bytes()).hexdigest(), path.stat().st_mtime_ns) == before
    with pytest.raises(BagExistsError):
        salvage_bag(path, tmp_path / 'out')


def test_a_bag_folder_without_metadata_yaml_is_read_from_its_mcap(tmp_path: Path) -> None:
    folder = tmp_path / 'bag'
    with BagWriter(folder) as writer:
        for i in range(3):
            writer.write('/aod/viewpoint', viewpoint(i), i + 1)
    (folder / 'metadata.yaml').unlink()
    with BagReader(folder) as reader:
        assert [m.msg.step for m in reader.messages()] == [0, 1, 2]
    report = check_bag(folder)
    assert not report.ok and 'metadata.yaml' in report.describe()


def test_a_file_that_is_not_mcap_is_refused_clearly(tmp_path: Path) -> None:
    path = tmp_path / 'notes.mcap'
    path.write_text('hello')
    report = check_bag(path)
    assert not report.ok and 'not an MCAP file' in report.describe()
    with pytest.raises(NotABagError, match='notes.mcap'):
        BagReader(path)


def test_a_missing_bag_names_the_path(tmp_path: Path) -> None:
    with pytest.raises(BagNotFoundError, match='nowhere'):
        BagReader(tmp_path / 'nowhere')


CHILD = textwrap.dedent(
    """
    import sys, time
    from bilinear_aod.episodes import BagWriter
    from bilinear_aod.interfaces import typestore
    T = typestore().types
    writer = BagWriter(sys.argv[1], chunk_size=2048)
    i = 0
    while True:
        msg = T['bilinear_aod_interfaces/msg/Viewpoint'](
            header=T['std_msgs/msg/Header'](
                stamp=T['builtin_interfaces/msg/Time'](sec=i, nanosec=0), frame_id=''),
            episode_id='e', step=i, scene_id='s', index=i % 126, elevation_deg=15.0,
            azimuth_deg=0.0, image_id=i)
        writer.write('/aod/viewpoint', msg, 1_000 + i)
        i += 1
        if i % 10 == 0:
            writer.flush()
            print(i, flush=True)
        time.sleep(0.001)
    """
)


def test_a_killed_writer_leaves_a_bag_that_salvage_recovers(tmp_path: Path) -> None:
    folder = tmp_path / 'killed'
    child = subprocess.Popen(
        [sys.executable, '-c', CHILD, str(folder)], stdout=subprocess.PIPE, text=True
    )
    try:
        flushed = 0
        while flushed < 60:
            line = child.stdout.readline()
            assert line, 'the writer died on its own'
            flushed = int(line)
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    finally:
        if child.poll() is None:
            child.kill()
        child.stdout.close()
    assert not (folder / 'metadata.yaml').exists()
    report = check_bag(folder)
    assert not report.ok
    assert any(p.kind == 'truncated' for p in report.errors)
    assert not report.files[0].finished
    recovered = report.recovered()['/aod/viewpoint']
    assert recovered >= flushed
    result = salvage_bag(folder, tmp_path / 'salvaged')
    assert result.messages['/aod/viewpoint'] == recovered
    with BagReader(tmp_path / 'salvaged') as reader:
        steps = [m.msg.step for m in reader.messages()]
    assert steps == list(range(recovered))  # a prefix: nothing before the cut is lost
    with RosbagsReader(tmp_path / 'salvaged') as reader:
        assert sum(1 for _ in reader.messages()) == recovered
