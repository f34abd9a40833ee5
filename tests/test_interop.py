"""Interoperability with a second DDS: Fast DDS 2.x (ROS 2 Jazzy's default RMW underneath).

The Fast DDS side is ``interop/aod_fastdds``, built by ``.ci/interop_setup.sh`` into
``.ci/build/interop`` with type support generated from :mod:`bilinear_aod.graph.idl`. These
tests skip when it has not been built. :class:`FastDdsProcess` and :func:`fastdds_sub` /
:func:`fastdds_pub_view_request` are meant to be reused against the real node graph.
"""

from __future__ import annotations

from collections.abc import Iterator
import json
import os
from pathlib import Path
import queue
import random
import shutil
import subprocess
import threading
import time
from typing import Any
import zlib

import numpy as np
import pytest

from bilinear_aod.graph import dds, samples, types
from bilinear_aod.interfaces import TOPICS

REPO = Path(__file__).resolve().parents[1]
FASTDDS = REPO / '.ci' / 'build' / 'interop' / 'aod_fastdds'
IMAGE = 'sensor_msgs/msg/Image'

pytestmark = [
    pytest.mark.interop,
    pytest.mark.skipif(
        not os.access(FASTDDS, os.X_OK),
        reason=f'{FASTDDS.relative_to(REPO)} is not built: run bash .ci/interop_setup.sh',
    ),
]


class FastDdsProcess:
    """``aod_fastdds`` running in the background, its JSON lines collected as they come.

    :param args: arguments after the program name (mode first).
    :param domain: DDS domain; the process runs in LOCALHOST discovery like the tests' buses.
    """

    def __init__(self, args: list[str], domain: int) -> None:
        env = {**os.environ, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
        self.proc = subprocess.Popen(
            [str(FASTDDS), *args, '--domain', str(domain), '--localhost'],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.lines: list[dict[str, Any]] = []
        self._queue: queue.Queue[dict[str, Any] | None] = queue.Queue()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            if line.strip():
                record = json.loads(line)
                self.lines.append(record)
                self._queue.put(record)
        self._queue.put(None)

    def wait_for(self, event: str, timeout: float = 20.0) -> dict[str, Any]:
        """Block until a line with ``"event": event`` arrives.

        :raises AssertionError: when the process ends or the time runs out first.
        """
        deadline = time.monotonic() + timeout
        while (left := deadline - time.monotonic()) > 0:
            try:
                record = self._queue.get(timeout=left)
            except queue.Empty:
                break
            if record is None:
                break
            if record.get('event') == event:
                return record
        raise AssertionError(f'no {event!r} line from aod_fastdds; got {self.lines[-5:]}')

    def go(self) -> None:
        """Tell a ``--go-on-stdin`` publisher to start publishing."""
        assert self.proc.stdin is not None
        self.proc.stdin.write('go\n')
        self.proc.stdin.close()

    def samples(self) -> list[dict[str, Any]]:
        """Lines that describe a received sample (``topic``, ``type``, ``msg``)."""
        return [r for r in self.lines if 'msg' in r and 'event' not in r]

    def finish(self, timeout: float = 30.0) -> int:
        """Wait for the process to exit (killing it after ``timeout``) and return its status."""
        try:
            self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        self._reader.join(timeout=5)
        return self.proc.returncode

    def stderr(self) -> str:
        """What the process wrote to stderr (after :meth:`finish`)."""
        assert self.proc.stderr is not None
        return self.proc.stderr.read()


def fastdds_sub(domain: int, topics: list[str], count: int, timeout: float = 30) -> FastDdsProcess:
    """Start the Fast DDS subscriber and wait until its readers exist."""
    proc = FastDdsProcess(
        ['sub', '--topics', ','.join(topics), '--count', str(count), '--timeout', str(timeout)],
        domain,
    )
    proc.wait_for('ready')
    return proc


def fastdds_pub_view_request(domain: int, **fields: Any) -> FastDdsProcess:
    """Start the Fast DDS ViewRequest publisher (``scene``, ``index``, ``episode``, ``step``,
    ``count``, ``frame_id`` as keyword arguments; an empty string passes a bare flag)."""
    args = ['pub-view-request']
    for key, value in fields.items():
        args += [f'--{key.replace("_", "-")}'] + ([str(value)] if value != '' else [])
    return FastDdsProcess(args, domain)


@pytest.fixture
def bus() -> Iterator[dds.Bus]:
    domain = random.SystemRandom().randint(1, 200)
    with dds.Bus('interop_test', domain_id=domain, discovery_range='LOCALHOST') as b:
        yield b


def _expected_fields(msg: Any, typename: str) -> dict[str, Any]:
    expected = samples.summary(msg, typename)
    if typename == 'bilinear_aod_interfaces/msg/Detection':
        order = ('center_x', 'center_y', 'width', 'height', 'angle_deg')
        expected['boxes'] = [[box[k] for k in order] for box in expected['boxes']]
    return expected


def _same(got: Any, want: Any) -> bool:
    if isinstance(want, dict):
        return set(got) == set(want) and all(_same(got[k], want[k]) for k in want)
    if isinstance(want, list):
        return len(got) == len(want) and all(_same(g, w) for g, w in zip(got, want))
    if isinstance(want, float):
        return np.float32(got) == np.float32(want) or float(got) == want
    return got == want


def test_fastdds_receives_images_and_next_views_from_the_bus(bus: dds.Bus) -> None:
    sent = [
        samples.example_image(64, 64, seed=1),
        samples.example_image(640, 480, seed=2),
        samples.example_message('bilinear_aod_interfaces/msg/NextView', seed=3),
    ]
    sub = fastdds_sub(bus.domain_id, ['image', 'next_view'], count=len(sent))
    try:
        image_pub, next_view_pub = bus.publisher('image'), bus.publisher('next_view')
        assert image_pub.wait_for_subscribers(1, 20)
        assert next_view_pub.wait_for_subscribers(1, 20)
        for msg in sent[:2]:
            image_pub.publish(msg)
        next_view_pub.publish(sent[2])
        assert image_pub.flush(20) and next_view_pub.flush(20)
        sub.wait_for('done', timeout=30)
    finally:
        status = sub.finish()
    assert status == 0, sub.stderr()
    got = {r['topic']: [] for r in sub.samples()}
    for record in sub.samples():
        got[record['topic']].append(record)
    images = got['/aod/image']
    assert [(r['msg']['width'], r['msg']['height']) for r in images] == [(64, 64), (640, 480)]
    for record, msg in zip(images, sent[:2]):
        assert record['type'] == IMAGE
        assert record['msg']['data_size'] == msg.data.size
        assert record['msg']['data_crc32'] == zlib.crc32(msg.data.tobytes())
        assert _same(record['msg'], _expected_fields(msg, IMAGE))
    (next_view,) = got['/aod/next_view']
    assert _same(next_view['msg'], _expected_fields(sent[2], next_view['type']))


def test_fastdds_receives_every_topic_of_the_graph(bus: dds.Bus) -> None:
    names = [spec.name for spec in TOPICS]
    sub = fastdds_sub(bus.domain_id, names, count=len(names))
    sent = {}
    try:
        for spec in TOPICS:
            pub = bus.publisher(spec.name)
            assert pub.wait_for_subscribers(1, 20), spec.name
            msg = samples.example_message(spec.typename, seed=11)
            pub.publish(msg)
            assert pub.flush(20)
            sent[spec.ros_name] = (msg, spec.typename)
        sub.wait_for('done', timeout=30)
    finally:
        status = sub.finish()
    assert status == 0, sub.stderr()
    received = {r['topic']: r for r in sub.samples()}
    assert set(received) == set(sent)
    for name, (msg, typename) in sent.items():
        assert received[name]['type'] == typename
        assert _same(received[name]['msg'], _expected_fields(msg, typename)), name


def test_bus_receives_view_requests_from_fastdds(bus: dds.Bus) -> None:
    got: list[Any] = []
    sub = bus.subscribe('view_request', got.append)
    pub = fastdds_pub_view_request(
        bus.domain_id,
        scene='000007',
        index=42,
        episode='ep-9',
        step=3,
        count=3,
        frame_id='cam',
        go_on_stdin='',
    )
    try:
        # Both ends matched before the first sample: a volatile reader drops samples from a
        # writer it has not matched yet, however reliable the writer.
        pub.wait_for('matched', timeout=20)
        assert sub.wait_for_publishers(1, 20)
        pub.go()
        deadline = time.monotonic() + 20
        while len(got) < 3 and time.monotonic() < deadline:
            bus.spin_once(1.0)
        pub.wait_for('done', timeout=20)
    finally:
        status = pub.finish()
    assert status == 0, (pub.lines[-3:], pub.stderr())
    published = [r['msg'] for r in pub.lines if r.get('event') == 'published']
    assert [m.step for m in got] == [3, 4, 5]
    for msg, record in zip(got, published):
        assert (msg.scene_id, msg.index, msg.episode_id) == ('000007', 42, 'ep-9')
        assert msg.header.frame_id == 'cam'
        assert record['stamp'] == {
            'sec': msg.header.stamp.sec,
            'nanosec': msg.header.stamp.nanosec,
        }


# cyclonedds-python's own CLI (Debian's cyclonedds-tools has only ddsperf and idlc, no ddsls)
CYCLONEDDS_CLI = shutil.which('cyclonedds') or str(REPO / '.venv' / 'bin' / 'cyclonedds')
QUIET = ['--suppress-progress-bar', '--color', 'none']


@pytest.mark.skipif(not os.access(CYCLONEDDS_CLI, os.X_OK), reason='no cyclonedds CLI')
def test_cyclone_tools_see_our_topics_and_types(bus: dds.Bus, tmp_path: Path) -> None:
    bus.publisher('image')
    bus.publisher('next_view')
    config = tmp_path / 'cyclonedds.xml'
    config.write_text(dds.discovery_config(dds.DiscoveryRange.LOCALHOST), encoding='utf-8')
    env = {**os.environ, 'CYCLONEDDS_URI': config.as_uri()}
    out = subprocess.run(
        [CYCLONEDDS_CLI, 'ls', '--id', str(bus.domain_id), '--runtime', '3s', *QUIET],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    assert 'rt/aod/image' in out.stdout, out.stderr[-2000:]
    assert 'sensor_msgs::msg::dds_::Image_' in out.stdout
    assert 'bilinear_aod_interfaces::msg::dds_::NextView_' in out.stdout
    typeof = subprocess.run(
        [CYCLONEDDS_CLI, 'typeof', 'rt/aod/next_view', '--id', str(bus.domain_id), *QUIET],
        capture_output=True,
        text=True,
        env=env,
        timeout=60,
    )
    text = typeof.stdout
    assert 'struct NextView_' in text and 'sequence<float>' in text, typeof.stderr
    assert [f.name for f in types.wire_fields('bilinear_aod_interfaces/msg/NextView')] == [
        line.split()[-1].rstrip(';')
        for line in text.split('struct NextView_ {', 1)[1].split('}', 1)[0].strip().splitlines()
    ]
