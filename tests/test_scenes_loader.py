"""The BOP loader: grid from poses, lazy images, annotations, and every malformed input."""

from __future__ import annotations

import json
from pathlib import Path
import shutil

import numpy as np
import pytest

from _tless_fixture import build_scene, color_of
from bilinear_aod.scenes import (
    GRID,
    ImageCache,
    SceneFileError,
    SceneFormatError,
    ViewGridError,
    load_dataset,
    load_scene,
    load_scenes,
)


def test_504_views_become_the_126_grid_by_pose(tless_scene):
    folder, truth = tless_scene
    scene = load_scene(folder)
    assert len(scene.views) == 126
    assert [v.index for v in scene.views] == list(range(126))
    for view in scene.views:
        elev, az = truth[view.image_id]
        assert elev == 15 + 10 * view.row
        assert az == pytest.approx(20.0 * view.col)
        assert abs(view.elevation_deg - elev) <= 1.5
        # The image really is the one made for that cell.
        assert tuple(scene.image(view.index)[0, 0]) == color_of(elev, az)


def test_image_ids_are_not_in_grid_order(tless_scene):
    scene = load_scene(tless_scene[0])
    ids = [v.image_id for v in scene.views]
    assert ids != sorted(ids)


def test_126_view_scene_is_taken_as_is(tmp_path):
    truth = build_scene(tmp_path / '000002', n_az=18, jitter_deg=0.5, seed=3)
    scene = load_scene(tmp_path / '000002')
    assert sorted(v.image_id for v in scene.views) == sorted(truth)


def test_annotations_and_masks(tless_scene):
    scene = load_scene(tless_scene[0])
    left = scene.views[GRID.index(2, 3)]  # azimuth 60: obj 5 visible
    right = scene.views[GRID.index(2, 12)]  # azimuth 240: not
    assert scene.object_ids == (5, 7, 9)
    assert scene.visib_fract(left.index, 5) == pytest.approx(0.9)
    assert scene.visib_fract(right.index, 5) == 0.0
    assert scene.visib_fract(left.index, 7) == 0.0  # not annotated below the top ring
    assert scene.visib_fract(GRID.index(6, 1), 7) == pytest.approx(0.5)
    assert scene.visib_fract(left.index, 42) == 0.0  # an object the scene does not have
    assert scene.visible_mask(left.index, 5).sum() == 16
    assert not scene.visible_mask(right.index, 5).any()
    assert scene.visible_mask(left.index, 42).shape == scene.image_shape


def test_moves_come_from_the_grid(tless_scene):
    scene = load_scene(tless_scene[0])
    assert scene.move(GRID.index(0, 0), 'left') == GRID.index(0, 17)
    assert scene.move(GRID.index(6, 4), 'up', 3) == GRID.index(6, 4)


def test_image_cache_respects_its_bound(tless_scene):
    cache = ImageCache(max_bytes=8 * 8 * 3 * 5)
    scene = load_scene(tless_scene[0], cache=cache)
    for v in range(40):
        scene.image(v)
        assert cache.nbytes <= cache.max_bytes
    first = scene.image(39)
    assert scene.image(39) is first  # a hit
    with pytest.raises(ValueError):
        first[0, 0, 0] = 1  # cached arrays are read-only


def test_load_scenes_and_dataset_defaults(tmp_path):
    split = tmp_path / 'test_primesense'
    for i in (1, 2, 3, 4):
        build_scene(split / f'{i:06d}', n_az=18, seed=i)
    scenes = load_scenes(split)
    assert [s.scene_id for s in scenes] == ['000001', '000002', '000003', '000004']
    ds = load_dataset(tmp_path)
    assert ds.splits == {'seen': ['000001', '000002', '000003'], 'unseen': ['000004']}
    assert ds.targets('000001') == (5, 7, 9)  # no targets.json: every object


# -- malformed input ----------------------------------------------------------------------


@pytest.fixture
def scene_copy(tless_scene, tmp_path) -> Path:
    dst = tmp_path / '000001'
    shutil.copytree(tless_scene[0], dst)
    return dst


def _edit(path: Path, fn) -> None:
    data = json.loads(path.read_text())
    fn(data)
    path.write_text(json.dumps(data))


def test_missing_folder_and_file(tmp_path, scene_copy):
    with pytest.raises(SceneFileError, match='does not exist'):
        load_scene(tmp_path / 'nope')
    (scene_copy / 'scene_gt_info.json').unlink()
    with pytest.raises(SceneFileError, match=r'scene_gt_info\.json: file is missing'):
        load_scene(scene_copy)


def test_malformed_json_names_file_and_line(scene_copy):
    path = scene_copy / 'scene_gt.json'
    path.write_text(path.read_text()[:-40])
    with pytest.raises(SceneFormatError, match=r'scene_gt\.json: malformed JSON at line 1'):
        load_scene(scene_copy)


def test_inconsistent_image_ids(scene_copy):
    _edit(scene_copy / 'scene_gt.json', lambda d: d.pop('17'))
    with pytest.raises(
        SceneFormatError, match=r'scene_gt\.json: image ids disagree.*missing \[17\]'
    ):
        load_scene(scene_copy)


def test_parallel_lists_must_match(scene_copy):
    _edit(scene_copy / 'scene_gt_info.json', lambda d: d['3'].pop())
    with pytest.raises(SceneFormatError, match='image 3 has 1 entries but scene_gt.json has 2'):
        load_scene(scene_copy)


def test_missing_pose_fields(scene_copy):
    _edit(scene_copy / 'scene_camera.json', lambda d: d['5'].pop('cam_R_w2c'))
    with pytest.raises(SceneFormatError, match='image 5 has no cam_R_w2c'):
        load_scene(scene_copy)


def test_bad_rotation(scene_copy):
    _edit(scene_copy / 'scene_camera.json', lambda d: d['8'].update(cam_R_w2c=[1] * 9))
    with pytest.raises(SceneFormatError, match='image 8: cam_R_w2c is not a rotation'):
        load_scene(scene_copy)


def test_out_of_range_annotation(scene_copy):
    _edit(scene_copy / 'scene_gt_info.json', lambda d: d['2'][0].update(visib_fract=1.7))
    with pytest.raises(SceneFormatError, match='image 2, instance 0'):
        load_scene(scene_copy)


def test_pose_off_every_ring_names_the_image(scene_copy):
    from _tless_fixture import camera_pose

    R, t = camera_pose(20.0, 40.0)  # between the 15 and 25 degree rings
    _edit(
        scene_copy / 'scene_camera.json',
        lambda d: d['11'].update(cam_R_w2c=R.ravel().tolist(), cam_t_w2c=t.tolist()),
    )
    with pytest.raises(ViewGridError, match='fit none of the rings.*image ids: 11'):
        load_scene(scene_copy)


def test_azimuth_off_the_spacing_names_the_image(scene_copy, tless_scene):
    from _tless_fixture import camera_pose

    truth = tless_scene[1]
    image_id = next(i for i, (e, a) in truth.items() if e == 45 and a == 100.0)
    R, t = camera_pose(45.0, 102.5)
    _edit(
        scene_copy / 'scene_camera.json',
        lambda d: d[str(image_id)].update(cam_R_w2c=R.ravel().tolist(), cam_t_w2c=t.tolist()),
    )
    with pytest.raises(ViewGridError, match=rf'ring at 45 degrees.*image ids: {image_id}$'):
        load_scene(scene_copy)


def test_missing_grid_cell(tmp_path):
    folder = tmp_path / '000003'
    truth = build_scene(folder, n_az=18, seed=5)
    image_id = next(i for i, (e, a) in truth.items() if e == 35 and a == 80.0)
    for name in ('scene_camera.json', 'scene_gt.json', 'scene_gt_info.json'):
        _edit(folder / name, lambda d: d.pop(str(image_id)))
    with pytest.raises(ViewGridError, match='ring at 35 degrees has 17 images'):
        load_scene(folder)


def test_missing_rgb_file_is_named(scene_copy):
    scene = load_scene(scene_copy)
    victim = scene.views[40].image_id
    (scene_copy / 'rgb' / f'{victim:06d}.png').unlink()
    with pytest.raises(
        SceneFileError, match=rf'rgb/{victim:06d}\.png: no image file for image id'
    ):
        load_scene(scene_copy)


def test_missing_mask_of_visible_object(scene_copy):
    scene = load_scene(scene_copy)
    view = scene.views[GRID.index(1, 2)]
    (scene_copy / 'mask_visib' / f'{view.image_id:06d}_000000.png').unlink()
    with pytest.raises(SceneFileError, match='mask file is missing'):
        scene.visible_mask(view.index, 5)


def test_bad_splits_and_targets(tmp_path):
    split = tmp_path / 'test_primesense'
    build_scene(split / '000001', n_az=18)
    (tmp_path / 'splits.json').write_text('{"seen": ["000001"], "unseen": ["000099"]}')
    with pytest.raises(SceneFormatError, match=r'splits\.json: "unseen" names scenes not in'):
        load_dataset(tmp_path)
    (tmp_path / 'splits.json').write_text('{"seen": ["000001"], "unseen": []}')
    (tmp_path / 'targets.json').write_text('{"000001": []}')
    with pytest.raises(SceneFormatError, match='expected a non-empty list of object ids'):
        load_dataset(tmp_path)


def test_empty_dataset_folder(tmp_path):
    with pytest.raises(SceneFileError, match='holds no BOP scene folders'):
        load_dataset(tmp_path)
    with pytest.raises(SceneFileError, match='scenes synth'):
        load_dataset(tmp_path / 'missing')


def test_cameras_in_a_tilted_world_frame(tmp_path):
    """With ``up='auto'`` the grid follows the cameras, whatever the world frame's axes."""
    folder = tmp_path / '000001'
    truth = build_scene(folder, n_az=18, jitter_deg=0.3)
    # Rotate the world by 30 degrees about x: R_w2c' = R_w2c @ Rx^T.
    a = np.radians(30)
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])

    def tilt(d):
        for v in d.values():
            v['cam_R_w2c'] = (np.array(v['cam_R_w2c']).reshape(3, 3) @ rx.T).ravel().tolist()

    _edit(folder / 'scene_camera.json', tilt)
    scene = load_scene(folder)
    assert np.allclose(scene.up_axis, rx @ [0, 0, 1], atol=0.02)
    rows = {v.image_id: v.row for v in scene.views}
    assert all(truth[i][0] == 15 + 10 * r for i, r in rows.items())
