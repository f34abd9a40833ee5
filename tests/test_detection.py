"""The detector stub's score: monotone, thresholded, reproducible, the same on any scene."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st
import numpy as np
import pytest

from bilinear_aod.detection import DetectorConfig, DetectorStub, oriented_box

fractions = st.floats(0.0, 1.0)


@given(fractions, fractions, st.floats(0.0, 0.05))
def test_clean_score_is_monotone_in_visibility(v1, v2, area):
    det = DetectorStub()
    lo, hi = sorted((v1, v2))
    assert det.clean_score(lo, area) <= det.clean_score(hi, area) + 1e-12


def test_score_limits():
    det = DetectorStub(DetectorConfig(noise_std=0.0))
    assert det.score('s', 0, 1, 0.0, 0.1) == 0.0
    assert det.score('s', 0, 1, 0.9, 0.0) == 0.0
    assert det.score('s', 0, 1, 1.0, 0.05) > 0.99
    assert det.score('s', 0, 1, 0.2, 0.05) == 0.0  # below visib_low
    assert 0.0 < det.score('s', 0, 1, 0.55, 0.05) < 0.9


def test_noise_is_reproducible_and_varies_by_key():
    det = DetectorStub()
    a = [det.score('000001', v, 3, 0.7, 0.01) for v in range(30)]
    b = [DetectorStub().score('000001', v, 3, 0.7, 0.01) for v in range(30)]
    assert a == b
    assert len(set(a)) > 20
    other_seed = DetectorStub(DetectorConfig(seed=1))
    assert [other_seed.score('000001', v, 3, 0.7, 0.01) for v in range(30)] != a


def test_identified_flag_follows_the_threshold(tless_scene):
    from bilinear_aod.scenes import load_scene

    scene = load_scene(tless_scene[0])
    strict = DetectorStub(DetectorConfig(visib_low=0.92, visib_high=1.0, noise_std=0.0))
    loose = DetectorStub(DetectorConfig(threshold=0.05, noise_std=0.0))
    # obj 5 covers 30 px of a 64 px image at visib 0.9 from azimuths below 180.
    assert loose.identifiable_mask(scene, 5).sum() == 63
    assert strict.identifiable_mask(scene, 5).sum() == 0
    assert not loose.identifiable_mask(scene, 9).any()  # never visible
    dets = loose.detect(scene, 3)
    assert [d.obj_id for d in dets] == [5, 9]
    assert dets[0].identified and not dets[1].identified
    # minAreaRect spans pixel centres: a 4 x 4 block is 3 x 3.
    assert dets[0].box[2:4] == pytest.approx((3.0, 3.0))


def test_oriented_box_of_a_rotated_rectangle():
    import cv2

    mask = np.zeros((64, 64), np.uint8)
    pts = cv2.boxPoints(((32, 30), (30, 10), 30.0))
    cv2.fillConvexPoly(mask, np.round(pts).astype(np.int32), 1)
    cx, cy, w, h, angle = oriented_box(mask.astype(bool))
    assert (cx, cy) == pytest.approx((32, 30), abs=1.0)
    assert sorted((w, h)) == pytest.approx([10, 30], abs=2.0)
    assert oriented_box(np.zeros((5, 5), bool)) == (0.0, 0.0, 0.0, 0.0, 0.0)


def test_bad_config():
    with pytest.raises(ValueError, match='threshold'):
        DetectorConfig(threshold=1.5)
    with pytest.raises(ValueError, match='visib_low'):
        DetectorConfig(visib_low=0.9, visib_high=0.5)
