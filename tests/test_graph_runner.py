"""The graph as four processes over Cyclone DDS: episodes, bags, faults, idle cost."""

from __future__ import annotations

import json
import os
from pathlib import Path
import re
import threading
import time
from typing import Any

from conftest import private_domain
import pytest
from rosbags.rosbag2 import Reader as RosbagsReader

from bilinear_aod.envs import make_aod_env
from bilinear_aod.envs.baselines import make_baseline
from bilinear_aod.episodes import check_bag, iter_episodes, salvage_bag
from bilinear_aod.episodes.errors import BagError
from bilinear_aod.evaluate import evaluate
from bilinear_aod.graph import dds
from bilinear_aod.graph.launch import GraphLauncher
from bilinear_aod.graph.runner import NodeRun, node_class, node_params
from bilinear_aod.interfaces import messages as m
from bilinear_aod.nodes import ViewpointServerParams


def _servers(g: GraphLauncher, data: Path, bag: Path) -> None:
    g.start('recorder', {'output': str(bag)})
    g.start('viewpoint-server', {'data': str(data)})
    g.start('detector', {'data': str(data)})


def _policy(tmp_path: Path, data: Path, **params: Any) -> dict[str, Any]:
    return {
        'data': str(data),
        'journal': str(tmp_path / 'journal.json'),
        'start_delay_s': 0.2,
        'exit_when_done': True,
        **params,
    }


def _wait(g: GraphLauncher, name: str, timeout: float = 120) -> None:
    status = g.wait(name, timeout)
    assert status == 0, g.nodes[name].log()[-3000:]


def _cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


@pytest.mark.slow
def test_four_processes_run_oracle_episodes_that_the_bag_rebuilds(
    launcher: GraphLauncher, synth_root: Path, tmp_path: Path
) -> None:
    bag = tmp_path / 'bag'
    _servers(launcher, synth_root, bag)
    launcher.start('policy', _policy(tmp_path, synth_root, behaviour='oracle'))
    _wait(launcher, 'policy')
    # the three that are left are idle now: measure what they cost
    pids = [n.pid for n in launcher.nodes.values() if n.alive()]
    before = [_cpu_seconds(p) for p in pids]
    time.sleep(3.0)
    used = sum(_cpu_seconds(p) - b for p, b in zip(pids, before))
    print(f'idle graph ({len(pids)} processes): {100 * used / 3.0:.2f} % of one core')
    # Measured about 0.4 % of a core; a node that polled instead of blocking would use most of
    # one. CPU time, not wall time: a loaded machine does not inflate it.
    assert used / 3.0 < 0.25, f'the idle graph used {100 * used / 3.0:.1f} % of a core'
    status = launcher.stop()
    assert set(status.values()) == {0}, status
    for node in launcher.nodes.values():
        assert re.search(r'stopped after [\d.]+ s and \d+ wakeups; [\d.]+ s of CPU', node.log()), (
            node.log()
        )
    assert check_bag(bag).ok
    with RosbagsReader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    env = make_aod_env(synth_root, split='unseen')
    want = evaluate(env, make_baseline('oracle', env, 0))
    steps = sum(e.path_length for e in want.episodes)
    assert counts['/aod/next_view'] == steps
    assert counts['/aod/image'] == counts['/aod/viewpoint'] == counts['/aod/detection']
    assert counts['/aod/image'] == steps + want.n
    episodes = sorted(iter_episodes(bag), key=lambda e: e.episode_id)
    assert len(episodes) == want.n
    for got, rec in zip(episodes, want.episodes):
        assert got.trainable, got.problems
        assert (got.scene_id, got.view_indices, got.actions) == (
            rec.scene_id,
            list(rec.views),
            list(rec.actions),
        )
        assert (got.success, got.path_length) == (rec.success, rec.path_length)


@pytest.mark.slow
def test_bad_requests_get_an_error_event_and_the_server_carries_on(
    launcher: GraphLauncher, synth_root: Path
) -> None:
    launcher.start('viewpoint-server', {'data': str(synth_root)})
    got: dict[str, list[Any]] = {'image': [], 'viewpoint': [], 'episode': []}
    with dds.Bus('test_client', domain_id=launcher.domain_id) as bus:
        for topic, items in got.items():
            bus.subscribe(topic, items.append)
        pub = bus.publisher('view_request')
        assert pub.wait_for_subscribers(1, 60), launcher.nodes['viewpoint_server'].log()
        for scene, index in (('999999', 1), ('000001', 126), ('000001', 5)):
            pub.publish(m.view_request(1, episode_id='t', step=0, scene_id=scene, index=index))
        deadline = time.monotonic() + 30
        while (len(got['episode']) < 2 or not got['viewpoint']) and time.monotonic() < deadline:
            bus.spin_once(0.5)
        bus.spin_once(0.5)  # the image of that view, if it came after its viewpoint
    errors = got['episode']
    assert [e.event for e in errors] == [m.ERROR, m.ERROR]
    assert 'unknown scene' in errors[0].message and 'outside 0..125' in errors[1].message
    assert [v.index for v in got['viewpoint']] == [5] and len(got['image']) == 1
    assert launcher.nodes['viewpoint_server'].alive()
    assert 'cannot serve' in launcher.nodes['viewpoint_server'].log()


@pytest.mark.slow
def test_a_policy_killed_mid_episode_and_restarted_leaves_an_aborted_episode(
    launcher: GraphLauncher, synth_root: Path, tmp_path: Path
) -> None:
    bag = tmp_path / 'bag'
    launcher.start('recorder', {'output': str(bag)})
    launcher.start('viewpoint-server', {'data': str(synth_root)})
    # no detector yet: the first episode waits for its detection, so the kill is mid-episode
    first = _policy(
        tmp_path,
        synth_root,
        behaviour='random',
        schedule='random',
        episodes=3,
        startup_timeout_s=1.0,
        view_timeout_s=60.0,
    )
    launcher.start('policy', first)
    journal = tmp_path / 'journal.json'
    deadline = time.monotonic() + 60
    while not journal.is_file() and time.monotonic() < deadline:
        time.sleep(0.1)
    assert journal.is_file(), launcher.nodes['policy'].log()
    time.sleep(0.5)
    launcher.kill('policy')
    launcher.remove('policy')
    launcher.start('detector', {'data': str(synth_root)})
    second = _policy(tmp_path, synth_root, behaviour='random', schedule='random', episodes=3)
    launcher.start('policy', second)
    _wait(launcher, 'policy')
    status = launcher.stop()
    bad = {n: v for n, v in status.items() if v}
    assert not bad, (bad, [launcher.nodes[n].log()[-1500:] for n in bad])
    episodes = list(iter_episodes(bag))
    aborted = [e for e in episodes if e.outcome == 'aborted']
    assert len(aborted) == 1 and 'stopped without closing it' in aborted[0].message
    done = [e for e in episodes if e.counted]
    assert len(done) == 3 and all(e.trainable for e in done)
    assert aborted[0].episode_id.split('-')[0] != done[0].episode_id.split('-')[0]


def _salvaged(bag: Path, folder: Path) -> int:
    """How many whole episodes salvage reads from a bag that is still being written."""
    import shutil

    shutil.rmtree(folder, ignore_errors=True)
    try:
        salvage_bag(bag, folder, report=check_bag(bag))
        return sum(1 for e in iter_episodes(folder, images=False) if e.trainable)
    except (BagError, OSError):  # not readable yet (no chunk written)
        return 0


@pytest.mark.slow
def test_a_killed_recorder_leaves_a_bag_that_salvage_reads_to_the_last_episode(
    launcher: GraphLauncher, synth_root: Path, tmp_path: Path
) -> None:
    bag = tmp_path / 'bag'
    _servers(launcher, synth_root, bag)
    launcher.start(
        'policy',
        _policy(tmp_path, synth_root, behaviour='random', schedule='random', episodes=6),
    )
    _wait(launcher, 'policy')
    # the recorder flushes its bag at every END: wait until the last episode can be salvaged
    deadline = time.monotonic() + 30
    while _salvaged(bag, tmp_path / 'peek') < 6 and time.monotonic() < deadline:
        time.sleep(0.2)
    launcher.kill('episode_recorder')
    report = check_bag(bag)
    assert not report.ok and any(p.kind == 'truncated' for p in report.errors)
    salvage_bag(bag, tmp_path / 'salvaged', report=report)
    episodes = list(iter_episodes(tmp_path / 'salvaged'))
    assert len(episodes) == 6 and all(e.trainable for e in episodes)


def test_the_launcher_gives_its_nodes_the_heartbeat_interval_and_the_callers_config_last(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from bilinear_aod.graph.launch import HEARTBEAT_CONFIG

    monkeypatch.delenv('CYCLONEDDS_URI', raising=False)
    with GraphLauncher(private_domain(), tmp_path / 'a') as graph:
        assert graph.env['CYCLONEDDS_URI'] == HEARTBEAT_CONFIG
    mine = '<CycloneDDS><Domain><Internal><HeartbeatInterval>100ms</HeartbeatInterval>'
    mine += '</Internal></Domain></CycloneDDS>'
    monkeypatch.setenv('CYCLONEDDS_URI', mine)
    with GraphLauncher(private_domain(), tmp_path / 'b') as graph:
        # Cyclone reads the list in order, a later setting wins: the caller's
        assert graph.env['CYCLONEDDS_URI'] == f'{HEARTBEAT_CONFIG},{mine}'
    # and Cyclone accepts what the children get
    monkeypatch.setenv('CYCLONEDDS_URI', f'{HEARTBEAT_CONFIG},{mine}')
    with dds.Bus('probe', domain_id=private_domain(), discovery_range='LOCALHOST') as bus:
        assert bus.publisher('image').matched() == 0


def test_an_idle_node_wakes_only_for_its_tick_and_the_interrupt_bound(synth_root: Path) -> None:
    cls = node_class('viewpoint-server')
    params = node_params(cls, values={'data': str(synth_root)})
    assert isinstance(params, ViewpointServerParams)
    with dds.Bus('idle_server', domain_id=private_domain()) as bus:
        run = NodeRun(cls, params, bus)
        thread = threading.Thread(target=run.spin)
        start = bus.wakeups
        thread.start()
        time.sleep(2.0)
        run.stop()
        thread.join(10)
        woke = bus.wakeups - start
        run.close()
    per_second = 1.0 / min(run.node.tick_period_s, dds.Bus.max_block)
    assert 1 <= woke <= 2.0 * per_second + 3, woke


def test_the_node_verb_names_bad_parameters_and_lists_good_ones(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    from bilinear_aod.cli import main

    assert main(['node', 'policy', '--param', 'episdoes=3']) == 2
    assert "unknown parameter 'episdoes'" in capsys.readouterr().err
    bad = tmp_path / 'p.yaml'
    bad.write_text('/**/policy:\n  ros__parameters:\n    view_timeout_s: soon\n')
    assert main(['node', 'policy', '--params-file', str(bad)]) == 2
    assert "'view_timeout_s' must be a float" in capsys.readouterr().err
    assert main(['node', 'detector', '--list-params', '--json']) == 0
    listed = json.loads(capsys.readouterr().out)
    assert listed['node'] == 'detector_stub'
    assert {p['name'] for p in listed['parameters']} >= {'threshold', 'data', 'boxes'}
