"""The recorder never loses a message silently: what it does not write is counted, logged
(rate-limited) and in the bag, where ``bag check`` and ``bag info`` report it."""

from __future__ import annotations

import json
from pathlib import Path
import threading
from typing import Any

from _hostile import poisoned_event
import numpy as np
import pytest

from bilinear_aod.cli import main
from bilinear_aod.episodes import BagDamageWarning, BagReader, check_bag
from bilinear_aod.interfaces import messages as m
from bilinear_aod.interfaces.codec import encode
from bilinear_aod.nodes import RecordingPorts
from bilinear_aod.nodes.guard import RateLimitedLog
from bilinear_aod.nodes.recorder import EpisodeRecorder, RecorderParams


class GatedRecorder(EpisodeRecorder):
    """A recorder whose writer blocks on its first message until released (the slow disk)."""

    def __init__(self, params: RecorderParams, ports: RecordingPorts) -> None:
        self.entered = threading.Event()
        self.release = threading.Event()
        super().__init__(params, ports)

    def _store(self, item: Any) -> None:
        self.entered.set()
        self.release.wait()
        super()._store(item)


def image_payload(stamp: int) -> bytes:
    msg = m.image(np.full((8, 8, 3), stamp % 256, np.uint8), stamp)
    return encode(msg, msg.__msgtype__)


def bag_images(path: Path) -> int:
    with BagReader(path) as reader:
        return sum(1 for x in reader.messages(['/aod/image'], raw=True))


@pytest.mark.parametrize('queue', [5, 10_000])
def test_a_burst_is_either_recorded_or_its_loss_counted_in_the_bag(
    tmp_path: Path, queue: int
) -> None:
    ports = RecordingPorts()
    rec = GatedRecorder(RecorderParams(output=str(tmp_path / 'bag'), queue_messages=queue), ports)
    on_image = rec.subscriptions()['image']
    on_image(image_payload(0))
    assert rec.entered.wait(30)  # the writer holds the first message: the rest must queue
    burst = 40
    for i in range(1, burst + 1):
        on_image(image_payload(i))
    rec.release.set()
    rec.close()
    status = rec.status
    lost = status.losses[('queue_overflow', '/aod/image')]
    assert lost == (burst - queue if queue < burst else 0)
    assert status.received == burst + 1 == status.written + status.lost
    assert bag_images(tmp_path / 'bag') == status.written
    with BagReader(tmp_path / 'bag') as reader:
        assert reader.recorder_status() == status
    report = check_bag(tmp_path / 'bag')
    losses = [p for p in report.errors if p.kind == 'loss']
    assert report.ok == (lost == 0)
    assert [f'{lost} messages on /aod/image' in p.text for p in losses] == [True] * (lost > 0)


def test_a_queue_overflow_is_logged_once_per_second_with_the_count(tmp_path: Path) -> None:
    ports = RecordingPorts()
    rec = GatedRecorder(RecorderParams(output=str(tmp_path / 'bag'), queue_messages=2), ports)
    on_image = rec.subscriptions()['image']
    on_image(image_payload(0))
    assert rec.entered.wait(30)
    for i in range(1, 13):  # 2 queue, 10 overflow
        on_image(image_payload(i))
    lines = [t for t in ports.logged('warning') if 'queue_overflow' in t]
    assert len(lines) == 1 and '/aod/image' in lines[0]
    ports.time_s += 1.5
    on_image(image_payload(99))
    lines = [t for t in ports.logged('warning') if 'queue_overflow' in t]
    assert len(lines) == 2 and '(and 9 more of this kind held back' in lines[1]
    rec.release.set()
    rec.close()
    assert rec.status.losses[('queue_overflow', '/aod/image')] == 11
    assert 'did not record 11' in ports.logged('info')[-1]


def test_the_recorder_refuses_a_message_that_does_not_decode(tmp_path: Path) -> None:
    ports = RecordingPorts()
    rec = EpisodeRecorder(RecorderParams(output=str(tmp_path / 'bag')), ports)
    handlers = rec.subscriptions()
    start = m.episode_event(1, m.START, episode_id='e1', scene_id='000001', target_ids=[3])
    handlers['episode'](poisoned_event(2))
    handlers['episode'](encode(start, m.EPISODE_EVENT))
    rec.close()
    assert rec.open_episodes == {'e1'}  # the good one after it was bookkept
    assert rec.status.losses == {('undecodable', '/aod/episode'): 1}
    (line,) = [t for t in ports.logged('warning') if 'undecodable' in t]
    assert '/aod/episode' in line and 'log time' in line and 'utf-8' in line.lower()
    report = check_bag(tmp_path / 'bag')
    assert not [p for p in report.all_problems if p.kind == 'decode']
    assert [p.kind for p in report.errors] == ['loss']
    with BagReader(tmp_path / 'bag') as reader:
        assert [x.msg.episode_id for x in reader.messages()] == ['e1']


def test_transport_losses_are_counted_under_the_bag_topic(tmp_path: Path, capsys) -> None:
    ports = RecordingPorts(namespace='/robot1')
    rec = EpisodeRecorder(RecorderParams(output=str(tmp_path / 'bag'), queue_messages=0), ports)
    rec.on_transport_loss('image', 'sample_lost', 3)
    rec.on_transport_loss('detection', 'sample_rejected', 2)
    rec.on_transport_loss('image', 'sample_lost', 0)
    ports.time_s += 5
    rec.tick()  # without a writer thread the tick writes the counts
    # a recorder killed now leaves them in the bag: the record is outside any chunk
    with pytest.warns(BagDamageWarning, match='not finished'), BagReader(tmp_path / 'bag') as r:
        running = r.recorder_status()
    assert running is not None and not running.final
    assert running.losses == {
        ('sample_lost', '/robot1/image'): 3,
        ('sample_rejected', '/robot1/detection'): 2,
    }
    rec.close()
    assert main(['bag', 'info', str(tmp_path / 'bag'), '--json']) == 0
    info = json.loads(capsys.readouterr().out)
    assert info['recorder']['final'] and info['recorder']['lost'] == 5
    assert main(['bag', 'check', str(tmp_path / 'bag')]) == 1
    text = capsys.readouterr().out
    assert '3 messages on /robot1/image' in text and 'sample_lost' in text
    meta = (tmp_path / 'bag' / 'metadata.yaml').read_text()
    assert 'bilinear_aod.recorder_status.loss.sample_lost./robot1/image' in meta


def test_rate_limited_log_keeps_keys_apart() -> None:
    ports = RecordingPorts()
    log = RateLimitedLog(ports.log, ports.monotonic, period_s=1.0)
    assert log.warning('a', 'a happened')
    assert log.warning('b', 'b happened')
    assert not log.warning('a', 'a happened', count=4)  # held back with its count
    ports.time_s = 1.0
    assert log.warning('a', 'a happened')
    assert ports.logged('warning')[-1] == (
        'a happened (and 4 more of this kind held back since the last line)'
    )


def test_impossible_queue_settings_are_refused() -> None:
    with pytest.raises(ValueError, match='queue_messages'):
        RecorderParams(queue_messages=-1)
    with pytest.raises(ValueError, match='queue_bytes'):
        RecorderParams(queue_bytes=0)


def test_over_dds_a_burst_and_a_poisoned_event_are_recorded_or_counted(tmp_path: Path) -> None:
    from conftest import private_domain

    from bilinear_aod.graph import dds
    from bilinear_aod.graph.runner import NodeRun, node_class, node_params

    cls = node_class('recorder')
    params = node_params(cls, values={'output': str(tmp_path / 'bag')})
    domain = private_domain()
    with (
        dds.Bus('episode_recorder', domain_id=domain, discovery_range='LOCALHOST') as bus,
        dds.Bus('injector', domain_id=domain, discovery_range='LOCALHOST') as peer,
    ):
        run = NodeRun(cls, params, bus)
        thread = threading.Thread(target=run.spin)
        thread.start()
        try:
            images, events = peer.publisher('image'), peer.publisher('episode')
            assert images.wait_for_subscribers(1, 30) and events.wait_for_subscribers(1, 30)
            for i in range(40):  # the burst: KEEP_LAST 10 and one thread lost 30
                images.publish_raw(image_payload(i))
            events.publish_raw(poisoned_event(1))
            assert images.flush(30) and events.flush(30)  # in the recorder's reader caches
            assert run.subscriptions['image'].loss_counts() == {
                'sample_lost': 0,
                'sample_rejected': 0,
            }
        finally:
            run.stop()
            thread.join(30)
            run.close()
    rec = run.node
    assert isinstance(rec, EpisodeRecorder)
    status = rec.status
    assert status.received == 41 == status.written + status.lost
    assert status.losses[('undecodable', '/aod/episode')] == 1
    assert bag_images(tmp_path / 'bag') == 40 - status.losses[('queue_overflow', '/aod/image')]
