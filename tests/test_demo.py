"""``bilinear-aod demo``: the four processes end to end, a trained checkpoint, clean shutdown."""

from __future__ import annotations

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import pytest

from bilinear_aod.cli import main
from bilinear_aod.envs import make_aod_env
from bilinear_aod.evaluate import evaluate
from bilinear_aod.graph.launch import process_children
from bilinear_aod.nodes import SHIPPED_CHECKPOINT


def _demo(cwd: Path, *args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, '-m', 'bilinear_aod', 'demo', '--json', *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_a_missing_checkpoint_says_how_to_train_it(
    tmp_path: Path, synth_root: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    status = main(['demo', '--data', str(synth_root), '--checkpoint', str(tmp_path / 'none')])
    err = capsys.readouterr().err
    assert status == 2
    assert 'no trained checkpoint' in err and 'bilinear-aod train' in err
    assert SHIPPED_CHECKPOINT.parts[-3:] == ('bilinear_aod', 'data', 'bilinear_map')


@pytest.mark.slow
def test_the_oracle_demo_matches_in_process_evaluation(tmp_path: Path, synth_root: Path) -> None:
    done = _demo(tmp_path, '--behaviour', 'oracle', '--data', str(synth_root))
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout)
    (graph,) = report['graph']
    oracle = next(r for r in report['baselines'] if r['policy'] == 'oracle')
    assert graph['policy'] == 'oracle' and graph['counted'] == oracle['episodes']
    assert graph['sr'] == pytest.approx(oracle['sr']) and graph['apl'] == pytest.approx(
        oracle['apl']
    )
    assert report['bag_ok'] and Path(tmp_path / report['bag'], 'metadata.yaml').is_file()
    assert Path(report['bag']).name.startswith('demo-')
    assert report['policy_summary']['latency_s']['step_cycle']['n'] > 0


@pytest.fixture(scope='module')
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory, synth_root: Path) -> Path:
    """A bilinear MAP run folder with untrained weights (no update runs)."""
    from bilinear_aod.agents import DQNConfig
    from bilinear_aod.train import TrainConfig, train

    run = tmp_path_factory.mktemp('run') / 'bilinear_map'
    env = make_aod_env(synth_root, split='seen', seed=0)
    train(
        env,
        run,
        task='aod-map',
        dqn=DQNConfig(learning_starts=10**9, seed=0),
        config=TrainConfig(episodes=1, tensorboard=False, progress=False, checkpoint_every=None),
    )
    return run


@pytest.mark.slow
def test_a_checkpoint_acts_in_the_graph_as_in_process(
    tmp_path: Path, synth_root: Path, tiny_checkpoint: Path
) -> None:
    from bilinear_aod.agents.checkpoint import load_policy
    from bilinear_aod.envs.baselines import QPolicy
    from bilinear_aod.episodes import iter_episodes

    done = _demo(
        tmp_path,
        '--checkpoint',
        str(tiny_checkpoint),
        '--data',
        str(synth_root),
        '--episodes',
        '8',
    )
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout)
    assert report['graph'][0]['policy'] == 'bilinear' and report['graph'][0]['counted'] == 8
    env = make_aod_env(synth_root, split='unseen')
    greedy = QPolicy(load_policy(tiny_checkpoint), 'bilinear')
    want = evaluate(env, greedy).episodes[:8]
    episodes = sorted(iter_episodes(tmp_path / report['bag']), key=lambda e: e.episode_id)
    assert [(e.view_indices, e.actions, e.success) for e in episodes] == [
        (list(r.views), list(r.actions), r.success) for r in want
    ]
    assert all(len(nv.q_values) == 16 for e in episodes for nv in e.next_views)


def _alive(pid: int) -> bool:
    try:
        state = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0]
    except OSError:
        return False
    return state != 'Z'


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGTERM, signal.SIGINT], ids=['SIGTERM', 'SIGINT'])
def test_a_signal_stops_the_demo_and_every_node(
    tmp_path: Path, synth_root: Path, sig: signal.Signals
) -> None:
    demo = subprocess.Popen(
        # every split: enough episodes that the demo is still running when signalled
        [sys.executable, '-m', 'bilinear_aod', 'demo', '--behaviour', 'random', '--split', 'all'],
        cwd=tmp_path,
        env={**os.environ, 'BILINEAR_AOD_DATA': str(synth_root)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        # a suite started in the background (`.ci/run &`) ignores SIGINT, and so would the
        # demo it starts (Python keeps an inherited SIG_IGN): give it the default, as a shell
        # in the foreground does
        preexec_fn=_default_sigint,
    )
    try:
        deadline = time.monotonic() + 60
        children: list[int] = []
        while len(children) < 4 and time.monotonic() < deadline:
            time.sleep(0.2)
            children = process_children(demo.pid)
        assert len(children) == 4, demo.stderr.read() if demo.poll() is not None else children
        logs = next(tmp_path.glob('bags/demo-*-logs'))
        while time.monotonic() < deadline:  # until the policy runs episodes
            log = logs / 'policy.log'
            if log.is_file() and 'up on domain' in log.read_text():
                break
            time.sleep(0.2)
        time.sleep(0.5)
        assert demo.poll() is None, 'the demo ended before the signal: give it more episodes'
        demo.send_signal(sig)
        status = demo.wait(60)
    finally:
        if demo.poll() is None:
            demo.kill()
    assert status == (143 if sig == signal.SIGTERM else 130), demo.stderr.read()
    assert not [pid for pid in children if _alive(pid)]
    for log in logs.glob('*.log'):
        assert 'stopped after' in log.read_text(), log.read_text()[-2000:]
    from bilinear_aod.episodes import check_bag

    assert check_bag(logs.with_name(logs.name.removesuffix('-logs'))).ok  # finished cleanly


@pytest.mark.slow
def test_the_demo_runs_and_records_the_graph_under_another_namespace(
    tmp_path: Path, synth_root: Path
) -> None:
    from bilinear_aod.episodes import BagReader

    done = _demo(
        tmp_path,
        '--behaviour',
        'oracle',
        '--data',
        str(synth_root),
        '--episodes',
        '6',
        '--namespace',
        '/robot1',
    )
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads(done.stdout)
    assert report['namespace'] == '/robot1' and report['bag_ok']
    (graph,) = report['graph']
    assert graph['policy'] == 'oracle' and graph['counted'] == 6 and graph['sr'] == 1.0
    with BagReader(tmp_path / report['bag']) as reader:
        topics = set(reader.topics)
    assert topics and all(t.startswith('/robot1/') for t in topics), topics
    assert {'/robot1/image', '/robot1/episode', '/robot1/next_view'} <= topics


def test_a_malformed_namespace_is_refused_before_anything_starts(tmp_path: Path) -> None:
    done = _demo(tmp_path, '--namespace', 'robot 1')
    assert done.returncode == 2
    assert "'robot 1': expected an absolute ROS namespace" in done.stderr
