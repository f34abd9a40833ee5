"""The synthetic generator: BOP layout, annotations that match the render, determinism."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from conftest import TINY_SYNTH
import cv2
import numpy as np
import pytest

from bilinear_aod.detection import DetectorStub
from bilinear_aod.scenes import load_dataset, load_scene
from bilinear_aod.scenes.synth import TARGET_IDS, SynthConfig, generate_dataset


def _digest(root: Path) -> str:
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob('*') if p.is_file()):
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def test_layout_and_metadata(synth_root):
    ds = load_dataset(synth_root)
    assert ds.scene_ids == ['000001', '000002', '000003']
    assert ds.splits == {'seen': ['000001', '000002'], 'unseen': ['000003']}
    for sid in ds.scene_ids:
        assert ds.targets(sid) == TARGET_IDS
        folder = synth_root / 'test_primesense' / sid
        for name in ('scene_camera.json', 'scene_gt.json', 'scene_gt_info.json'):
            assert (folder / name).is_file()
        assert len(list((folder / 'rgb').glob('*.png'))) == 126
        assert len(list((folder / 'depth').glob('*.png'))) == 126
    meta = json.loads((synth_root / 'synth.json').read_text())
    assert meta['config']['seed'] == TINY_SYNTH.seed


def test_annotations_match_the_masks(synth_root):
    scene = load_dataset(synth_root).scene('000001')
    for view in scene.views[::9]:
        for ann in scene.annotations[view.image_id]:
            mask = scene.visible_mask(view.index, ann.obj_id)
            if ann.px_count_visib:
                # The best-visible instance of that id is this one or another of the same id.
                best = scene.annotation(view.index, ann.obj_id)
                assert mask.sum() == best.px_count_visib
                ys, xs = np.nonzero(mask)
                assert list(best.bbox_visib) == [
                    xs.min(),
                    ys.min(),
                    xs.max() - xs.min() + 1,
                    ys.max() - ys.min() + 1,
                ]
            assert 0.0 <= ann.visib_fract <= 1.0


def test_depth_is_consistent_with_the_camera(synth_root):
    scene = load_dataset(synth_root).scene('000002')
    view = scene.views[70]
    depth = scene.depth(view.index)
    dist = np.linalg.norm(scene.camera(view.index).center)
    assert depth.shape == scene.image_shape
    hit = depth > 0
    assert hit.mean() > 0.5  # the table fills most of the image
    assert 0.5 * dist < np.median(depth[hit]) < 1.5 * dist


def test_every_scene_meets_the_identifiability_range(synth_root):
    ds = load_dataset(synth_root)
    det = DetectorStub()
    lo, hi = TINY_SYNTH.identifiable_range
    for scene in ds:
        for target in ds.targets(scene.scene_id):
            frac = det.identifiable_mask(scene, target).mean()
            assert lo <= frac <= hi, (scene.scene_id, target, frac)


def test_same_seed_same_bytes_any_job_count(tmp_path):
    cfg = SynthConfig(n_scenes=2, n_seen=1, image_size=32, azimuth_step_deg=20.0, seed=3)
    a = generate_dataset(tmp_path / 'a', cfg, jobs=1, progress=False)
    b = generate_dataset(tmp_path / 'b', cfg, jobs=2, progress=False)
    assert _digest(a) == _digest(b)
    c = generate_dataset(
        tmp_path / 'c',
        SynthConfig(n_scenes=1, n_seen=1, image_size=32, azimuth_step_deg=20.0, seed=4),
        jobs=1,
        progress=False,
    )
    img_a = cv2.imread(str(a / 'test_primesense/000001/rgb/000000.png'))
    img_c = cv2.imread(str(c / 'test_primesense/000001/rgb/000000.png'))
    assert not np.array_equal(img_a, img_c)


@pytest.mark.slow
def test_504_view_scene_loads_as_126(tmp_path):
    cfg = SynthConfig(n_scenes=1, n_seen=1, image_size=24, seed=1)
    root = generate_dataset(tmp_path, cfg, jobs=1, progress=False)
    folder = root / 'test_primesense' / '000001'
    assert len(list((folder / 'rgb').glob('*.png'))) == 504
    scene = load_scene(folder)
    assert len(scene.views) == 126
    # Every fourth image of a ring (image ids are ring * 72 + k).
    assert [v.image_id for v in scene.views[:3]] == [0, 4, 8]


def test_bad_settings():
    with pytest.raises(ValueError, match='n_seen'):
        SynthConfig(n_scenes=2, n_seen=3)
    with pytest.raises(ValueError, match='identifiable_range'):
        SynthConfig(identifiable_range=(0.5, 0.2))
