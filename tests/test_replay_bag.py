"""Scene bags and ``bilinear-aod replay``: the graph runs from a bag, with no dataset folder.

A scene bag made from the tiny synthetic set carries every view and its ground truth. From it
alone, the detector stub (with any of its settings), the task (start views, oracle) and the
env give what the dataset folder gives; and ``replay`` through the four node processes, with
the dataset folder out of reach, gives the episodes that in-process
:func:`bilinear_aod.evaluate.evaluate` gives on the dataset folder, episode by episode.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
import subprocess
import sys

from hypothesis import given, settings
from hypothesis import strategies as st
import numpy as np
import pytest

from bilinear_aod.cli import main
from bilinear_aod.detection import DetectorConfig, DetectorStub
from bilinear_aod.envs import make_aod_env
from bilinear_aod.envs.baselines import QPolicy, make_baseline
from bilinear_aod.episodes import check_bag, iter_episodes
from bilinear_aod.episodes.scene_bag import (
    BagSceneSource,
    SceneBagDataset,
    SceneBagError,
    mask_from_rle,
    rle_from_mask,
    write_scene_bag,
)
from bilinear_aod.evaluate import EvalResult, evaluate
from bilinear_aod.nodes import (
    DetectorNode,
    DetectorParams,
    PolicyNode,
    PolicyParams,
    RecordingPorts,
)
from bilinear_aod.scenes import load_dataset
from bilinear_aod.scenes.source import BopSceneSource
from bilinear_aod.task import SceneTask


@pytest.fixture(scope='module')
def scene_bag(tmp_path_factory: pytest.TempPathFactory, synth_root: Path) -> Path:
    path = tmp_path_factory.mktemp('scene_bag') / 'synth3'
    assert write_scene_bag(BopSceneSource(synth_root), path) == 3 * 126
    return path


@pytest.fixture(scope='module')
def tiny_checkpoint(tmp_path_factory: pytest.TempPathFactory, synth_root: Path) -> Path:
    """A narrow bilinear MAP run folder at 32 px whose actions depend on the image.

    Freshly initialised heads pick one action everywhere (the pooled features of different
    views differ little); here the advantage head is drawn afresh over the centred features
    of the scenes' views, so that the greedy action changes from view to view.
    """
    import torch

    from bilinear_aod.agents import DQNAgent, DQNConfig
    from bilinear_aod.agents.checkpoint import save_checkpoint
    from bilinear_aod.envs import make_observation
    from bilinear_aod.nets import QNetConfig
    from bilinear_aod.nets.trunk import preprocess_obs

    torch.set_num_threads(1)
    net = QNetConfig(kind='bilinear', channels=(4, 8, 8, 8, 8))
    agent = DQNAgent(DQNConfig(seed=3), net, (3, 32, 32), 16)
    ds = load_dataset(synth_root)
    obs = np.stack(
        [make_observation(s.image(v), 32) for s in ds.split('all') for v in range(0, 126, 5)]
    )
    with torch.no_grad():
        features = agent.online.features(preprocess_obs(torch.as_tensor(obs)))
        centre = features.mean(dim=0)
        weight = torch.randn(16, features.shape[1], generator=torch.Generator().manual_seed(3))
        weight /= ((features - centre) @ weight.T).std()
        head = agent.online.heads.advantage
        head.weight.copy_(weight)
        head.bias.copy_(-(centre @ weight.T))
    run = tmp_path_factory.mktemp('run') / 'bilinear'
    save_checkpoint(run, agent, task='aod-map')
    return run


@settings(max_examples=60, deadline=None)
@given(
    st.integers(1, 9),
    st.integers(1, 9),
    st.data(),
)
def test_run_lengths_give_back_the_mask(height: int, width: int, data: st.DataObject) -> None:
    bits = data.draw(st.lists(st.booleans(), min_size=height * width, max_size=height * width))
    mask = np.array(bits, dtype=bool).reshape(height, width)
    runs = rle_from_mask(mask)
    assert sum(runs) == height * width and all(r > 0 for r in runs[1:])
    np.testing.assert_array_equal(mask_from_rle(runs, (height, width)), mask)
    with pytest.raises(ValueError, match='run lengths'):
        mask_from_rle([*runs, 1], (height, width))


def test_the_scene_bag_answers_what_the_dataset_folder_answers(
    scene_bag: Path, synth_root: Path
) -> None:
    assert check_bag(scene_bag).ok
    bop, bag = load_dataset(synth_root), SceneBagDataset(scene_bag)
    assert bag.scene_ids == bop.scene_ids and bag.splits == bop.splits
    noisy = DetectorStub(DetectorConfig(threshold=0.75, noise_std=0.1, seed=5, visib_low=0.2))
    for sid in bop.scene_ids:
        a, b = bop.scene(sid), bag.scene(sid)
        assert bag.targets(sid) == bop.targets(sid) and b.object_ids == a.object_ids
        assert b.image_shape == a.image_shape and b.views == a.views
        for stub in (DetectorStub(), noisy):
            for index in range(126):
                assert stub.detect(b, index) == stub.detect(a, index), (sid, index)
        for index in (0, 40, 125):
            np.testing.assert_array_equal(b.image(index), a.image(index))
            for obj in a.object_ids:
                np.testing.assert_array_equal(
                    b.visible_mask(index, obj), a.visible_mask(index, obj)
                )
        target = bop.targets(sid)[:1]
        ta, tb = SceneTask(a, target), SceneTask(b, target)
        np.testing.assert_array_equal(tb.start_views(), ta.start_views())
        np.testing.assert_array_equal(tb.distance, ta.distance)
    # the env on the bag plays the same episodes (MOP2: the boxes come from the bag's masks)
    for variant in ('map', 'mop2'):
        env_a = make_aod_env(bop, split='seen', variant=variant)
        env_b = make_aod_env(bag, split='seen', variant=variant)
        ra = evaluate(env_a, make_baseline('random', env_a, 0), seed=4)
        rb = evaluate(env_b, make_baseline('random', env_b, 0), seed=4)
        assert rb.episodes == ra.episodes
        obs_a, _ = env_a.reset(options={'scene_id': '000002', 'start_view': 9})
        obs_b, _ = env_b.reset(options={'scene_id': '000002', 'start_view': 9})
        np.testing.assert_array_equal(obs_b, obs_a)


def test_the_detector_and_policy_nodes_run_on_the_scene_bag_alone(
    scene_bag: Path, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.setenv('BILINEAR_AOD_DATA', str(tmp_path / 'no-such-dataset'))
    detector = DetectorNode(
        DetectorParams(source='bag', scene_bag=str(scene_bag)), RecordingPorts()
    )
    assert detector.source.scene_ids() == ['000001', '000002', '000003']
    policy = PolicyNode(
        PolicyParams(
            behaviour='oracle',
            source='bag',
            scene_bag=str(scene_bag),
            split='unseen',
            journal=str(tmp_path / 'journal.json'),
        ),
        RecordingPorts(),
    )
    env = make_aod_env(SceneBagDataset(scene_bag), split='unseen')
    starts = env.task('000003').start_views()
    assert [(p.scene_id, p.start_view) for p in policy.schedule] == [
        ('000003', int(v)) for v in starts
    ]
    policy.close()
    with pytest.raises(ValueError, match='scene_bag'):
        DetectorParams(source='bag')
    with pytest.raises(ValueError, match="'bop' or 'bag'"):
        PolicyParams(source='folder')


def test_a_scene_bag_without_ground_truth_serves_images_but_cannot_run_the_detector(
    scene_bag: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    images_only = tmp_path / 'images_only'
    assert write_scene_bag(BagSceneSource(scene_bag), images_only, ['000003']) == 126
    assert BagSceneSource(images_only).scene_ids() == ['000003']
    with pytest.raises(SceneBagError, match='scenes to-bag'):
        SceneBagDataset(images_only)
    status = main(['replay', '--bag', str(images_only), '--behaviour', 'oracle'])
    assert status == 2 and 'ground truth' in capsys.readouterr().err


def test_scenes_to_bag_writes_the_chosen_scenes(
    synth_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / 'unseen'
    assert main(['scenes', 'to-bag', str(synth_root), '--out', str(out), '--split', 'unseen',
                 '--json']) == 0  # fmt: skip
    report = json.loads(capsys.readouterr().out)
    assert report['scenes'] == ['000003'] and report['views'] == 126 and report['bag_ok']
    ds = SceneBagDataset(out, images=False)
    assert ds.splits == {'seen': [], 'unseen': ['000003']}
    assert main(['scenes', 'to-bag', str(synth_root), '--out', str(out)]) == 2
    assert 'exists' in capsys.readouterr().err
    bad = main(['scenes', 'to-bag', str(synth_root), '--out', str(tmp_path / 'x'), '--split',
                'unseen', '--scenes', '000001'])  # fmt: skip
    assert bad == 2 and '000001' in capsys.readouterr().err


def _replay(cwd: Path, *args: str) -> dict:
    env = {**os.environ, 'BILINEAR_AOD_DATA': str(cwd / 'no-such-dataset')}
    done = subprocess.run(
        [sys.executable, '-m', 'bilinear_aod', 'replay', '--json', *args],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout)


def _same_episodes(bag: Path, want: list) -> None:
    got = sorted(iter_episodes(bag), key=lambda e: e.episode_id)
    assert [(e.scene_id, e.view_indices, e.actions, e.success, e.path_length) for e in got] == [
        (r.scene_id, list(r.views), list(r.actions), r.success, r.path_length) for r in want
    ]
    assert all(e.trainable for e in got)


@pytest.mark.slow
def test_replaying_a_checkpoint_equals_in_process_evaluation_episode_by_episode(
    scene_bag: Path, synth_root: Path, tiny_checkpoint: Path, tmp_path: Path
) -> None:
    from bilinear_aod.agents.checkpoint import load_policy

    report = _replay(
        tmp_path, '--bag', str(scene_bag), '--checkpoint', str(tiny_checkpoint),
        '--split', 'unseen', '--episodes', '50', '--out', 'replayed',
    )  # fmt: skip
    assert report['agree'] and report['bag_ok'], report['mismatches'][:3]
    env = make_aod_env(synth_root, split='unseen', image_size=32)  # the dataset folder
    run = evaluate(env, QPolicy(load_policy(tiny_checkpoint)))
    want = EvalResult(run.policy, 'unseen', 'map', run.episodes[:50])
    (graph,) = report['graph']
    assert graph['policy'] == 'bilinear' and graph['counted'] == want.n == 50
    assert graph['sr'] == pytest.approx(want.sr) and graph['apl'] == pytest.approx(want.apl)
    assert len({a for r in want.episodes for a in r.actions}) > 3  # the image matters
    _same_episodes(tmp_path / 'replayed', want.episodes)


@pytest.mark.slow
def test_replaying_the_random_policy_with_a_seed_equals_in_process_evaluation(
    scene_bag: Path, synth_root: Path, tmp_path: Path
) -> None:
    # composed: the server, the detector and the policy in one process, the recorder apart
    report = _replay(
        tmp_path, '--bag', str(scene_bag), '--behaviour', 'random', '--seed', '5',
        '--episodes', '60', '--out', 'replayed', '--compose',
    )  # fmt: skip
    container = tmp_path / report['logs'] / 'viewpoint_server.log'
    assert 'messages handed over in process' in container.read_text()
    assert not (tmp_path / report['logs'] / 'policy.log').exists()
    assert report['agree'], report['mismatches'][:3]
    env = make_aod_env(synth_root, split='all')
    want = evaluate(env, make_baseline('random', env, 5), seed=5).episodes[:60]
    assert report['in_process']['episodes'] == 60
    assert report['graph'][0]['sr'] == pytest.approx(np.mean([r.success for r in want]))
    _same_episodes(tmp_path / 'replayed', want)
