"""The synthetic generator: BOP layout, annotations that match the render, determinism."""

from __future__ import annotations

from dataclasses import replace
import hashlib
import json
from pathlib import Path

from conftest import TINY_SYNTH
import cv2
import numpy as np
import pytest

from bilinear_aod.detection import DetectorStub
from bilinear_aod.scenes import load_dataset, load_scene
from bilinear_aod.scenes.synth import TARGET_IDS, SynthConfig, generate_dataset, patch_places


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


def test_every_scene_meets_the_identifiability_ranges(synth_root):
    ds = load_dataset(synth_root)
    det = DetectorStub()
    lo_n, hi_n = TINY_SYNTH.map_patch_views
    lo, hi = TINY_SYNTH.side_identifiable_range
    for scene in ds:
        first, *others = ds.targets(scene.scene_id)
        n = int(det.identifiable_mask(scene, first).sum())
        assert lo_n <= n <= hi_n, (scene.scene_id, first, n)
        for target in others:
            frac = det.identifiable_mask(scene, target).mean()
            assert lo <= frac <= hi, (scene.scene_id, target, frac)


def test_version_1_still_meets_its_range(tmp_path):
    cfg = SynthConfig(n_scenes=1, n_seen=1, image_size=32, azimuth_step_deg=20.0, version=1)
    ds = load_dataset(generate_dataset(tmp_path, cfg, jobs=1, progress=False))
    assert json.loads((ds.root / 'synth.json').read_text())['version'] == 1
    det = DetectorStub()
    lo, hi = cfg.identifiable_range
    for scene in ds:
        for target in ds.targets(scene.scene_id):
            assert lo <= det.identifiable_mask(scene, target).mean() <= hi


def test_patch_places_are_stratified():
    places = patch_places(SynthConfig(n_scenes=20))
    rows = np.bincount([r for r, _ in places], minlength=7)
    assert rows.max() - rows.min() <= 1  # every elevation as often as the others, +-1
    sectors = sorted(int(f // (2 * np.pi / 20)) for _, f in places)
    assert sectors == list(range(20))  # one house facing per twentieth of the circle
    assert places == patch_places(SynthConfig(n_scenes=20))
    assert places != patch_places(SynthConfig(n_scenes=20, seed=1))


def test_the_map_patch_faces_the_house_front(synth_root):
    ds = load_dataset(synth_root)
    det = DetectorStub()
    places = patch_places(TINY_SYNTH)
    for number, scene in enumerate(ds, start=1):
        row, facing = places[number - 1]
        (view,) = np.flatnonzero(det.identifiable_mask(scene, ds.targets(scene.scene_id)[0]))
        v = scene.views[int(view)]
        gap = (v.azimuth_deg - np.degrees(facing) + 180.0) % 360.0 - 180.0
        assert abs(gap) <= 20.0, (scene.scene_id, v, np.degrees(facing))
        assert abs(v.row - row) <= 1, (scene.scene_id, v, row)


def test_full_masks_and_object_boxes(synth_root):
    folder = synth_root / 'test_primesense' / '000001'
    info = json.loads((folder / 'scene_gt_info.json').read_text())
    checked = 0
    for image_id in ('0', '40', '90'):
        for inst, ann in enumerate(info[image_id]):
            path = folder / 'mask' / f'{int(image_id):06d}_{inst:06d}.png'
            if ann['px_count_all'] == 0:
                assert not path.exists() and ann['bbox_obj'] == [-1, -1, -1, -1]
                continue
            whole = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE) > 0
            assert int(whole.sum()) == ann['px_count_all']
            ys, xs = np.nonzero(whole)
            assert ann['bbox_obj'] == [
                int(xs.min()),
                int(ys.min()),
                int(xs.max() - xs.min() + 1),
                int(ys.max() - ys.min() + 1),
            ]
            visib = folder / 'mask_visib' / f'{int(image_id):06d}_{inst:06d}.png'
            if visib.exists():  # the visible part lies inside the whole silhouette
                seen = cv2.imread(str(visib), cv2.IMREAD_GRAYSCALE) > 0
                assert not (seen & ~whole).any()
            checked += 1
    assert checked > 10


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


def test_non_square_images_keep_the_horizontal_view_and_load(tmp_path):
    cfg = SynthConfig(
        n_scenes=1, n_seen=0, image_size=40, image_height=30, azimuth_step_deg=20.0, seed=2
    )
    root = generate_dataset(tmp_path, cfg, jobs=1, progress=False)
    camera = json.loads((root / 'camera.json').read_text())
    assert (camera['width'], camera['height'], camera['cy']) == (40, 30, 15.0)
    scene = load_dataset(root).scene('000001')
    assert scene.image_shape == (30, 40)
    assert scene.image(0).shape == (30, 40, 3)
    K = np.array(scene.camera(0).K)
    assert (K[0, 2], K[1, 2]) == (20.0, 15.0)
    # the same camera as the square render, cropped: its focal length is the square one's
    square = json.loads(
        (
            generate_dataset(
                tmp_path / 'sq', replace(cfg, image_height=None), jobs=1, progress=False
            )
            / 'camera.json'
        ).read_text()
    )
    assert camera['fx'] == pytest.approx(square['fx'])


def test_bad_settings():
    with pytest.raises(ValueError, match='n_seen'):
        SynthConfig(n_scenes=2, n_seen=3)
    with pytest.raises(ValueError, match='identifiable_range'):
        SynthConfig(identifiable_range=(0.5, 0.2))
    with pytest.raises(ValueError, match='version'):
        SynthConfig(version=3)
    with pytest.raises(ValueError, match='image_height'):
        SynthConfig(image_height=8)
    with pytest.raises(ValueError, match='map_patch_views'):
        SynthConfig(map_patch_views=(2, 1))
