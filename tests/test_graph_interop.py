"""Fast DDS (ROS 2 Jazzy's default middleware underneath) against the running node graph.

A Fast DDS C++ participant (``interop/aod_fastdds``, built by ``.ci/interop_setup.sh``)
receives ``/aod/image``, ``/aod/viewpoint`` and ``/aod/next_view`` from the viewpoint server,
detector and policy processes with the right contents, and a ``ViewRequest`` it publishes is
served by our viewpoint server.
"""

from __future__ import annotations

import os
from pathlib import Path
import time
from typing import Any
import zlib

import pytest
from test_interop import FASTDDS, REPO, fastdds_pub_view_request, fastdds_sub

from bilinear_aod.envs import make_aod_env
from bilinear_aod.envs.baselines import make_baseline
from bilinear_aod.evaluate import evaluate
from bilinear_aod.graph import dds
from bilinear_aod.graph.launch import GraphLauncher
from bilinear_aod.interfaces import messages as m
from bilinear_aod.scenes.dataset import Dataset

pytestmark = [
    pytest.mark.interop,
    pytest.mark.skipif(
        not os.access(FASTDDS, os.X_OK),
        reason=f'{FASTDDS.relative_to(REPO)} is not built: run bash .ci/interop_setup.sh',
    ),
]


def _by_topic(records: list[dict[str, Any]], topic: str) -> list[dict[str, Any]]:
    return [r['msg'] for r in records if r['topic'] == topic]


@pytest.mark.slow
def test_fastdds_receives_the_graphs_images_and_next_views(
    launcher: GraphLauncher, synth_root: Path, tmp_path: Path
) -> None:
    episodes = 4
    env = make_aod_env(synth_root, split='unseen')
    want = evaluate(env, make_baseline('oracle', env, 0)).episodes[:episodes]
    views = [(r.scene_id, v) for r in want for v in r.views]
    moves = sum(r.path_length for r in want)
    sub = fastdds_sub(
        launcher.domain_id, ['image', 'viewpoint', 'next_view'], count=2 * len(views) + moves
    )
    try:
        launcher.start('viewpoint-server', {'data': str(synth_root)})
        launcher.start('detector', {'data': str(synth_root)})
        launcher.start(
            'policy',
            {
                'data': str(synth_root),
                'behaviour': 'oracle',
                'episodes': episodes,
                'exit_when_done': True,
                'wait_for_recorder': False,
                'start_delay_s': 1.5,
                'journal': str(tmp_path / 'journal.json'),
            },
        )
        assert launcher.wait('policy', 120) == 0, launcher.nodes['policy'].log()[-2000:]
        sub.wait_for('done', timeout=60)
    finally:
        status = sub.finish()
    assert status == 0, sub.stderr()
    samples = sub.samples()
    images = _by_topic(samples, '/aod/image')
    viewpoints = _by_topic(samples, '/aod/viewpoint')
    assert len(images) == len(viewpoints) == len(views)
    dataset = Dataset(synth_root)
    for image, vp, (scene_id, index) in zip(images, viewpoints, views):
        assert (vp['scene_id'], vp['index']) == (scene_id, index)
        assert image['stamp'] == vp['stamp'] and image['encoding'] == 'rgb8'
        pixels = dataset.scene(scene_id).image(index)
        assert (image['height'], image['width']) == pixels.shape[:2]
        assert image['data_size'] == pixels.size
        assert image['data_crc32'] == zlib.crc32(pixels.tobytes())
    next_views = _by_topic(samples, '/aod/next_view')
    expected = [
        (k + 1, r.views[k], r.actions[k], r.views[k + 1])
        for r in want
        for k in range(r.path_length)
    ]
    got = [
        (n['step'], n['current_index'], n['action_id'], n['requested_index']) for n in next_views
    ]
    assert got == expected
    assert all(n['q_values'] == [] for n in next_views)  # the oracle has none


@pytest.mark.slow
def test_a_view_request_from_fastdds_is_served(launcher: GraphLauncher, synth_root: Path) -> None:
    scene_id = Dataset(synth_root).splits['unseen'][0]
    launcher.start('viewpoint-server', {'data': str(synth_root)})
    got: dict[str, list[Any]] = {'image': [], 'viewpoint': [], 'episode': []}
    with dds.Bus('interop_watch', domain_id=launcher.domain_id) as bus:
        subs = [bus.subscribe(name, items.append) for name, items in got.items()]
        for sub in subs[:2]:  # the server is up and will reach us before Fast DDS asks it
            assert sub.wait_for_publishers(1, 60), launcher.nodes['viewpoint_server'].log()
        # Waiting for the server's writers on our side does not mean they have matched our
        # readers yet (discovery runs both ways, at its own pace on a loaded machine), and a
        # VOLATILE sample written before that is gone. So: three requests a round (steps 3, 4,
        # 5), and up to three rounds, each a new Fast DDS participant, until one is served.
        statuses: list[int] = []
        for _round in range(3):
            pub = fastdds_pub_view_request(
                launcher.domain_id, scene=scene_id, index=42, episode='ep-fastdds', step=3, count=3
            )
            try:
                # a served request is answered in milliseconds; a round that is not served
                # lost its requests to discovery, and the next round's new participant retries
                deadline = time.monotonic() + 8
                while not (got['image'] and got['viewpoint']) and time.monotonic() < deadline:
                    bus.spin_once(0.5)
                pub.wait_for('done', timeout=30)
            finally:
                statuses.append(pub.finish())
            assert statuses[-1] == 0, (pub.lines[-3:], pub.stderr())
            if got['image'] and got['viewpoint']:
                break
    assert got['viewpoint'], (got['episode'], pub.lines, launcher.nodes['viewpoint_server'].log())
    images = {m.stamp_ns(i): i for i in got['image']}
    pairs = [(vp, images[m.stamp_ns(vp)]) for vp in got['viewpoint'] if m.stamp_ns(vp) in images]
    assert pairs, 'no viewpoint arrived with the image of the same stamp'
    vp, image = pairs[0]
    assert (vp.episode_id, vp.scene_id, vp.index) == ('ep-fastdds', scene_id, 42)
    assert vp.step in (3, 4, 5)
    pixels = Dataset(synth_root).scene(scene_id).image(42)
    assert zlib.crc32(m.image_array(image).tobytes()) == zlib.crc32(pixels.tobytes())
