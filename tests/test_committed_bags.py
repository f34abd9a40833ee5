"""The bags kept in ``bags/`` still read: a change of the bag format that breaks them fails here.

``bags/synth3_scenes`` is a scene bag of the three 64 x 64 synthetic scenes of the test set;
``bags/synth3_random`` is six random-policy episodes recorded from it through the four node
processes (``bags/README.md`` has the commands). Nothing here regenerates them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bilinear_aod.detection import DetectorStub
from bilinear_aod.envs import make_observation
from bilinear_aod.episodes import (
    BagReader,
    check_bag,
    episode_stats,
    iter_episodes,
    iter_transitions,
    read_metadata,
)
from bilinear_aod.episodes.scene_bag import BagSceneSource, SceneBagDataset

BAGS = Path(__file__).resolve().parent.parent / 'bags'
SCENES = BAGS / 'synth3_scenes'
EPISODES = BAGS / 'synth3_random'
SCENE_IDS = ['000001', '000002', '000003']


@pytest.mark.parametrize('bag', [SCENES, EPISODES], ids=lambda p: p.name)
def test_the_committed_bag_checks_ok_and_matches_its_metadata(bag: Path) -> None:
    report = check_bag(bag)
    assert report.ok, report.describe()
    meta = read_metadata(bag)
    assert meta.version == 9 and meta.storage_identifier == 'mcap'
    with BagReader(bag) as reader:
        assert not reader.damaged and not reader.schema_problems()
        assert reader.message_count == meta.message_count
        counts = {t: i.message_count for t, i in reader.topics.items()}
    assert counts == {t.name: t.message_count for t in meta.topics}


def test_the_scene_bag_serves_every_view_of_its_scenes() -> None:
    source = BagSceneSource(SCENES)
    assert source.scene_ids() == SCENE_IDS
    truth = SceneBagDataset(SCENES)
    assert truth.splits == {'seen': SCENE_IDS[:2], 'unseen': SCENE_IDS[2:]}
    for sid in SCENE_IDS:
        assert source.n_views(sid) == 126
        scene = truth.scene(sid)
        assert scene.image_shape == (64, 64) and truth.targets(sid)
        stamps = set()
        for index in range(126):
            view = source.view(sid, index)
            assert view.image.shape == (64, 64, 3) and view.image.dtype == np.uint8
            np.testing.assert_array_equal(scene.image(index), view.image)
            assert view.image_id == scene.view(index).image_id
            stamps.add(view.image.tobytes())
        assert len(stamps) == 126  # every view its own image
        # every target is identifiable somewhere and hidden somewhere: a task to solve
        stub = DetectorStub()
        for target in truth.targets(sid):
            mask = stub.identifiable_mask(scene, target)
            assert 0 < mask.sum() < 126


def test_the_episode_bag_rebuilds_its_episodes_from_the_scene_bag_views() -> None:
    episodes = sorted(iter_episodes(EPISODES), key=lambda e: e.episode_id)
    assert len(episodes) == 6 and all(e.trainable for e in episodes), [
        e.problems for e in episodes
    ]
    assert {e.outcome.value for e in episodes} == {'success', 'failure'}
    (stats,) = episode_stats(episodes).values()
    assert stats.policy == 'random' and stats.counted == 6
    source, truth = BagSceneSource(SCENES), SceneBagDataset(SCENES, images=False)
    stub = DetectorStub()
    for ep in episodes:
        assert len(ep.views) == ep.path_length + 1 == len(ep.actions) + 1
        for view in ep.views:
            # the recorded image is the scene bag's view, the detection the stub's on it
            np.testing.assert_array_equal(
                view.image, source.view(ep.scene_id, view.view_index).image
            )
            want = stub.detect(truth.scene(ep.scene_id), view.view_index)
            det = view.detection
            assert list(det.object_ids) == [d.obj_id for d in want]
            assert list(det.identified) == [d.identified for d in want]
            np.testing.assert_allclose(det.scores, [d.score for d in want], rtol=1e-6, atol=1e-6)
    transitions = list(iter_transitions(EPISODES, lambda img, det, ep: make_observation(img, 32)))
    assert len(transitions) == sum(e.path_length for e in episodes)
    assert all(t.obs.shape == (3, 32, 32) for t in transitions)
    assert (
        sum(t.reward for t in transitions) == stats.outcomes['success'] - stats.outcomes['failure']
    )
