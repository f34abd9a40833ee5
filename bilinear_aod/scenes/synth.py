"""A synthetic T-LESS-like dataset in the BOP layout, generated from a seed.

T-LESS cannot be downloaded everywhere, so the project ships a generator for scenes of the
same kind: texture-less grey objects (boxes, cylinders and composites of them) in clutter on a
round table, seen from the 504 T-LESS viewpoints (7 elevations, 15..75 degrees, x 72 azimuths,
5 degrees apart), rendered by :mod:`bilinear_aod.scenes.render` with depth, visible masks and
the BOP annotations computed from the render. The loader reads these folders and real T-LESS
the same way.

What makes the task real, so that only seeing solves it (version 2, the default). Every scene
holds the three target objects (ids 1, 2, 3; the MAP target is id 1). The MAP target stands
in a closed house (a light front wall, id 15; dark walls and roof, id 16) with one opening: a
window in the front wall for the lower grid rows, a skylight for the upper ones, cut to the
rays from one elevation and azimuth, so it is identified from one grid view
(:attr:`SynthConfig.map_patch_views`). Where that view is, row and azimuth, is stratified over
the set (:func:`patch_places`), so unseen scenes put it where no seen scene did. The image
carries the cue: which side the light front wall shows on, the opening's height or place, the
target partly visible through it near the patch. The other targets stand with panels (and
sometimes a canopy) beside the house's front, each identified from a fraction of the views in
:attr:`SynthConfig.side_identifiable_range`. Every layout is checked at a low resolution, then
at full resolution, and drawn again until it meets the ranges.

Version 1 (``SynthConfig(version=1)``, ``scenes synth --version 1``) is the first generator:
each target has an open side with panels around the rest and sometimes a canopy, identified
from 6-22 % of the views (:attr:`SynthConfig.identifiable_range`). Image-blind policies solve
it, which is why it is no longer the default; CI keeps it where a small learning run must
show that the learning machinery works. ``bilinear-aod scenes info`` reports the statistics,
the blind baselines and the vision probe of either.

Same seed, same bytes: every scene draws from its own generator seeded by
``(seed, scene number)``, so the result does not depend on the number of worker processes.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from functools import cache
import json
import math
import os
from pathlib import Path
import shutil

import cv2
import numpy as np
from tqdm import tqdm

from bilinear_aod.detection import DetectorConfig, DetectorStub
from bilinear_aod.scenes.errors import SceneError
from bilinear_aod.scenes.grid import AZIMUTH_STEP_DEG, ELEVATIONS_DEG, N_AZIMUTHS, N_VIEWS
from bilinear_aod.scenes.render import Camera, Look, Primitive, SceneObject, look_at_camera, render

__all__ = ['OBJECT_LIBRARY', 'SynthConfig', 'generate_dataset', 'layout_scene']

SOURCE_AZIMUTH_STEP_DEG = 5.0
"""Azimuth spacing of the generated images, as in T-LESS."""
SPLIT_DIR = 'test_primesense'
"""Name of the split folder the scenes are written into, as in T-LESS."""
GENERATOR_VERSION = 2
"""Bumped whenever the same seed would give different bytes (the default layout version)."""

# Local parts per object id: (kind, x, y, z0, z1, sx, sy, yaw) in mm, model origin on the table.
_Part = tuple[str, float, float, float, float, float, float, float]
OBJECT_LIBRARY: dict[int, tuple[str, tuple[_Part, ...], float]] = {
    1: (
        'connector (target)',
        (('cylinder', 0, 0, 0, 44, 19, 0, 0), ('box', 0, 0, 44, 56, 23, 8, 0)),
        0.74,
    ),
    2: (
        'block with knob (target)',
        (('box', 0, 0, 0, 36, 21, 14, 0), ('cylinder', 6, 0, 36, 50, 8, 0, 0)),
        0.70,
    ),
    3: (
        'step block (target)',
        (('box', 0, 0, 0, 18, 28, 15, 0), ('box', 12, 0, 18, 42, 14, 15, 0)),
        0.72,
    ),
    4: ('square box', (('box', 0, 0, 0, 30, 24, 24, 0),), 0.62),
    5: ('long box', (('box', 0, 0, 0, 24, 36, 12, 0),), 0.66),
    6: ('drum', (('cylinder', 0, 0, 0, 34, 24, 0, 0),), 0.6),
    7: ('post', (('cylinder', 0, 0, 0, 62, 13, 0, 0),), 0.68),
    8: (
        'plate with stud',
        (('box', 0, 0, 0, 14, 30, 20, 0), ('cylinder', 0, 0, 14, 44, 11, 0, 0)),
        0.64,
    ),
    9: ('tower', (('box', 0, 0, 0, 66, 17, 17, 0),), 0.58),
    10: (
        'angle',
        (('box', 0, 0, 0, 20, 30, 9, 0), ('box', -21, 14, 0, 20, 9, 23, 0)),
        0.63,
    ),
    11: ('panel', (('box', 0, 0, 0, 112, 50, 7, 0),), 0.55),
    12: ('low panel', (('box', 0, 0, 0, 86, 38, 8, 0),), 0.57),
    14: ('narrow panel', (('box', 0, 0, 0, 104, 28, 7, 0),), 0.56),
    13: (
        'canopy',
        (('cylinder', -40, 0, 0, 80, 6, 0, 0), ('box', 0, 0, 80, 88, 32, 28, 0)),
        0.52,
    ),
}
"""The object models: id -> (name, parts, grey level). Ids 1-3 are the targets."""

TARGET_IDS: tuple[int, ...] = (1, 2, 3)
_DISTRACTOR_IDS: tuple[int, ...] = (4, 5, 6, 7, 8, 9, 10)
_PANEL_IDS: tuple[int, ...] = (11, 12, 14)
"""Panels, widest first."""


@dataclass(frozen=True)
class SynthConfig:
    """Settings of the synthetic dataset (defaults: 20 scenes, 15 seen and 5 unseen)."""

    n_scenes: int = 20
    """Number of scenes."""
    version: int = 2
    """Layout generator: 2 (default) puts the MAP target in a closed house seen through one
    opening, so that it is identified from a small patch of views anywhere on the hemisphere;
    1 is the first generator (panels and canopies; image-blind rules solve it)."""
    seed: int = 0
    """Master seed: the same seed gives the same bytes."""
    image_size: int = 128
    """Side of the square images, pixels; their width when :attr:`image_height` is set."""
    image_height: int | None = None
    """Height of the images, pixels (``None``: square). The horizontal field of view stays
    :attr:`fov_deg`; the layout checks still render square views (``check_size``, and the
    width for the final check), so a layout's acceptance does not depend on the height."""
    azimuth_step_deg: float = SOURCE_AZIMUTH_STEP_DEG
    """Azimuth spacing of the rendered images: 5 as in T-LESS (504 images per scene, of
    which the loader keeps 126), or 20 for the 126 grid views only (four times faster)."""
    n_seen: int = 15
    """Scenes in the seen (training) split; the rest are unseen."""
    camera_distance_mm: float = 620.0
    """Distance from the camera to the point it looks at."""
    look_at_height_mm: float = 20.0
    """Height above the table of the point every camera looks at (the table centre)."""
    fov_deg: float = 30.0
    """Horizontal field of view."""
    target_ring_mm: tuple[float, float] = (75.0, 110.0)
    """Range of the targets' distances from the table centre."""
    open_sector_deg: tuple[float, float] = (80.0, 170.0)
    """Range of the width of each target's open side, degrees of azimuth."""
    panel_distance_mm: tuple[float, float] = (52.0, 64.0)
    """Range of the distance from a target to the panels around it."""
    canopy_probability: float = 0.5
    """Chance that a target stands under a canopy."""
    n_distractors: tuple[int, int] = (3, 6)
    """Range (inclusive) of the number of other objects in the clutter."""
    identifiable_range: tuple[float, float] = (0.06, 0.22)
    """Accepted fraction of grid views from which each target is identified."""
    check_size: int = 64
    """Image side of the low-resolution renders that check a layout."""
    max_attempts: int = 400
    """Layouts drawn per scene before giving up."""
    map_patch_views: tuple[int, int] = (1, 1)
    """Version 2: accepted number of grid views from which the MAP target is identified."""
    side_identifiable_range: tuple[float, float] = (0.06, 0.30)
    """Version 2: accepted fraction of grid views from which each other target is identified."""
    opening_margin_mm: tuple[float, float] = (-8.0, -3.0)
    """Version 2: range of the slack of the house's opening around the target's line of sight
    (negative: the opening is a little smaller than the target seen through it)."""
    detector: DetectorConfig = field(default_factory=DetectorConfig)
    """Detector whose verdicts the layout check uses."""
    look: Look = field(default_factory=Look)
    """Lighting and table."""

    def __post_init__(self) -> None:
        if self.n_scenes < 1:
            raise ValueError(f'n_scenes must be >= 1, got {self.n_scenes}')
        if not 0 <= self.n_seen <= self.n_scenes:
            raise ValueError(f'n_seen must be in 0..n_scenes, got {self.n_seen}')
        if self.azimuth_step_deg not in (5.0, 10.0, 20.0):
            raise ValueError(f'azimuth_step_deg must be 5, 10 or 20, got {self.azimuth_step_deg}')
        if self.image_size < 16:
            raise ValueError(f'image_size must be >= 16, got {self.image_size}')
        if self.image_height is not None and self.image_height < 16:
            raise ValueError(f'image_height must be None or >= 16, got {self.image_height}')
        if self.version not in (1, 2):
            raise ValueError(f'version must be 1 or 2, got {self.version}')
        for name in ('identifiable_range', 'side_identifiable_range'):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo < hi <= 1.0:
                raise ValueError(f'{name} must be 0 <= lo < hi <= 1, got {lo}, {hi}')
        lo_n, hi_n = self.map_patch_views
        if not 1 <= lo_n <= hi_n:
            raise ValueError(f'map_patch_views must be 1 <= lo <= hi, got {lo_n}, {hi_n}')


class SynthError(SceneError):
    """The generator could not make a scene that meets its checks."""


def scene_id(number: int) -> str:
    """BOP scene folder name of scene ``number`` (1-based): ``000001``."""
    return f'{number:06d}'


def _place(obj_id: int, x: float, y: float, yaw: float) -> SceneObject:
    name, parts, albedo = OBJECT_LIBRARY[obj_id]
    c, s = math.cos(yaw), math.sin(yaw)
    world = tuple(
        Primitive(
            kind=k,
            x=x + c * px - s * py,
            y=y + s * px + c * py,
            z0=z0,
            z1=z1,
            sx=sx,
            sy=sy,
            yaw=yaw + pyaw,
        )
        for (k, px, py, z0, z1, sx, sy, pyaw) in parts
    )
    return SceneObject(obj_id=obj_id, parts=world, albedo=albedo, x=x, y=y, yaw=yaw)


def _rect_axes(p: Primitive) -> tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    return np.array([c, s]), np.array([-s, c])


def _parts_overlap(a: Primitive, b: Primitive, gap: float) -> bool:
    """Whether two parts come closer than ``gap`` on the table, where their heights overlap."""
    if a.z1 <= b.z0 or b.z1 <= a.z0:
        return False
    if a.kind == 'cylinder' and b.kind == 'cylinder':
        return math.hypot(a.x - b.x, a.y - b.y) < a.sx + b.sx + gap
    if a.kind == 'cylinder' or b.kind == 'cylinder':
        box, cyl = (b, a) if a.kind == 'cylinder' else (a, b)
        ux, uy = _rect_axes(box)
        d = np.array([cyl.x - box.x, cyl.y - box.y])
        local = np.array([d @ ux, d @ uy])
        nearest = np.clip(local, [-box.sx, -box.sy], [box.sx, box.sy])
        return float(np.linalg.norm(local - nearest)) < cyl.sx + gap
    # Two oriented rectangles: separating axis test on the four edge normals.
    d = np.array([b.x - a.x, b.y - a.y])
    axes_a, axes_b = _rect_axes(a), _rect_axes(b)
    for axis in (*axes_a, *axes_b):
        ra = a.sx * abs(axis @ axes_a[0]) + a.sy * abs(axis @ axes_a[1])
        rb = b.sx * abs(axis @ axes_b[0]) + b.sy * abs(axis @ axes_b[1])
        if abs(d @ axis) >= ra + rb + gap:
            return False
    return True


def _overlaps(obj: SceneObject, others: list[SceneObject], gap: float = 4.0) -> bool:
    return any(
        _parts_overlap(p, q, gap) for other in others for p in obj.parts for q in other.parts
    )


def _target_group(
    rng: np.random.Generator,
    cfg: SynthConfig,
    target: int,
    tx: float,
    ty: float,
    open_center: float | None = None,
) -> list[SceneObject] | None:
    """A target with the panels around its closed side and maybe a canopy over it.

    :param open_center: azimuth the open side faces (drawn uniformly when ``None``).
    """
    group = [_place(target, tx, ty, rng.uniform(0, 2 * math.pi))]
    if open_center is None:
        open_center = rng.uniform(0, 2 * math.pi)
    open_width = math.radians(rng.uniform(*cfg.open_sector_deg))
    closed = 2 * math.pi - open_width
    n_panels = max(1, math.ceil(closed / math.radians(100)))
    for j in range(n_panels):
        psi = open_center + open_width / 2 + closed * (j + 0.5) / n_panels
        psi += rng.uniform(-0.05, 0.05)
        dist = rng.uniform(*cfg.panel_distance_mm)
        # The widest panel that leaves a gap to its neighbours; through the gaps the target
        # peeks out.
        room = dist * math.tan(closed / n_panels / 2) - 6.0
        fitting = [p for p in _PANEL_IDS if OBJECT_LIBRARY[p][1][0][5] <= room]
        if not fitting:
            return None
        panel = fitting[0] if rng.random() < 0.7 or len(fitting) == 1 else fitting[1]
        group.append(
            _place(panel, tx + dist * math.cos(psi), ty + dist * math.sin(psi), psi + math.pi / 2)
        )
    if rng.random() < cfg.canopy_probability:
        # The pillar stands on the closed side; the plate hangs over the target.
        psi = open_center + math.pi + rng.uniform(-0.4, 0.4)
        group.append(_place(13, tx, ty, psi + math.pi))
    return group


# -- version 2: the MAP target in a house with one opening ---------------------------------

HOUSE_FRONT_ID = 15
"""The house's front wall (light grey): it faces the side the opening looks out to."""
HOUSE_BODY_ID = 16
"""The rest of the house (dark grey): back and side walls and the roof."""
PROCEDURAL_OBJECTS: dict[int, tuple[str, float]] = {
    HOUSE_FRONT_ID: ('house front wall (sized per scene)', 0.86),
    HOUSE_BODY_ID: ('house walls and roof (sized per scene)', 0.38),
}
"""Objects whose parts are drawn per scene: id -> (name, grey level)."""
_WALL_MM = 3.0
"""Half thickness of the house's walls and roof."""
_TARGET_RADIUS_MM = 23.0
"""Radius of the MAP target's footprint (its cap box reaches 23 mm from its axis)."""
_TARGET_HEIGHT_MM = 56.0
"""Height of the MAP target."""
_WINDOW_ROWS = (0, 1, 2, 3, 4)
"""Grid rows (elevations) served by a window in the front wall; higher rows by the roof."""


@dataclass(frozen=True)
class _House:
    """A house on the table: centre, facing, half extents and its opening."""

    x: float
    y: float
    facing: float
    """Azimuth the front wall (and the opening) faces, radians."""
    half_depth: float
    half_width: float
    height: float
    window: tuple[float, float, float, float] | None
    """Front-wall opening ``(y0, y1, z0, z1)`` in the house frame, or ``None``."""
    skylight: tuple[float, float, float, float] | None
    """Roof opening ``(x0, x1, y0, y1)`` in the house frame, or ``None``."""

    def world(self, lx: float, ly: float) -> tuple[float, float]:
        """World coordinates of a point given in the house frame (x towards the front)."""
        c, s = math.cos(self.facing), math.sin(self.facing)
        return self.x + c * lx - s * ly, self.y + s * lx + c * ly

    def box(self, x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> Primitive:
        """An upright box spanning the given ranges of the house frame."""
        cx, cy = self.world((x0 + x1) / 2, (y0 + y1) / 2)
        return Primitive('box', cx, cy, z0, z1, abs(x1 - x0) / 2, abs(y1 - y0) / 2, self.facing)

    def objects(self) -> list[SceneObject]:
        """The front wall and the body as two scene objects."""
        D, W, H, t = self.half_depth, self.half_width, self.height, _WALL_MM
        fx0, fx1 = D - t, D + t
        if self.window is None:
            front = [self.box(fx0, fx1, -W - t, W + t, 0.0, H)]
        else:
            y0, y1, z0, z1 = self.window
            front = [
                self.box(fx0, fx1, -W - t, y0, 0.0, H),
                self.box(fx0, fx1, y1, W + t, 0.0, H),
                self.box(fx0, fx1, y0, y1, z1, H),
            ]
            if z0 > 0.5:
                front.append(self.box(fx0, fx1, y0, y1, 0.0, z0))
        body = [
            self.box(-D - t, -D + t, -W - t, W + t, 0.0, H),
            self.box(-D + t, D - t, W - t, W + t, 0.0, H),
            self.box(-D + t, D - t, -W - t, -W + t, 0.0, H),
        ]
        rx0, rx1, ry0, ry1 = -D - t, D + t, -W - t, W + t
        if self.skylight is None:
            body.append(self.box(rx0, rx1, ry0, ry1, H, H + 2 * t))
        else:
            x0, x1, y0, y1 = self.skylight
            body += [
                self.box(rx0, x0, ry0, ry1, H, H + 2 * t),
                self.box(x1, rx1, ry0, ry1, H, H + 2 * t),
                self.box(x0, x1, ry0, y0, H, H + 2 * t),
                self.box(x0, x1, y1, ry1, H, H + 2 * t),
            ]
        return [
            SceneObject(oid, tuple(parts), PROCEDURAL_OBJECTS[oid][1], self.x, self.y, self.facing)
            for oid, parts in ((HOUSE_FRONT_ID, front), (HOUSE_BODY_ID, body))
        ]

    @property
    def radius(self) -> float:
        """Radius of a disc on the table that holds the house."""
        return math.hypot(self.half_depth, self.half_width) + 2 * _WALL_MM


def _house_group(
    rng: np.random.Generator, cfg: SynthConfig, row: int, facing: float
) -> tuple[_House, list[SceneObject]]:
    """The MAP target in a house whose one opening shows it from grid row ``row`` only.

    Rows up to the last of :data:`_WINDOW_ROWS` are served by a window in the front wall
    (sill and lintel at the heights where rays from that elevation meet the target), higher
    rows by a skylight in the roof, set towards the front by as much as the rays from that
    elevation lean. The opening's slack is drawn from ``cfg.opening_margin_mm``.
    """
    theta = math.radians(ELEVATIONS_DEG[row])
    tan = math.tan(theta)
    r, ht, t = _TARGET_RADIUS_MM, _TARGET_HEIGHT_MM, _WALL_MM
    mu = rng.uniform(*cfg.opening_margin_mm)
    ly = rng.uniform(-8.0, 8.0)
    W = rng.uniform(50.0, 64.0)
    if row in _WINDOW_ROWS:
        # The target's depth behind the front wall is (nearly) fixed, so the window's height
        # on the wall says which row it serves: the cue a seeing policy can read.
        d_front = rng.uniform(58.0, 62.0)  # target's front face to the wall's outer plane
        D = max(rng.uniform(45.0, 60.0), (d_front + 2 * r + 2 * t + 6.0) / 2 + 2.0)
        lx = D + t - d_front - r
        z0 = max(0.0, (d_front - 2 * t) * tan - mu)
        z1 = ht + (d_front + 2 * r) * tan + mu
        H = z1 + rng.uniform(10.0, 24.0)
        house = _House(0.0, 0.0, facing, D, W, H, (ly - r - mu, ly + r + mu, z0, z1), None)
    else:
        H = ht + rng.uniform(136.0, 144.0)  # fixed height: the skylight's place says the row
        D0 = rng.uniform(45.0, 58.0)
        lean_lo, lean_hi = (H - ht) / tan, (H + 2 * t) / tan
        D = max(D0, (2 * r + lean_hi + 4 * t + 8.0) / 2 + 2.0)
        lx = -D + t + 6.0 + r
        sky = (lx - r + lean_lo - mu, lx + r + lean_hi + mu, ly - r - mu, ly + r + mu)
        house = _House(0.0, 0.0, facing, D, W, H, None, sky)
    # Jitter the house's place on the table a little; the target moves with it.
    jx, jy = rng.uniform(-15.0, 15.0, size=2)
    house = _House(
        jx,
        jy,
        facing,
        house.half_depth,
        house.half_width,
        house.height,
        house.window,
        house.skylight,
    )
    tx, ty = house.world(lx, ly)
    target = _place(TARGET_IDS[0], tx, ty, rng.uniform(0, 2 * math.pi))
    return house, [target, *house.objects()]


@cache
def patch_places(cfg: SynthConfig) -> tuple[tuple[int, float], ...]:
    """Version 2: the grid row and the facing (radians) of each scene's house, scene 1 first.

    Drawn for the whole set at once and stratified: the rows are a shuffled balanced list
    (each row as often as the others, give or take one), the facings one per equal sector of
    azimuth, shuffled, jittered inside the sector. So every scene's patch is at a new place,
    and no split holds copies of another's arrangement. Drawn apart from the layout draws:
    redrawing a place after a failed check would favour the rows whose geometry passes more
    often, and a blind policy would learn where to look.

    :param cfg: settings (``n_scenes`` and ``seed``).
    :return: ``(row, facing)`` per scene.
    """
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, 2]))
    n, n_rows = cfg.n_scenes, len(ELEVATIONS_DEG)
    rounds = -(-n // n_rows)
    rows = rng.permutation(np.concatenate([rng.permutation(n_rows) for _ in range(rounds)])[:n])
    sectors = rng.permutation(n)
    facings = (sectors + rng.uniform(0.1, 0.9, size=n)) * (2 * math.pi / n)
    return tuple((int(r), float(f)) for r, f in zip(rows, facings))


def _count_identified(
    objects: list[SceneObject], cfg: SynthConfig, sid: str, target: int, size: int | None = None
) -> int:
    return round(
        identifiable_fractions(objects, cfg, sid, size, targets=(target,))[target] * N_VIEWS
    )


def layout_scene_v2(
    rng: np.random.Generator,
    cfg: SynthConfig,
    sid: str,
    row: int,
    facing: float,
    tries: int = 40,
) -> tuple[list[SceneObject], _House] | None:
    """Draw the house with the MAP target, then the other targets beside its front.

    The house faces a uniformly drawn azimuth and its opening serves a uniformly drawn grid
    row, so the patch of views that identify the MAP target can be anywhere on the
    hemisphere. The other targets stand with their panels (as in version 1) to either side
    of the house's front, their open sides turned roughly the same way, so that a path to the
    patch passes the views that identify them.

    :param rng: the scene's generator.
    :param cfg: settings.
    :param sid: scene id (seeds the detector noise of the checks).
    :param row: the grid row the house's opening serves.
    :param facing: the azimuth the house's front faces, radians.
    :param tries: draws per group.
    :return: the objects (targets first) and the house, or ``None``.
    """
    lo_n, hi_n = cfg.map_patch_views
    for _ in range(tries):
        house, group = _house_group(rng, cfg, row, facing)
        if lo_n <= _count_identified(group, cfg, sid, TARGET_IDS[0]) <= hi_n:
            break
    else:
        return None
    placed = list(group)
    lo, hi = cfg.side_identifiable_range
    for k, target in enumerate(TARGET_IDS[1:]):
        side = 1.0 if k == 0 else -1.0
        for _ in range(tries):
            ang = facing + side * math.radians(rng.uniform(50.0, 80.0))
            dist = house.radius + rng.uniform(50.0, 75.0)
            tx, ty = house.x + dist * math.cos(ang), house.y + dist * math.sin(ang)
            sub = _target_group(
                rng, cfg, target, tx, ty, open_center=facing + rng.uniform(-0.5, 0.5)
            )
            if sub is None or any(_overlaps(o, placed + sub[:i]) for i, o in enumerate(sub)):
                continue
            frac = identifiable_fractions(placed + sub, cfg, sid, targets=(target,))[target]
            if lo <= frac <= hi:
                placed.extend(sub)
                break
        else:
            return None
    # Targets first, in id order (the loader and the BOP files do not care; reports do).
    order = sorted(placed, key=lambda o: (o.obj_id not in TARGET_IDS, o.obj_id))
    return order, house


def layout_scene(
    rng: np.random.Generator, cfg: SynthConfig, sid: str, tries: int = 40
) -> list[SceneObject] | None:
    """Draw the targets with their panels and canopies.

    Each target's group is drawn until the target is identifiable from a fraction of the
    grid views inside the accepted range (given the groups placed before it); the finished
    layout is checked once more, since later objects can hide it further.

    :param rng: the scene's generator.
    :param cfg: settings.
    :param sid: scene id (seeds the detector noise of the checks).
    :param tries: draws per target group.
    :return: the target groups, or ``None`` when a group could not be placed.
    """
    lo, hi = cfg.identifiable_range
    placed: list[SceneObject] = []
    base = rng.uniform(0, 2 * math.pi)
    for k, target in enumerate(TARGET_IDS):
        for _ in range(tries):
            ang = base + k * 2 * math.pi / len(TARGET_IDS) + rng.uniform(-0.3, 0.3)
            radius = rng.uniform(*cfg.target_ring_mm)
            group = _target_group(rng, cfg, target, radius * math.cos(ang), radius * math.sin(ang))
            if group is None or any(
                _overlaps(obj, placed + group[:i]) for i, obj in enumerate(group)
            ):
                continue
            frac = identifiable_fractions(placed + group, cfg, sid, targets=(target,))[target]
            if lo <= frac <= hi + 0.05:
                placed.extend(group)
                break
        else:
            return None
    return placed


def add_clutter(
    rng: np.random.Generator,
    cfg: SynthConfig,
    targets: list[SceneObject],
    keep_out: tuple[float, float, float] | None = None,
    reach_mm: float = 170.0,
) -> list[SceneObject]:
    """Scatter the other objects of the library around the target groups.

    :param rng: the scene's generator.
    :param cfg: settings.
    :param targets: the target groups from :func:`layout_scene`.
    :param keep_out: a disc ``(x, y, radius)`` left free (the house of version 2).
    :param reach_mm: the clutter stands within this distance of the table centre.
    :return: all objects, targets first.
    """
    placed = list(targets)
    n = int(rng.integers(cfg.n_distractors[0], cfg.n_distractors[1] + 1))
    for _ in range(n):
        for _try in range(30):
            obj_id = int(rng.choice(_DISTRACTOR_IDS))
            r = reach_mm * math.sqrt(rng.uniform(0.05, 1.0))
            a = rng.uniform(0, 2 * math.pi)
            cx, cy = r * math.cos(a), r * math.sin(a)
            if keep_out is not None and math.hypot(cx - keep_out[0], cy - keep_out[1]) < (
                keep_out[2] + 30.0
            ):
                continue
            cand = _place(obj_id, cx, cy, rng.uniform(0, 2 * math.pi))
            if not _overlaps(cand, placed):
                placed.append(cand)
                break
    return placed


@cache
def _cameras(
    cfg: SynthConfig, size: int, height: int | None = None
) -> list[tuple[float, float, Camera]]:
    cams = []
    for elev in ELEVATIONS_DEG:
        for k in range(round(360 / cfg.azimuth_step_deg)):
            az = k * cfg.azimuth_step_deg
            cam = look_at_camera(
                elev,
                az,
                cfg.camera_distance_mm,
                (0.0, 0.0, cfg.look_at_height_mm),
                size,
                cfg.fov_deg,
                height,
            )
            cams.append((elev, az, cam))
    return cams


@cache
def _grid_cameras(cfg: SynthConfig, size: int) -> list[Camera]:
    step = round(AZIMUTH_STEP_DEG / cfg.azimuth_step_deg)
    per_ring = round(360 / cfg.azimuth_step_deg)
    cams = _cameras(cfg, size)
    return [
        cams[r * per_ring + c * step][2]
        for r in range(len(ELEVATIONS_DEG))
        for c in range(N_AZIMUTHS)
    ]


def identifiable_fractions(
    objects: list[SceneObject],
    cfg: SynthConfig,
    sid: str,
    size: int | None = None,
    targets: tuple[int, ...] = TARGET_IDS,
) -> dict[int, float]:
    """Fraction of the 126 grid views from which each target is identified.

    :param objects: the layout.
    :param cfg: settings (detector, camera).
    :param sid: scene id (seeds the detector noise).
    :param size: render size (``cfg.check_size`` by default).
    :param targets: the targets to check.
    :return: target id -> fraction.
    """
    size = size or cfg.check_size
    det = DetectorStub(cfg.detector)
    hits = {t: 0 for t in targets}
    only = [i for i, o in enumerate(objects) if o.obj_id in hits]
    cams = _grid_cameras(cfg, size)
    for index, cam in enumerate(cams):
        view = render(objects, cam, cfg.look, shade=False, only=only)
        frac = view.visib_fract()
        for i, obj in enumerate(objects):
            if obj.obj_id in hits:
                area = view.visible_count[i] / (size * size)
                if (
                    det.score(sid, index, obj.obj_id, float(frac[i]), float(area))
                    >= det.config.threshold
                ):
                    hits[obj.obj_id] += 1
    return {t: h / len(cams) for t, h in hits.items()}


def _accept(objects: list[SceneObject], cfg: SynthConfig, sid: str) -> bool:
    # At full resolution: the low-resolution checks of the groups only approximate it.
    fracs = identifiable_fractions(objects, cfg, sid, size=cfg.image_size)
    if cfg.version == 1:
        lo, hi = cfg.identifiable_range
        return all(lo <= f <= hi for f in fracs.values())
    lo_n, hi_n = cfg.map_patch_views
    lo, hi = cfg.side_identifiable_range
    first, *others = TARGET_IDS
    return lo_n <= round(fracs[first] * N_VIEWS) <= hi_n and all(
        lo <= fracs[t] <= hi for t in others
    )


def _rot(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _fmt(values: np.ndarray, digits: int) -> list[float]:
    return [round(float(v), digits) + 0.0 for v in np.asarray(values).ravel()]


def _write_scene(folder: Path, objects: list[SceneObject], cfg: SynthConfig, number: int) -> None:
    """Render all 504 views of a layout and write the BOP scene folder."""
    for sub in ('rgb', 'depth', 'mask', 'mask_visib'):
        (folder / sub).mkdir(parents=True, exist_ok=True)
    noise = np.random.default_rng(np.random.SeedSequence([cfg.seed, number, 1]))
    depth_scale = 0.1
    cams, gts, infos = {}, {}, {}
    for image_id, (elev, _az, cam) in enumerate(_cameras(cfg, cfg.image_size, cfg.image_height)):
        view = render(objects, cam, cfg.look, rng=noise)
        name = f'{image_id:06d}'
        cv2.imwrite(str(folder / 'rgb' / f'{name}.png'), cv2.cvtColor(view.rgb, cv2.COLOR_RGB2BGR))
        depth = np.clip(np.rint(view.depth / depth_scale), 0, 65535).astype(np.uint16)
        cv2.imwrite(str(folder / 'depth' / f'{name}.png'), depth)
        cams[str(image_id)] = {
            'cam_K': _fmt(cam.K, 6),
            'cam_R_w2c': _fmt(cam.R_w2c, 8),
            'cam_t_w2c': _fmt(cam.t_w2c, 4),
            'depth_scale': depth_scale,
            'elev': int(elev),
            'mode': 0,
        }
        frac = view.visib_fract()
        gt, info = [], []
        for inst, obj in enumerate(objects):
            R_m2c = cam.R_w2c @ _rot(obj.yaw)
            t_m2c = cam.R_w2c @ np.array([obj.x, obj.y, 0.0]) + cam.t_w2c
            gt.append(
                {'cam_R_m2c': _fmt(R_m2c, 8), 'cam_t_m2c': _fmt(t_m2c, 4), 'obj_id': obj.obj_id}
            )
            mask = view.label == inst
            whole = view.full_mask(inst)
            info.append(
                {
                    'bbox_obj': _bbox(whole),
                    'bbox_visib': _bbox(mask),
                    'px_count_all': int(view.full_count[inst]),
                    'px_count_valid': int(view.full_count[inst]),
                    'px_count_visib': int(view.visible_count[inst]),
                    'visib_fract': round(float(frac[inst]), 6),
                }
            )
            # BOP names; no file for an empty mask (out of view, or hidden: the loader knows).
            for sub, m in (('mask', whole), ('mask_visib', mask)):
                if m.any():
                    cv2.imwrite(
                        str(folder / sub / f'{name}_{inst:06d}.png'), m.astype(np.uint8) * 255
                    )
        gts[str(image_id)] = gt
        infos[str(image_id)] = info
    for fname, data in (
        ('scene_camera.json', cams),
        ('scene_gt.json', gts),
        ('scene_gt_info.json', infos),
    ):
        (folder / fname).write_text(_dump_per_image(data))


def _bbox(mask: np.ndarray) -> list[int]:
    """BOP box ``[x, y, w, h]`` of a mask's pixels, ``[-1, -1, -1, -1]`` for an empty mask."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if not rows.size:
        return [-1, -1, -1, -1]
    return [int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1)]


def _dump_per_image(data: dict[str, object]) -> str:
    """JSON with one line per image id, sorted by id: compact and still diffable."""
    lines = [
        f'  {json.dumps(k)}: {json.dumps(v, sort_keys=True, separators=(",", ":"))}'
        for k, v in sorted(data.items(), key=lambda kv: int(kv[0]))
    ]
    return '{\n' + ',\n'.join(lines) + '\n}\n'


def _make_scene(args: tuple[SynthConfig, int, str]) -> dict[str, object]:
    cfg, number, out = args
    os.environ.setdefault('OMP_NUM_THREADS', '1')
    sid = scene_id(number)
    rng = np.random.default_rng(np.random.SeedSequence([cfg.seed, number]))
    row, facing = patch_places(cfg)[number - 1]
    attempt = 0
    while attempt < cfg.max_attempts:
        attempt += 1
        if cfg.version == 1:
            groups = layout_scene(rng, cfg, sid)
            if groups is None:
                continue
            draws = (add_clutter(rng, cfg, groups) for _ in range(4))
        else:
            drawn = layout_scene_v2(rng, cfg, sid, row, facing)
            if drawn is None:
                continue
            groups, house = drawn
            keep = (house.x, house.y, house.radius)
            draws = (add_clutter(rng, cfg, groups, keep, reach_mm=230.0) for _ in range(4))
        objects = next((o for o in draws if _accept(o, cfg, sid)), None)
        if objects is not None:
            break
    else:
        raise SynthError(
            f'scene {sid}: no layout met identifiable_range {cfg.identifiable_range} in '
            f'{cfg.max_attempts} draws; widen the range or raise max_attempts'
        )
    folder = Path(out) / SPLIT_DIR / sid
    if folder.exists():
        shutil.rmtree(folder)
    _write_scene(folder, objects, cfg, number)
    return {'scene_id': sid, 'attempts': attempt, 'objects': [o.obj_id for o in objects]}


def _models_info() -> dict[str, dict[str, float]]:
    info = {}
    for obj_id in OBJECT_LIBRARY:
        pts = np.concatenate([p.corners for p in _place(obj_id, 0.0, 0.0, 0.0).parts])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        diam = float(np.max(np.linalg.norm(pts[:, None] - pts[None], axis=-1)))
        info[str(obj_id)] = {
            'diameter': round(diam, 3),
            'min_x': round(float(lo[0]), 3),
            'min_y': round(float(lo[1]), 3),
            'min_z': round(float(lo[2]), 3),
            'size_x': round(float(hi[0] - lo[0]), 3),
            'size_y': round(float(hi[1] - lo[1]), 3),
            'size_z': round(float(hi[2] - lo[2]), 3),
        }
    return info


def generate_dataset(
    out: str | Path,
    cfg: SynthConfig | None = None,
    jobs: int | None = None,
    progress: bool = True,
    on_scene: Callable[[dict[str, object]], None] | None = None,
) -> Path:
    """Generate the synthetic dataset.

    Writes ``out/test_primesense/0000NN/`` scene folders, ``out/splits.json`` (seen and
    unseen scene ids), ``out/targets.json`` (target object ids per scene, the MAP target
    first), ``out/models_info.json``, ``out/camera.json`` and ``out/synth.json`` (the
    settings, so the set can be regenerated).

    :param out: output folder (created; existing scene folders of the same ids are replaced).
    :param cfg: settings.
    :param jobs: worker processes (default: the number of CPUs, at most the scene count).
    :param progress: show a progress bar.
    :param on_scene: called with each scene's summary as it completes.
    :return: the output folder.
    """
    cfg = cfg or SynthConfig()
    root = Path(out)
    (root / SPLIT_DIR).mkdir(parents=True, exist_ok=True)
    jobs = max(1, min(jobs or os.cpu_count() or 1, cfg.n_scenes))
    tasks = [(cfg, n, str(root)) for n in range(1, cfg.n_scenes + 1)]
    bar = tqdm(total=cfg.n_scenes, desc='synth scenes', unit='scene', disable=not progress)
    try:
        if jobs == 1:
            results = []
            for t in tasks:
                results.append(_make_scene(t))
                bar.update()
                if on_scene:
                    on_scene(results[-1])
        else:
            with ProcessPoolExecutor(max_workers=jobs) as pool:
                results = []
                for res in pool.map(_make_scene, tasks):
                    results.append(res)
                    bar.update()
                    if on_scene:
                        on_scene(res)
    finally:
        bar.close()
    ids = [scene_id(n) for n in range(1, cfg.n_scenes + 1)]
    splits = {'seen': ids[: cfg.n_seen], 'unseen': ids[cfg.n_seen :]}
    targets = {sid: list(TARGET_IDS) for sid in ids}
    f = cfg.image_size
    h = cfg.image_height or f
    fx = 0.5 * f / math.tan(math.radians(cfg.fov_deg) / 2)
    camera = {
        'cx': f / 2,
        'cy': h / 2,
        'depth_scale': 0.1,
        'fx': fx,
        'fy': fx,
        'height': h,
        'width': f,
    }
    meta = {
        'generator': 'bilinear_aod.scenes.synth',
        'version': cfg.version,
        'config': asdict(cfg),
    }
    for name, data in (
        ('splits.json', splits),
        ('targets.json', targets),
        ('models_info.json', _models_info()),
        ('camera.json', camera),
        ('synth.json', meta),
    ):
        (root / name).write_text(json.dumps(data, indent=2, sort_keys=True) + '\n')
    return root
