"""Node logic driven by messages, no DDS: parameters, viewpoint server, detector, recorder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bilinear_aod.detection import DetectorStub
from bilinear_aod.episodes import BagReader, check_bag
from bilinear_aod.episodes.scene_bag import BagSceneSource, write_scene_bag
from bilinear_aod.interfaces import TOPICS, typestore
from bilinear_aod.interfaces import messages as m
from bilinear_aod.interfaces.codec import encode
from bilinear_aod.nodes import (
    NODES,
    DetectorNode,
    DetectorParams,
    EpisodeRecorder,
    ParamError,
    PolicyParams,
    RecorderParams,
    RecordingPorts,
    ViewpointServer,
    ViewpointServerParams,
    build_params,
    load_params_file,
    node_key_regex,
    param_specs,
    parse_assignments,
)
from bilinear_aod.scenes.source import BopSceneSource

T = typestore().types


@pytest.fixture(scope='module')
def source(synth_root: Path) -> BopSceneSource:
    return BopSceneSource(synth_root)


# ---- parameters ----------------------------------------------------------------------------


@pytest.mark.parametrize('cls', [c.PARAMS for c in NODES.values()], ids=lambda c: c.__name__)
def test_every_parameter_is_a_ros_scalar_with_a_default_and_a_description(cls: type) -> None:
    specs = param_specs(cls)
    assert specs
    for spec in specs:
        assert spec.type in (bool, int, float, str)
        assert isinstance(spec.default, spec.type)
        assert len(spec.description) > 10, spec.name


def test_parameters_are_type_checked_and_unknown_keys_named() -> None:
    params = build_params(PolicyParams, {'behaviour': 'oracle', 'episodes': 3, 'epsilon': 0})
    assert params.episodes == 3 and params.epsilon == 0.0 and isinstance(params.epsilon, float)
    with pytest.raises(ParamError, match='unknown parameter episdoes; known: behaviour'):
        build_params(PolicyParams, {'episdoes': 3})
    with pytest.raises(ParamError, match="'episodes' must be a int, got '3'"):
        build_params(PolicyParams, {'episodes': '3'})
    with pytest.raises(ParamError, match='quote it in YAML'):
        build_params(PolicyParams, {'scenes': 1})
    with pytest.raises(ParamError, match='exit_when_done'):
        build_params(PolicyParams, {'exit_when_done': 1})
    with pytest.raises(ParamError, match='schedule random needs episodes'):
        build_params(PolicyParams, {'schedule': 'random'})


def test_assignments_are_yaml_typed_except_strings() -> None:
    values = parse_assignments(
        PolicyParams,
        ['scenes=000001,000002', 'episodes=4', 'epsilon:=0.25', 'exit_when_done=true'],
    )
    assert values == {
        'scenes': '000001,000002',
        'episodes': 4,
        'epsilon': 0.25,
        'exit_when_done': True,
    }
    with pytest.raises(ParamError, match='expected key=value'):
        parse_assignments(PolicyParams, ['episodes'])
    with pytest.raises(ParamError, match="unknown parameter 'nope'"):
        parse_assignments(PolicyParams, ['nope=1'])


def test_parameter_files_in_the_ros2_layout(tmp_path: Path) -> None:
    path = tmp_path / 'aod.yaml'
    path.write_text(
        '/**:\n  ros__parameters:\n    data: /d\n'
        '/**/policy:\n  ros__parameters:\n    behaviour: oracle\n    episodes: 2\n'
        '/aod/policy:\n  ros__parameters:\n    episodes: 5\n'
        '/**/detector_stub:\n  ros__parameters:\n    threshold: 0.8\n'
    )
    assert load_params_file(path, 'policy') == {'data': '/d', 'behaviour': 'oracle', 'episodes': 5}
    assert load_params_file(path, 'detector_stub') == {'data': '/d', 'threshold': 0.8}
    assert load_params_file(path, 'policy', namespace='/other') == {
        'data': '/d',
        'behaviour': 'oracle',
        'episodes': 2,
    }
    path.write_text('policy:\n  behaviour: oracle\n')
    with pytest.raises(ParamError, match='ros__parameters'):
        load_params_file(path, 'policy')


@pytest.mark.parametrize(
    ('key', 'fqn', 'matches'),
    [
        # A bare name gets a leading slash and must match the whole name: /policy only.
        ('policy', '/policy', True),
        ('policy', '/aod/policy', False),
        ('/aod/policy', '/aod/policy', True),
        ('aod/policy', '/aod/policy', True),
        ('/aod/policy', '/robot1/aod/policy', False),
        # /* is one namespace token, /** any number of them, none included.
        ('/*/policy', '/aod/policy', True),
        ('/*/policy', '/policy', False),
        ('/*/policy', '/robot1/aod/policy', False),
        ('/**/policy', '/policy', True),
        ('/**/policy', '/aod/policy', True),
        ('/**/policy', '/robot1/aod/policy', True),
        ('/**/policy', '/aod/policy_2', False),
        ('/**', '/aod/detector_stub', True),
        ('/aod/*', '/aod/recorder', True),
        ('/aod/*', '/aod/sub/recorder', False),
    ],
)
def test_node_keys_follow_rclcpps_matching_rules(key: str, fqn: str, matches: bool) -> None:
    assert bool(node_key_regex(key).fullmatch(fqn)) is matches


def test_nested_namespace_keys_and_parameter_names(tmp_path: Path) -> None:
    path = tmp_path / 'nested.yaml'
    # rcl's parser joins nested keys above ros__parameters with '/': aod/policy.
    path.write_text(
        'aod:\n  policy:\n    ros__parameters:\n      episodes: 3\n'
        'robot1:\n  aod:\n    policy:\n      ros__parameters:\n        episodes: 4\n'
    )
    assert load_params_file(path, 'policy') == {'episodes': 3}
    assert load_params_file(path, 'policy', namespace='/robot1/aod') == {'episodes': 4}
    assert load_params_file(path, 'policy', namespace='/') == {}
    path.write_text('/**/policy:\n  ros__parameters:\n    a:\n      b: 1\n')
    # Nested parameter mappings are dotted names, which the node then refuses as unknown.
    values = load_params_file(path, 'policy')
    assert values == {'a.b': 1}
    with pytest.raises(ParamError, match='a.b'):
        build_params(PolicyParams, values, 'policy')


# ---- viewpoint server ----------------------------------------------------------------------


def _server(source: BopSceneSource) -> tuple[ViewpointServer, RecordingPorts]:
    ports = RecordingPorts()
    return ViewpointServer(ViewpointServerParams(), ports, source=source), ports


def test_server_serves_a_view_request_as_image_and_viewpoint_with_one_stamp(
    source: BopSceneSource,
) -> None:
    server, ports = _server(source)
    scene = source.scene('000001')
    server.on_view_request(m.view_request(5, episode_id='e1', step=0, scene_id='000001', index=40))
    server.flush()  # served once the transport handed over what waited
    (image,), (vp,) = ports.take('image'), ports.take('viewpoint')
    assert not ports.sent
    assert m.stamp_ns(image) == m.stamp_ns(vp)
    assert (image.encoding, image.height, image.width) == ('rgb8', 64, 64)
    np.testing.assert_array_equal(m.image_array(image), scene.image(40))
    view = scene.view(40)
    assert (vp.episode_id, vp.step, vp.scene_id, vp.index, vp.image_id) == (
        'e1',
        0,
        '000001',
        40,
        view.image_id,
    )
    assert (vp.elevation_deg, vp.azimuth_deg) == pytest.approx(
        (view.elevation_deg, view.azimuth_deg)
    )


def test_server_serves_the_requested_index_of_a_next_view_with_unique_stamps(
    source: BopSceneSource,
) -> None:
    server, ports = _server(source)
    ports.clock_ns = 10**18
    ports.now_ns = lambda: 10**18  # a stalled clock must not repeat a stamp
    for step, index in ((1, 7), (2, 8)):
        server.on_next_view(
            m.next_view(
                0,
                episode_id='e',
                step=step,
                scene_id='000002',
                current_index=index - 1,
                action_id=4,
                direction=1,
                step_size=1,
                requested_index=index,
            )
        )
        server.flush()  # served once the transport handed over what waited
    vps = ports.take('viewpoint')
    assert [(v.step, v.index) for v in vps] == [(1, 7), (2, 8)]
    stamps = [m.stamp_ns(v) for v in vps]
    assert stamps[0] < stamps[1]
    assert [m.stamp_ns(i) for i in ports.take('image')] == stamps


@pytest.mark.parametrize(
    ('scene', 'index', 'reason'),
    [('999999', 3, 'unknown scene'), ('000001', 126, 'outside 0..125'), ('000001', 500, '')],
)
def test_server_answers_bad_requests_with_an_error_event_and_no_image(
    source: BopSceneSource, scene: str, index: int, reason: str
) -> None:
    server, ports = _server(source)
    server.on_view_request(m.view_request(1, episode_id='e9', step=3, scene_id=scene, index=index))
    server.flush()  # served once the transport handed over what waited
    assert not ports.take('image') and not ports.take('viewpoint')
    (event,) = ports.take('episode')
    assert (event.event, event.episode_id, event.step, event.scene_id) == (m.ERROR, 'e9', 3, scene)
    assert reason in event.message
    assert ports.logged('error') and server.rejected == 1
    server.on_view_request(m.view_request(1, episode_id='e9', step=3, scene_id='000001', index=0))
    server.flush()  # served once the transport handed over what waited
    assert len(ports.take('image')) == 1  # it carries on


def test_server_answers_a_malformed_request_without_crashing(source: BopSceneSource) -> None:
    server, ports = _server(source)
    server.on_view_request(object())
    server.flush()  # served once the transport handed over what waited
    (event,) = ports.take('episode')
    assert event.event == m.ERROR and 'malformed request' in event.message
    assert not ports.take('image')


def test_a_scene_bag_replays_the_same_views(source: BopSceneSource, tmp_path: Path) -> None:
    assert write_scene_bag(source, tmp_path / 'scenes', ['000002']) == 126
    replay = BagSceneSource(tmp_path / 'scenes')
    assert replay.scene_ids() == ['000002'] and replay.n_views('000002') == 126
    for index in (0, 77, 125):
        a, b = source.view('000002', index), replay.view('000002', index)
        np.testing.assert_array_equal(a.image, b.image)
        assert (a.elevation_deg, a.image_id) == pytest.approx((b.elevation_deg, b.image_id))
    server = ViewpointServer(
        ViewpointServerParams(source='bag', scene_bag=str(tmp_path / 'scenes')), RecordingPorts()
    )
    assert server.source.scene_ids() == ['000002']
    with pytest.raises(ValueError, match='scene_bag'):
        ViewpointServerParams(source='bag')


# ---- detector ------------------------------------------------------------------------------


@pytest.mark.parametrize('image_first', [True, False])
def test_detector_scores_every_annotated_object_of_a_served_view(
    source: BopSceneSource, image_first: bool
) -> None:
    server, served = _server(source)
    ports = RecordingPorts()
    detector = DetectorNode(DetectorParams(), ports, source=source)
    server.on_view_request(m.view_request(1, episode_id='e', step=2, scene_id='000001', index=60))
    server.flush()  # served once the transport handed over what waited
    image, vp = served.take('image')[0], served.take('viewpoint')[0]
    for msg in (image, vp) if image_first else (vp, image):
        (detector.on_image if msg is image else detector.on_viewpoint)(msg)
    (det,) = ports.take('detection')
    truth = DetectorStub().detect(source.scene('000001'), 60)
    assert m.stamp_ns(det) == m.stamp_ns(vp)
    assert (det.episode_id, det.step, det.scene_id, det.view_index) == ('e', 2, '000001', 60)
    assert list(det.object_ids) == [d.obj_id for d in truth]
    np.testing.assert_allclose(det.scores, [d.score for d in truth], rtol=1e-6, atol=1e-6)
    assert list(det.identified) == [d.identified for d in truth]
    boxes = [m.box_tuple(b) for b in det.boxes]
    np.testing.assert_allclose(boxes, [d.box for d in truth], rtol=1e-5, atol=1e-4)
    assert det.threshold == pytest.approx(0.9)


def test_detector_logs_views_of_scenes_it_does_not_know(source: BopSceneSource) -> None:
    ports = RecordingPorts()
    detector = DetectorNode(DetectorParams(max_pending=2), ports, source=source)
    vp = m.viewpoint(
        9,
        episode_id='e',
        step=0,
        scene_id='424242',
        index=1,
        elevation_deg=15,
        azimuth_deg=0,
        image_id=1,
    )
    detector.on_viewpoint(vp)
    detector.on_image(m.image(np.zeros((4, 4, 3), np.uint8), 9))
    assert not ports.take('detection') and detector.dropped == 1
    assert 'unknown scene' in ports.logged('error')[0]
    for stamp in range(3):  # unmatched images are bounded
        detector.on_image(m.image(np.zeros((4, 4, 3), np.uint8), 100 + stamp))
    assert detector.dropped == 2


# ---- recorder ------------------------------------------------------------------------------


def test_recorder_writes_payloads_as_received_and_flushes_after_each_episode(
    tmp_path: Path,
) -> None:
    ports = RecordingPorts()
    rec = EpisodeRecorder(RecorderParams(output=str(tmp_path / 'bag')), ports)
    handlers = rec.subscriptions()
    assert set(handlers) == {t.name for t in TOPICS}
    start = m.episode_event(1, m.START, episode_id='e1', scene_id='000001', target_ids=[3])
    vp = m.viewpoint(
        2,
        episode_id='e1',
        step=0,
        scene_id='000001',
        index=4,
        elevation_deg=15,
        azimuth_deg=80,
        image_id=16,
    )
    payloads = [
        ('episode', encode(start, start.__msgtype__)),
        ('viewpoint', encode(vp, vp.__msgtype__)),
    ]
    for topic, payload in payloads:
        handlers[topic](payload)
    rec.drain()  # the writer thread has written what was queued
    assert rec.open_episodes == {'e1'}
    size = (tmp_path / 'bag' / 'bag_0.mcap').stat().st_size
    end = m.episode_event(3, m.END, episode_id='e1', success=True, path_length=0)
    handlers['episode'](encode(end, end.__msgtype__))
    rec.drain()
    assert rec.open_episodes == set()
    assert (tmp_path / 'bag' / 'bag_0.mcap').stat().st_size > size + 100  # the chunk is out
    rec.close()
    rec.close()
    report = check_bag(tmp_path / 'bag')
    # the file is intact; the hand-made episode has no detection, which the check names
    assert [p.kind for p in report.errors] == ['protocol'] and report.incomplete == ['e1']
    assert report.recorder is not None and report.recorder.written == 3
    with BagReader(tmp_path / 'bag') as reader:
        got = [(x.topic, x.data) for x in reader.messages(raw=True)]
    assert got == [
        ('/aod/episode', payloads[0][1]),
        ('/aod/viewpoint', payloads[1][1]),
        ('/aod/episode', encode(end, end.__msgtype__)),
    ]


def test_recorder_records_only_the_topics_asked_for(tmp_path: Path) -> None:
    rec = EpisodeRecorder(
        RecorderParams(output=str(tmp_path / 'b'), topics='episode,/aod/next_view'),
        RecordingPorts(),
    )
    assert set(rec.subscriptions()) == {'episode', 'next_view'}
    rec.close()
    with pytest.raises(ValueError, match='not in the graph'):
        RecorderParams(topics='image,camera')


def test_docs_list_every_parameter_with_its_type_and_default() -> None:
    text = (Path(__file__).resolve().parents[1] / 'docs' / 'nodes.md').read_text()
    for cls in NODES.values():
        for spec in param_specs(cls.PARAMS):
            row = f'| `{spec.name}` | {spec.type.__name__} | `{spec.default!r}` |'
            assert row in text, f'docs/nodes.md lacks {cls.NAME}: {row}'


def _salvaged_topics(bag: Path, out: Path) -> list[str]:
    """The topics of what a salvage of a bag still being written reads, in order."""
    import shutil

    from bilinear_aod.episodes import salvage_bag

    shutil.rmtree(out, ignore_errors=True)
    salvage_bag(bag, out)
    with BagReader(out) as reader:
        return [x.topic.rsplit('/', 1)[-1] for x in reader.messages(raw=True)]


@pytest.mark.parametrize('threaded', [True, False])
def test_what_arrives_after_its_episodes_end_reaches_the_disk_once_the_recorder_idles(
    tmp_path: Path, threaded: bool
) -> None:
    """The last detection of an episode, resent after a loss, can arrive after the END (from
    another writer): the chunk it is in closes after flush_idle_s without a message, so a
    recorder killed later still leaves it on disk."""
    import time

    ports = RecordingPorts()
    params = RecorderParams(
        output=str(tmp_path / 'bag'), queue_messages=100 if threaded else 0, flush_idle_s=0.5
    )
    rec = EpisodeRecorder(params, ports)
    handlers = rec.subscriptions()
    events = [
        m.episode_event(1, m.START, episode_id='e1', scene_id='000001', target_ids=[3]),
        m.episode_event(3, m.END, episode_id='e1', scene_id='000001', target_ids=[3]),
    ]
    late = m.detection(
        2, episode_id='e1', step=0, scene_id='000001', view_index=0, object_ids=[3],
        scores=[0.9], identified=[True], boxes=[(1.0, 1.0, 1.0, 1.0, 0.0)], threshold=0.5,
    )  # fmt: skip
    for msg in events:
        handlers['episode'](encode(msg, msg.__msgtype__))
    handlers['detection'](encode(late, late.__msgtype__))
    rec.drain()
    peek = tmp_path / 'peek'
    assert _salvaged_topics(tmp_path / 'bag', peek) == ['episode', 'episode']  # not yet
    ports.time_s += 0.6  # idle for longer than flush_idle_s
    if not threaded:
        rec.tick()
    deadline = time.monotonic() + 10  # the writer thread wakes within flush_idle_s
    while _salvaged_topics(tmp_path / 'bag', peek) != ['episode', 'episode', 'detection']:
        assert time.monotonic() < deadline, 'the idle chunk was not closed'
        time.sleep(0.05)
    rec.close()
    assert rec.message_count == 3 and rec.status.lost == 0


@pytest.mark.parametrize('namespace', ['/robot1', '/lab/robot2', '/'])
def test_recorder_records_the_graph_under_any_namespace(tmp_path: Path, namespace: str) -> None:
    ports = RecordingPorts(namespace=namespace)
    rec = EpisodeRecorder(RecorderParams(output=str(tmp_path / 'bag')), ports)
    handlers = rec.subscriptions()
    start = m.episode_event(1, m.START, episode_id='e1', scene_id='000001', target_ids=[3])
    image = m.image(np.zeros((4, 4, 3), np.uint8), 2)
    handlers['episode'](encode(start, start.__msgtype__))
    handlers['image'](encode(image, image.__msgtype__))
    rec.drain()
    assert rec.open_episodes == {'e1'}
    rec.close()
    assert check_bag(tmp_path / 'bag').ok
    prefix = namespace.rstrip('/')
    with BagReader(tmp_path / 'bag') as reader:
        got = [(x.topic, x.typename) for x in reader.messages(raw=True)]
    assert got == [
        (f'{prefix}/episode', 'bilinear_aod_interfaces/msg/EpisodeEvent'),
        (f'{prefix}/image', 'sensor_msgs/msg/Image'),
    ]
