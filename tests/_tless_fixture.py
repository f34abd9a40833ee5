"""A hand-built T-LESS-like scene folder: 504 views, shuffled image ids, jittered poses.

Images are tiny solid colours that encode the (elevation, azimuth) they were made for, so a
test can check that the loader put every image in the right grid cell.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np


def camera_pose(
    elev_deg: float, az_deg: float, dist: float = 650.0
) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera ``R, t`` of a camera on the sphere looking at the origin (z up)."""
    e, a = math.radians(elev_deg), math.radians(az_deg)
    center = dist * np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    forward = -center / np.linalg.norm(center)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R = np.stack([right, down, forward], axis=0)
    return R, -R @ center


def color_of(elev_deg: float, az_deg: float) -> tuple[int, int, int]:
    """The RGB colour the fixture paints the image of a view with."""
    return (int(elev_deg), int(az_deg) // 2, 7)


def build_scene(
    folder: Path,
    n_az: int = 72,
    elevations: tuple[float, ...] = (15, 25, 35, 45, 55, 65, 75),
    jitter_deg: float = 1.0,
    seed: int = 0,
    size: int = 8,
    shuffle: bool = True,
) -> dict[int, tuple[float, float]]:
    """Write a scene folder and return image id -> the nominal (elevation, azimuth).

    Two objects are annotated in every image: obj 5 visible from azimuths below 180 degrees,
    obj 9 never visible; obj 7 is annotated only in the top ring.
    """
    rng = np.random.default_rng(seed)
    for sub in ('rgb', 'depth', 'mask_visib'):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    nominal = [(e, k * 360.0 / n_az) for e in elevations for k in range(n_az)]
    ids = rng.permutation(len(nominal)) if shuffle else np.arange(len(nominal))
    cams, gts, infos, truth = {}, {}, {}, {}
    for (elev, az), image_id in zip(nominal, ids):
        image_id = int(image_id)
        je, ja = rng.uniform(-jitter_deg, jitter_deg, size=2)
        R, t = camera_pose(elev + je, az + ja)
        cams[str(image_id)] = {
            'cam_K': [500.0, 0.0, size / 2, 0.0, 500.0, size / 2, 0.0, 0.0, 1.0],
            'cam_R_w2c': R.ravel().tolist(),
            'cam_t_w2c': t.tolist(),
            'depth_scale': 0.1,
        }
        name = f'{image_id:06d}'
        img = np.zeros((size, size, 3), np.uint8)
        img[:] = color_of(elev, az)
        cv2.imwrite(str(folder / 'rgb' / f'{name}.png'), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(folder / 'depth' / f'{name}.png'), np.full((size, size), 6500, np.uint16))
        visible = az < 180
        objs = [(5, 0.9 if visible else 0.0, 30 if visible else 0), (9, 0.0, 0)]
        if elev == elevations[-1]:
            objs.append((7, 0.5, 12))
        gt, info = [], []
        for inst, (obj_id, frac, px) in enumerate(objs):
            gt.append({'obj_id': obj_id, 'cam_R_m2c': R.ravel().tolist(), 'cam_t_m2c': t.tolist()})
            info.append(
                {
                    'visib_fract': frac,
                    'px_count_visib': px,
                    'bbox_visib': [1, 1, 4, 4] if px else [-1, -1, -1, -1],
                }
            )
            if px:
                mask = np.zeros((size, size), np.uint8)
                mask[1:5, 1:5] = 255
                cv2.imwrite(str(folder / 'mask_visib' / f'{name}_{inst:06d}.png'), mask)
        gts[str(image_id)] = gt
        infos[str(image_id)] = info
        truth[image_id] = (elev, az)
    (folder / 'scene_camera.json').write_text(json.dumps(cams))
    (folder / 'scene_gt.json').write_text(json.dumps(gts))
    (folder / 'scene_gt_info.json').write_text(json.dumps(infos))
    return truth
