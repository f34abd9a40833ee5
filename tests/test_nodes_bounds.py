"""Bounds on what the nodes accept, answers tied to their requests, recorder presence, floods.

The node logic driven by hand (no DDS): what the multi-process injector test
(``test_hostile.py``) checks over the wire, one behaviour at a time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from bilinear_aod.interfaces import messages as m
from bilinear_aod.interfaces.codec import encode
from bilinear_aod.nodes import (
    DetectorNode,
    DetectorParams,
    PolicyNode,
    PolicyParams,
    RecordingPorts,
    ViewpointServer,
    ViewpointServerParams,
    wire,
)
from bilinear_aod.nodes.guard import InputLimits, RateLimitedLog, clip, session_of
from bilinear_aod.scenes.dataset import Dataset
from bilinear_aod.scenes.source import BopSceneSource


class _Graph:
    """A policy with a real server and detector answering its requests by hand."""

    def __init__(self, tmp_path: Path, dataset: Dataset, source: BopSceneSource, **params: Any):
        self.ports = RecordingPorts()
        settings = {
            'behaviour': 'random',
            'start_delay_s': 0.0,
            'view_timeout_s': 2.0,
            'journal': str(tmp_path / 'journal.json'),
            'schedule': 'random',
            'episodes': 3,
            **params,
        }
        self.policy = PolicyNode(PolicyParams(**settings), self.ports, dataset)
        self.handlers = wire(self.policy, guard=False).handlers
        self.server_ports = RecordingPorts()
        self.server = ViewpointServer(ViewpointServerParams(), self.server_ports, source=source)
        self.detector_ports = RecordingPorts()
        self.detector = DetectorNode(DetectorParams(), self.detector_ports, source=source)

    def requests(self) -> list[Any]:
        return [msg for topic, msg in self.ports.take() if topic in ('view_request', 'next_view')]

    def serve(self, request: Any) -> tuple[Any, Any, Any]:
        """The image, viewpoint and detection the server and detector give for a request."""
        if hasattr(request, 'requested_index'):
            self.server.on_next_view(request)
        else:
            self.server.on_view_request(request)
        self.server.flush()
        (image,), (vp,) = self.server_ports.take('image'), self.server_ports.take('viewpoint')
        self.detector.on_image(image)
        self.detector.on_viewpoint(vp)
        (det,) = self.detector_ports.take('detection')
        return image, vp, det

    def deliver(self, topic: str, msg: Any) -> None:
        self.handlers[topic](msg)


def _start(g: _Graph) -> Any:
    g.policy.tick()
    sent = g.ports.take()
    assert sent[0][0] == 'episode' and sent[0][1].event == m.START
    return sent[1][1]


def test_a_payload_over_the_bound_is_refused_before_decoding_and_counted(
    tmp_path: Path, dataset: Dataset, source: BopSceneSource
) -> None:
    g = _Graph(tmp_path, dataset, source, max_image_bytes=64 * 64 * 3)
    image, _, _ = g.serve(_start(g))
    size = len(encode(image, 'sensor_msgs/msg/Image'))
    assert g.policy.accepts_payload('image', size)
    limit = g.policy.checks.payload_limit('image')
    assert 64 * 64 * 3 < limit < 64 * 64 * 3 + 8192  # the data and the header's strings
    assert not g.policy.accepts_payload('image', limit + 1)
    assert not g.policy.accepts_payload('viewpoint', 65537)
    assert g.policy.summary()['rejected'] == {'message too large': 2}
    (line,) = g.ports.logged('warning')
    assert 'on viewpoint' not in line and 'at most one line a second' in line


def test_a_malformed_image_for_the_awaited_step_is_dropped_and_the_retry_succeeds(
    tmp_path: Path, dataset: Dataset, source: BopSceneSource
) -> None:
    g = _Graph(tmp_path, dataset, source)
    request = _start(g)
    image, vp, det = g.serve(request)
    bad = m.image(m.image_array(image)[:10].copy(), m.stamp_ns(image))
    bad.data = bad.data[:100]  # a 100-byte image with the awaited stamp, 10 x 64 px
    g.deliver('viewpoint', vp)
    g.deliver('image', bad)  # the real image of this try is lost
    g.deliver('detection', det)
    assert not g.requests()
    assert g.policy.summary()['rejected'] == {'malformed image': 1}
    assert 'do not fit' in g.ports.logged('warning')[0]
    g.ports.time_s = 2.5
    g.policy.tick()
    (again,) = g.requests()
    assert (again.step, again.index) == (0, request.index)
    for topic, msg in zip(('image', 'viewpoint', 'detection'), g.serve(again)):
        g.deliver(topic, msg)
    (nxt,) = g.requests()
    assert nxt.step == 1 and g.policy.results == []


def test_a_detection_that_answers_no_received_view_is_not_taken(
    tmp_path: Path, dataset: Dataset, source: BopSceneSource
) -> None:
    g = _Graph(tmp_path, dataset, source, n_targets=1)
    request = _start(g)
    image, vp, det = g.serve(request)
    forged = m.detection(
        m.stamp_ns(vp) + 1,
        episode_id=request.episode_id,
        step=0,
        scene_id=request.scene_id,
        view_index=request.index,
        object_ids=[t for t in g.policy.schedule[0].targets],
        scores=[1.0] * len(g.policy.schedule[0].targets),
        identified=[True] * len(g.policy.schedule[0].targets),
        boxes=[[0.0] * 5] * len(g.policy.schedule[0].targets),
        threshold=0.9,
    )
    g.deliver('detection', forged)
    g.deliver('image', image)
    g.deliver('viewpoint', vp)
    assert not g.requests()  # the forged one completes nothing
    g.deliver('detection', det)
    sent = g.ports.take()
    assert sent, 'the real detection completes the step'
    # the forged one answered a view of this step that never came: counted once
    assert g.policy.summary()['rejected'] == {'detection that answers no view of this policy': 1}


def test_strings_over_the_bound_are_dropped_and_clipped_in_the_log(
    tmp_path: Path, dataset: Dataset, source: BopSceneSource
) -> None:
    ports = RecordingPorts()
    server = ViewpointServer(ViewpointServerParams(max_string_length=64), ports, source=source)
    handle = wire(server, guard=False).handlers['view_request']
    for _ in range(50):
        handle(m.view_request(1, episode_id='x-1', step=0, scene_id='s' * 1_000_000, index=0))
    server.flush()
    assert not ports.sent and server.checks.rejected == {'string too long': 50}
    (line,) = ports.logged('warning')
    assert len(line) < 400 and '1000000 characters' in line
    ports.time_s = 1.5
    server.tick()
    assert ports.logged('warning')[1] == '49 more rejected: string too long'


def test_the_server_serves_one_request_per_session_in_turn_and_counts_what_it_drops(
    source: BopSceneSource,
) -> None:
    ports = RecordingPorts()
    server = ViewpointServer(ViewpointServerParams(max_queued=100), ports, source=source)
    for k in range(150):
        server.on_view_request(
            m.view_request(1, episode_id=f'flood-{k}', step=0, scene_id='000001', index=k % 126)
        )
    server.on_view_request(
        m.view_request(1, episode_id='mine-1', step=0, scene_id='000001', index=3)
    )
    assert server.queued == 100 and server.dropped == 51
    server.flush()
    served = [vp.episode_id for vp in ports.take('viewpoint')]
    assert len(served) == 100 and served.index('mine-1') <= 1
    assert server.checks.rejected == {'request dropped unserved': 51}


def test_require_recorder_waits_pauses_and_runs_the_interrupted_episode_again(
    tmp_path: Path, dataset: Dataset, source: BopSceneSource
) -> None:
    g = _Graph(tmp_path, dataset, source, require_recorder=True)
    g.ports.matches[('pub', 'episode')] = 0
    g.policy.tick()
    g.ports.time_s = 31.0  # past startup_timeout_s: the start-up wait gives up, the pause not
    g.policy.tick()
    g.policy.tick()
    assert not g.ports.sent and 'pausing' in g.ports.logged('warning')[-1]
    g.ports.matches[('pub', 'episode')] = 1
    g.policy.tick()
    request = _start(g)
    first = g.policy.running_episode
    for topic, msg in zip(('image', 'viewpoint', 'detection'), g.serve(request)):
        g.deliver(topic, msg)
    g.ports.take()
    g.ports.matches[('pub', 'episode')] = 0  # the recorder is gone mid-episode
    g.policy.tick()
    ((_, aborted),) = g.ports.take()
    assert aborted.event == m.ABORTED and aborted.episode_id == first
    assert g.policy.results[0].outcome == 'aborted'
    g.ports.time_s = 60.0
    g.policy.tick()
    assert not g.ports.sent
    g.ports.matches[('pub', 'episode')] = 1
    g.policy.tick()
    again = _start(g)
    assert g.policy.running_episode != first
    assert (again.scene_id, again.index) == (request.scene_id, request.index)
    summary = g.policy.summary()
    assert summary['recorder_pauses'] == 2 and summary['paused_s'] > 0


def test_the_helpers() -> None:
    assert session_of('1a2b3c4d-00012') == '1a2b3c4d' and session_of('') == ''
    assert clip('abc') == "'abc'" and clip('x' * 100, 5) == "'xxxxx'... (100 characters)"
    with pytest.raises(ValueError, match='max_image_width'):
        InputLimits(max_image_width=0)
    ports = RecordingPorts()
    log = RateLimitedLog(ports.log, lambda: ports.time_s)
    assert log.warning('a', 'one') and not log.warning('a', 'two') and log.warning('b', 'other')
    ports.time_s = 1.0
    assert log.warning('a', 'three')
    assert ports.logged('warning')[-1].startswith('three (and 1 more')


def test_bag_info_counts_another_sessions_episodes_apart(
    tmp_path: Path, dataset: Dataset, source: BopSceneSource
) -> None:
    from bilinear_aod.cli.bag import bag_info
    from bilinear_aod.graph.local import LocalGraph
    from bilinear_aod.nodes import EpisodeRecorder, RecorderParams

    graph = LocalGraph()
    graph.add(lambda p: ViewpointServer(ViewpointServerParams(), p, source=source))
    graph.add(lambda p: DetectorNode(DetectorParams(), p, source=source))
    rec = graph.add(lambda p: EpisodeRecorder(RecorderParams(output=str(tmp_path / 'bag')), p))
    settings = {
        'behaviour': 'random',
        'schedule': 'random',
        'episodes': 2,
        'start_delay_s': 0.0,
        'journal': str(tmp_path / 'journal.json'),
    }
    policy = graph.add(lambda p: PolicyNode(PolicyParams(**settings), p, dataset))
    assert isinstance(policy, PolicyNode)
    graph.run(until=lambda: policy.finished)
    forger = graph.ports('forger')
    for event in (m.START, m.END):  # a fake episode under the policy's name
        forger.publish(
            'episode',
            m.episode_event(1, event, episode_id='f00d-00001', policy='random', success=True),
        )
    graph.run()
    rec.close()
    info = bag_info(tmp_path / 'bag')
    sessions = {s['session']: s for s in info['sessions']}
    assert set(sessions) == {policy.session, 'f00d'}
    assert sessions[policy.session]['episodes'] == 2 and sessions['f00d']['episodes'] == 1


def test_recorder_confirmations_wait_for_both_the_episode_count_and_the_period() -> None:
    from bilinear_aod.nodes.recorder_presence import RecorderPresence

    ports = RecordingPorts()
    asked: list[float] = []
    ports.acked = lambda topic, timeout_s: asked.append(ports.time_s) is None
    watch = RecorderPresence(
        ports, required=True, ack_timeout_s=1.0, confirm_every=3, confirm_period_s=5.0
    )
    for _ in range(9):  # fast episodes: the count is reached long before the period
        ports.time_s += 0.25
        assert watch.episode_finished(last=False)
    assert asked == [] and watch.unconfirmed == 9
    ports.time_s += 3.0  # 5 s after the first episode's end
    assert watch.episode_finished(last=False)
    assert asked == [ports.time_s] and watch.unconfirmed == 0 and watch.confirmations == 1
    for _ in range(2):  # slow episodes: the period passes, the count decides
        ports.time_s += 10.0
        watch.episode_finished(last=False)
    assert len(asked) == 1 and watch.unconfirmed == 2
    ports.time_s += 10.0
    watch.episode_finished(last=False)
    assert len(asked) == 2
    watch.episode_finished(last=True)  # the last one of the schedule is always confirmed
    assert len(asked) == 3 and watch.confirmations == 3
    # a recorder that does not acknowledge: the unconfirmed episodes are reported
    ports.acked = lambda topic, timeout_s: False
    for _ in range(3):
        ports.time_s += 10.0
        ok = watch.episode_finished(last=False)
    assert not ok and watch.pause() == 3
    with pytest.raises(ValueError, match='recorder_confirm_period_s'):
        PolicyParams(recorder_confirm_period_s=-1.0)
