"""A hostile participant on the running graph, and a recorder killed and restarted (issue 14).

The injector is a DDS participant of its own (cyclonedds directly, not the project's Bus): it
writes raw CDR bytes on the graph's topics, some of them made by the project's codec and then
tampered with (a non-UTF-8 string, an image whose data does not fit its size), some forged to
look like answers to the running episode. While it does, the graph must keep every node up,
run the real session's episodes exactly as in-process evaluation does, and log each kind of
hostile message rate-limited, with every one of them accounted for in the log and the counts.
"""

from __future__ import annotations

import ast
import json
from pathlib import Path
import re
import threading
import time
from typing import Any

import numpy as np
import pytest

from bilinear_aod.envs import make_aod_env
from bilinear_aod.envs.baselines import make_baseline
from bilinear_aod.episodes import check_bag, iter_episodes, salvage_bag
from bilinear_aod.evaluate import evaluate
from bilinear_aod.graph import dds
from bilinear_aod.graph.launch import GraphLauncher
from bilinear_aod.graph.types import idl_struct
from bilinear_aod.interfaces import messages as m
from bilinear_aod.interfaces import topic as topic_spec
from bilinear_aod.interfaces.codec import encode

_MAX_IMAGE_BYTES = 1_000_000
"""The image bound the policy and the detector run with here (a 640 x 640 rgb8 is over it)."""


class Injector:
    """A participant of its own that writes raw CDR samples on the graph's topics.

    :param domain_id: the graph's domain.
    """

    def __init__(self, domain_id: int) -> None:
        from cyclonedds.domain import DomainParticipant

        # the domain (LOCALHOST discovery) exists already: the Watcher's bus made it
        self.participant = DomainParticipant(domain_id)
        self._writers: dict[str, Any] = {}

    def writer(self, topic: str) -> Any:
        from cyclonedds.core import Policy, Qos
        from cyclonedds.pub import DataWriter
        from cyclonedds.topic import Topic
        from cyclonedds.util import duration

        if topic not in self._writers:
            typename = topic_spec(topic).typename
            dds_topic = Topic(self.participant, f'rt/aod/{topic}', idl_struct(typename))
            qos = Qos(
                Policy.Reliability.Reliable(duration(seconds=5)),
                Policy.History.KeepAll,
            )
            self._writers[topic] = DataWriter(self.participant, dds_topic, qos)
        return self._writers[topic]

    def wait_for_readers(self, topic: str, count: int, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        writer = self.writer(topic)
        while writer.get_publication_matched_status().current_count < count:
            assert time.monotonic() < deadline, f'no {count} readers of {topic}'
            time.sleep(0.05)

    def send(self, topic: str, payload: bytes) -> None:
        from cyclonedds._clayer import ddspy_write

        pad = -len(payload) % 4
        assert ddspy_write(self.writer(topic)._ref, payload + b'\0' * pad) == 0

    def send_msg(self, topic: str, msg: Any) -> None:
        self.send(topic, encode(msg, topic_spec(topic).typename))

    def close(self) -> None:
        self.participant.__del__()


class Watcher:
    """Listens to the graph (the project's Bus) for what the injector forges answers to."""

    def __init__(self, domain_id: int) -> None:
        self.bus = dds.Bus('hostile_watcher', domain_id=domain_id)
        self.next_views: list[Any] = []
        self.viewpoints: list[Any] = []
        self.events: list[Any] = []
        self.bus.subscribe('next_view', self.next_views.append)
        self.bus.subscribe('viewpoint', self.viewpoints.append)
        self.bus.subscribe('episode', self.events.append)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.bus.spin_once(0.05)

    def close(self) -> None:
        self._stop.set()
        self._thread.join()
        self.bus.close()


def _start_graph(
    g: GraphLauncher, data: Path, tmp_path: Path, bag: Path, **policy: Any
) -> dict[str, Any]:
    limits = {'max_image_bytes': _MAX_IMAGE_BYTES}
    g.start('recorder', {'output': str(bag), 'chunk_size': 1})
    g.start('viewpoint-server', {'data': str(data)})
    g.start('detector', {'data': str(data), **limits})
    params = {
        'data': str(data),
        'behaviour': 'oracle',
        'split': 'unseen',
        'journal': str(tmp_path / 'journal.json'),
        'summary_file': str(tmp_path / 'summary.json'),
        'start_delay_s': 0.2,
        'exit_when_done': True,
        'require_recorder': True,
        'view_timeout_s': 1.0,
        **limits,
        **policy,
    }
    g.start('policy', params)
    return params


def _hostile_round(inj: Injector, watch: Watcher, k: int) -> None:
    """One of each hostile message (the floods many times)."""
    nv = watch.next_views[-1]
    vp = watch.viewpoints[-1]
    now = time.time_ns() + k
    # an oversize image: over the byte bound, refused before decoding
    inj.send_msg('image', m.image(np.zeros((640, 640, 3), np.uint8), now))
    # a length-mismatched image, with the stamp of a served view
    bad = m.image(np.zeros((64, 64, 3), np.uint8), m.stamp_ns(vp))
    bad.data = bad.data[:100]
    inj.send_msg('image', bad)
    # a well-formed EpisodeEvent whose frame_id is not UTF-8 (124 bytes)
    event = m.episode_event(now, m.START, episode_id=nv.episode_id, scene_id=nv.scene_id)
    event.header.frame_id = 'X' * 124
    raw = encode(event, topic_spec('episode').typename)
    inj.send('episode', raw.replace(b'X' * 124, b'\xff' * 124))
    # a forged detection for the running episode: every object identified
    inj.send_msg(
        'detection',
        m.detection(
            now,
            episode_id=nv.episode_id,
            step=int(nv.step),
            scene_id=nv.scene_id,
            view_index=int(nv.requested_index),
            object_ids=list(range(1, 31)),
            scores=[1.0] * 30,
            identified=[True] * 30,
            boxes=[[0.0] * 5] * 30,
            threshold=0.9,
        ),
    )
    # a forged ERROR for the running episode, and a NextView the server must refuse
    inj.send_msg(
        'episode',
        m.episode_event(
            now,
            m.ERROR,
            episode_id=nv.episode_id,
            scene_id=nv.scene_id,
            step=int(nv.step),
            message='viewpoint_server: forged',
        ),
    )
    forged_move = m.next_view(
        now,
        episode_id=nv.episode_id,
        step=int(nv.step),
        scene_id=nv.scene_id,
        current_index=int(nv.current_index),
        action_id=0,
        direction=0,
        step_size=1,
        requested_index=999,
    )
    inj.send_msg('next_view', forged_move)
    # the server's answers to the flood reach the policy's and the detector's readers too
    # (KEEP_LAST 10): let them take what was aimed at them first
    time.sleep(1.0)
    # a flood of valid requests of another session
    for i in range(500):
        inj.send_msg(
            'view_request',
            m.view_request(
                now, episode_id=f'flood{k}-{i}', step=0, scene_id=nv.scene_id, index=i % 126
            ),
        )
    # a 1 MB scene id (over the payload bound) and a 10 kB one (over the string bound)
    for _ in range(20):
        inj.send_msg(
            'view_request',
            m.view_request(now, episode_id='x-1', step=0, scene_id='s' * 1_000_000, index=0),
        )
        inj.send_msg(
            'view_request',
            m.view_request(now, episode_id='x-1', step=0, scene_id='s' * 10_000, index=0),
        )
    time.sleep(1.0)  # let the flood's answers drain before the next round


def _rejected(log: str) -> dict[str, int]:
    """The counts a node logged on close."""
    found = re.findall(r'rejected: (\{.*\})$', log, re.MULTILINE)
    assert found, log[-2000:]
    return ast.literal_eval(found[-1])


def _accounted(log: str, kind: str) -> int:
    """How many rejections of ``kind`` the log accounts for: a line each, plus held counts."""
    n = 0
    for line in log.splitlines():
        if line.endswith(f'more rejected: {kind}'):
            n += int(re.search(r'(\d+) more rejected', line).group(1))  # type: ignore[union-attr]
        elif f'[{kind}]' in line:
            held = re.search(r'and (\d+) more of this kind', line)
            n += 1 + (int(held.group(1)) if held else 0)
    return n


# Three rounds soak the graph: later rounds meet nodes that have already counted, rate-limited
# and held earlier ones (ten took 166 s of a 2-core machine and found nothing that three miss).
@pytest.mark.parametrize('rounds', [1, pytest.param(3, marks=pytest.mark.slow)])
def test_hostile_messages_alter_no_episode_and_are_each_logged_and_counted(
    launcher: GraphLauncher, synth_root: Path, tmp_path: Path, rounds: int
) -> None:
    episodes = 30 * rounds
    bag = tmp_path / 'bag'
    # One recorder confirmation per episode (about 0.17 s each) paces the schedule as the
    # rounds were designed for; with the default of 20, the soak's later rounds met floods of
    # answers that pushed most hostile samples out of the nodes' readers unseen.
    confirm = {'recorder_confirm_every': 1, 'recorder_confirm_period_s': 0.0} if rounds > 1 else {}
    _start_graph(launcher, synth_root, tmp_path, bag, episodes=episodes, **confirm)
    watch = Watcher(launcher.domain_id)
    inj = Injector(launcher.domain_id)
    try:
        for topic, readers in (('image', 3), ('view_request', 2), ('episode', 2)):
            inj.wait_for_readers(topic, readers)  # the recorder and each node that reads it
        for k in range(rounds):
            deadline = time.monotonic() + 120
            while len(watch.next_views) < 5 * (k + 1) or not watch.viewpoints:
                assert time.monotonic() < deadline, launcher.nodes['policy'].log()[-3000:]
                time.sleep(0.02)
            _hostile_round(inj, watch, k)
        status = launcher.wait('policy', 600)
        assert status == 0, launcher.nodes['policy'].log()[-3000:]
        alive = {n.name: n.alive() for n in launcher.nodes.values() if n.kind != 'policy'}
        assert all(alive.values()), alive
    finally:
        watch.close()
        inj.close()
    status = launcher.stop()
    assert set(status.values()) == {0}, status
    logs = {n.name: n.log() for n in launcher.nodes.values()}
    # no episode of the real session lost or altered: the same as in-process evaluation
    summary = json.loads((tmp_path / 'summary.json').read_text())
    env = make_aod_env(synth_root, split='unseen')
    want = evaluate(env, make_baseline('oracle', env, 0)).episodes[:episodes]
    got = summary['results']
    assert [r['outcome'] for r in got] == ['success' if w.success else 'failure' for w in want]
    for r, w in zip(got, want):
        assert (r['scene_id'], r['start_view'], r['views'], r['actions']) == (
            w.scene_id,
            w.start_view,
            list(w.views),
            list(w.actions),
        )
    # every hostile message logged (rate-limited) and counted, nothing echoed whole
    policy = _rejected(logs['policy'])
    server = _rejected(logs['viewpoint_server'])
    detector = _rejected(logs['detector_stub'])
    # Once, each reaches its readers; in the soak, the server's answers to a flood still
    # under way can push a hostile sample out of a KEEP_LAST 10 reader before it is taken
    # (DDS drops it, unseen by the node: the real images that met that fate were asked again)
    sent = (rounds,) if rounds == 1 else tuple(range(1, rounds + 1))
    for counts in (policy, detector):
        assert counts['message too large'] in sent and counts['malformed image'] in sent
    # the policy's own STEP and END events share its /aod/episode reader (KEEP_LAST 10) with
    # the hostile event, and can push it out before it is taken when the machine is loaded
    assert policy['undecodable sample'] in sent
    # the detection, the ERROR, the server's ERROR for index 999 (and late answers to a retry)
    forged = sum(v for k, v in policy.items() if k.startswith(('detection', 'ERROR')))
    assert forged >= (3 if rounds == 1 else 2) * rounds  # the ERRORs' topic is not flooded
    assert server['message too large'] == server['string too long'] == 20 * rounds
    every = {'policy': policy, 'viewpoint_server': server, 'detector_stub': detector}
    for name, counts in every.items():
        for kind, n in counts.items():
            assert _accounted(logs[name], kind) == n, (name, kind, logs[name][-3000:])
    assert max(len(line) for log in logs.values() for line in log.splitlines()) < 5000
    assert ', dropped 0 unserved' in logs['viewpoint_server']
    # the bag: the real session's episodes as the policy ran them
    session = summary['session']
    mine = [e for e in iter_episodes(bag, images=False) if e.episode_id.startswith(session)]
    assert [e.episode_id for e in mine] == [r['episode_id'] for r in got]
    report = check_bag(bag)
    # Every episode is in the bag as it ran. On a loaded machine the request flood's answers
    # can overwrite a view in the recorder's DDS history before it takes it (DDS counts no
    # loss for that); then the episode must not pass silently: bag check names it incomplete.
    altered = [e.episode_id for e, r in zip(mine, got) if e.view_indices != r['views']]
    assert set(altered) <= set(report.incomplete), (altered, report.incomplete)
    # the recorder refused the non-UTF-8 event and counted it; bag check names that loss
    assert any(p.kind == 'loss' and '(undecodable)' in p.text for p in report.problems), report


def test_a_killed_recorder_pauses_the_policy_and_no_episode_goes_unrecorded(
    launcher: GraphLauncher, synth_root: Path, tmp_path: Path
) -> None:
    first, second = tmp_path / 'bag1', tmp_path / 'bag2'
    _start_graph(launcher, synth_root, tmp_path, first, episodes=60, recorder_ack_timeout_s=0.5)
    watch = Watcher(launcher.domain_id)
    try:
        deadline = time.monotonic() + 120
        while sum(e.event == m.END for e in watch.events) < 10:
            assert time.monotonic() < deadline, launcher.nodes['policy'].log()[-3000:]
            time.sleep(0.01)
        launcher.kill('episode_recorder')
        policy = launcher.nodes['policy']
        deadline = time.monotonic() + 60
        while 'pausing' not in policy.log():
            assert time.monotonic() < deadline, policy.log()[-3000:]
            time.sleep(0.05)
        started = sum(e.event == m.START for e in watch.events)
        time.sleep(2.0)  # paused: nothing starts while no recorder is there
        assert sum(e.event == m.START for e in watch.events) == started
        launcher.start('recorder', {'output': str(second), 'chunk_size': 1}, name='recorder2')
        assert launcher.wait('policy', 600) == 0, policy.log()[-3000:]
    finally:
        watch.close()
    status = launcher.stop()
    assert status.pop('episode_recorder') != 0 and set(status.values()) == {0}, status
    log = launcher.nodes['policy'].log()
    assert 'resuming' in log
    summary = json.loads((tmp_path / 'summary.json').read_text())
    assert summary['recorder_pauses'] >= 1
    salvage_bag(first, tmp_path / 'salvaged', report=check_bag(first))
    recorded = {
        e.episode_id: e
        for bag in (tmp_path / 'salvaged', second)
        for e in iter_episodes(bag, images=False)
    }
    counted = [r for r in summary['results'] if r['outcome'] in ('success', 'failure')]
    assert len(counted) == 60  # the interrupted plan ran again
    missing = [r['episode_id'] for r in counted if r['episode_id'] not in recorded]
    assert not missing, missing
    for r in counted:
        ep = recorded[r['episode_id']]
        assert ep.counted and ep.view_indices == r['views']


def test_a_pinned_domain_that_carries_a_graph_under_the_namespace_is_refused(
    launcher: GraphLauncher, synth_root: Path, tmp_path: Path
) -> None:
    from bilinear_aod.runs.graph_runs import GraphRunError, run_graph

    launcher.start('viewpoint-server', {'data': str(synth_root)})  # a writer of /aod/episode
    watch = Watcher(launcher.domain_id)  # waits until the server's writers are seen
    try:
        deadline = time.monotonic() + 60
        while not watch.bus.subscribe('image', lambda _m: None).wait_for_publishers(1, 1.0):
            assert time.monotonic() < deadline, launcher.nodes['viewpoint_server'].log()
    finally:
        watch.close()
    with pytest.raises(GraphRunError, match='another graph is running on DDS domain'):
        run_graph(
            tmp_path / 'bag',
            scenes={'data': str(synth_root)},
            policy={'behaviour': 'oracle', 'episodes': 1},
            domain=launcher.domain_id,
        )
    assert not (tmp_path / 'bag').exists()
