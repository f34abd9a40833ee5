"""A small numpy ray caster for texture-less objects on a table.

Objects are unions of upright primitives (boxes turned about the vertical axis, and vertical
cylinders) standing on the table plane ``z = 0`` of a z-up world, in millimetres. For every
pixel the caster finds the nearest surface, so one pass gives the shaded image, the depth, each
object's visible pixels and each object's whole (unoccluded) silhouette -- what BOP's
``mask_visib``, ``px_count_visib`` and ``visib_fract`` need. Each primitive is only tested
against the pixels inside its projected bounding box, which keeps a 128 x 128 view at a few
milliseconds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
import math

import numpy as np

__all__ = ['Camera', 'Primitive', 'RenderedView', 'SceneObject', 'look_at_camera', 'render']

_F = np.float32


@dataclass(frozen=True)
class Primitive:
    """An upright box or cylinder in world coordinates (mm)."""

    kind: str
    """``'box'`` or ``'cylinder'``."""
    x: float
    """Centre x."""
    y: float
    """Centre y."""
    z0: float
    """Bottom height."""
    z1: float
    """Top height."""
    sx: float
    """Box: half length along its own x axis; cylinder: radius."""
    sy: float = 0.0
    """Box: half width along its own y axis (unused for cylinders)."""
    yaw: float = 0.0
    """Box: rotation about the vertical axis, radians."""

    @cached_property
    def corners(self) -> np.ndarray:
        """The 8 corners of an upright bounding box of the primitive, ``(8, 3)``."""
        if self.kind == 'cylinder':
            hx = hy = self.sx
            c, s = 1.0, 0.0
        else:
            hx, hy = self.sx, self.sy
            c, s = math.cos(self.yaw), math.sin(self.yaw)
        pts = []
        for ix in (-1, 1):
            for iy in (-1, 1):
                lx, ly = ix * hx, iy * hy
                px, py = self.x + c * lx - s * ly, self.y + s * lx + c * ly
                pts.append((px, py, self.z0))
                pts.append((px, py, self.z1))
        return np.asarray(pts, dtype=np.float64)


@dataclass(frozen=True)
class SceneObject:
    """One object instance: its BOP id, its parts, and its grey level."""

    obj_id: int
    """BOP object id."""
    parts: tuple[Primitive, ...]
    """Primitives in world coordinates."""
    albedo: float
    """Grey level of its surface, 0..1."""
    x: float = 0.0
    """Position of the model origin, world x (mm)."""
    y: float = 0.0
    """Position of the model origin, world y (mm)."""
    yaw: float = 0.0
    """Rotation of the model about the vertical axis, radians."""


@dataclass(frozen=True)
class Camera:
    """A pinhole camera: OpenCV convention (x right, y down, z forward)."""

    K: np.ndarray
    """3 x 3 intrinsics."""
    R_w2c: np.ndarray
    """World-to-camera rotation."""
    t_w2c: np.ndarray
    """World-to-camera translation, mm."""
    width: int
    """Image width, pixels."""
    height: int
    """Image height, pixels."""

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world coordinates."""
        return -self.R_w2c.T @ self.t_w2c

    @cached_property
    def rays(self) -> np.ndarray:
        """World ray directions per pixel, scaled so that ``t`` is the depth, ``(H, W, 3)``."""
        u = np.arange(self.width, dtype=np.float64) + 0.5
        v = np.arange(self.height, dtype=np.float64) + 0.5
        uu, vv = np.meshgrid(u, v)
        K = self.K
        dc = np.stack(
            [(uu - K[0, 2]) / K[0, 0], (vv - K[1, 2]) / K[1, 1], np.ones_like(uu)], axis=-1
        )
        rays = (dc @ self.R_w2c).astype(_F)  # R_c2w @ dc for every pixel
        rays.setflags(write=False)
        return rays

    def rects(self, corners: np.ndarray) -> np.ndarray:
        """Pixel rectangles ``(y0, y1, x0, x1)`` covering boxes given by their corners.

        :param corners: ``(N, 8, 3)`` world corners.
        :return: ``(N, 4)`` int array; empty rectangles have ``y0 >= y1`` or ``x0 >= x1``;
            a box reaching behind the camera gets the whole image.
        """
        pc = corners @ self.R_w2c.T + self.t_w2c
        z = pc[..., 2]
        behind = (z <= 1e-6).any(axis=1)
        z = np.where(z <= 1e-6, 1.0, z)
        u = self.K[0, 0] * pc[..., 0] / z + self.K[0, 2]
        v = self.K[1, 1] * pc[..., 1] / z + self.K[1, 2]
        out = np.empty((corners.shape[0], 4), dtype=np.int64)
        out[:, 0] = np.clip(np.floor(v.min(axis=1)), 0, self.height)
        out[:, 1] = np.clip(np.ceil(v.max(axis=1)) + 1, 0, self.height)
        out[:, 2] = np.clip(np.floor(u.min(axis=1)), 0, self.width)
        out[:, 3] = np.clip(np.ceil(u.max(axis=1)) + 1, 0, self.width)
        out[behind] = (0, self.height, 0, self.width)
        return out


def look_at_camera(
    elevation_deg: float,
    azimuth_deg: float,
    distance: float,
    target: Sequence[float],
    size: int,
    fov_deg: float,
    height: int | None = None,
) -> Camera:
    """A camera on a sphere around ``target`` looking at it, with the world z axis up.

    :param elevation_deg: elevation above the horizontal plane through ``target``.
    :param azimuth_deg: azimuth, counter-clockwise from the world x axis seen from above.
    :param distance: distance to ``target``, mm.
    :param target: the point looked at, mm.
    :param size: image width, pixels (and height, unless ``height`` is given).
    :param fov_deg: horizontal field of view, degrees.
    :param height: image height, pixels (``None``: square); the principal point is the centre.
    :return: the camera.
    """
    e, a = math.radians(elevation_deg), math.radians(azimuth_deg)
    tgt = np.asarray(target, dtype=np.float64)
    center = tgt + distance * np.array(
        [math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)]
    )
    forward = tgt - center
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    R_c2w = np.stack([right, down, forward], axis=1)
    R_w2c = R_c2w.T
    t_w2c = -R_w2c @ center
    f = 0.5 * size / math.tan(math.radians(fov_deg) / 2)
    h = height or size
    K = np.array([[f, 0.0, size / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]])
    return Camera(K=K, R_w2c=R_w2c, t_w2c=t_w2c, width=size, height=h)


@dataclass
class RenderedView:
    """What one render gives."""

    rgb: np.ndarray
    """``(H, W, 3)`` uint8 image."""
    depth: np.ndarray
    """``(H, W)`` float32 depth along the optical axis, mm; 0 where nothing is hit."""
    label: np.ndarray
    """``(H, W)`` int16: index of the visible object, -2 for the table, -1 for background."""
    full_count: np.ndarray
    """Per object, pixels of its whole silhouette (as if nothing occluded it)."""
    visible_count: np.ndarray
    """Per object, visible pixels."""
    full_masks: tuple[tuple[int, int, np.ndarray] | None, ...] = ()
    """Per object, its whole silhouette as ``(y0, x0, mask)``: a bool mask of the image
    rectangle starting at row ``y0``, column ``x0`` (``None`` where it is out of view); empty
    for visibility-only renders."""

    def full_mask(self, index: int) -> np.ndarray:
        """The whole (unoccluded) silhouette of object ``index`` as an image-sized bool mask.

        :param index: the object's index in the render's list.
        :return: ``(H, W)`` bool array.
        """
        out = np.zeros(self.label.shape, dtype=bool)
        if index < len(self.full_masks) and self.full_masks[index] is not None:
            y0, x0, m = self.full_masks[index]
            out[y0 : y0 + m.shape[0], x0 : x0 + m.shape[1]] = m
        return out

    def visib_fract(self) -> np.ndarray:
        """Per object, visible over whole silhouette pixels (0 where it is out of view)."""
        with np.errstate(invalid='ignore', divide='ignore'):
            frac = self.visible_count / self.full_count
        return np.nan_to_num(frac, nan=0.0)


def _clip(rect: np.ndarray, roi: tuple[int, int, int, int]) -> tuple[int, int, int, int] | None:
    y0, y1 = max(int(rect[0]), roi[0]), min(int(rect[1]), roi[1])
    x0, x1 = max(int(rect[2]), roi[2]), min(int(rect[3]), roi[3])
    return (y0, y1, x0, x1) if y0 < y1 and x0 < x1 else None


def _hit_box(p: Primitive, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Ray-box entry distances over ``d``'s leading shape, ``inf`` on a miss (slab test)."""
    c, s = _F(math.cos(p.yaw)), _F(math.sin(p.yaw))
    ox, oy, oz = o[0] - p.x, o[1] - p.y, o[2]
    lox, loy = c * ox + s * oy, -s * ox + c * oy
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    ldx, ldy = c * dx + s * dy, -s * dx + c * dy
    with np.errstate(divide='ignore', invalid='ignore'):
        ix, iy, iz = 1.0 / ldx, 1.0 / ldy, 1.0 / dz
        tx1, tx2 = (-p.sx - lox) * ix, (p.sx - lox) * ix
        ty1, ty2 = (-p.sy - loy) * iy, (p.sy - loy) * iy
        tz1, tz2 = (p.z0 - oz) * iz, (p.z1 - oz) * iz
    t_near = np.maximum(
        np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2)), np.minimum(tz1, tz2)
    )
    t_far = np.minimum(
        np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2)), np.maximum(tz1, tz2)
    )
    return np.where((t_near <= t_far) & (t_near > 0), t_near, _F(np.inf))


def _hit_cylinder(p: Primitive, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Ray-cylinder entry distances (side or caps), ``inf`` on a miss."""
    ox, oy, oz = o[0] - p.x, o[1] - p.y, o[2]
    dx, dy, dz = d[..., 0], d[..., 1], d[..., 2]
    a = dx * dx + dy * dy
    b = dx * ox + dy * oy
    disc = b * b - a * (ox * ox + oy * oy - p.sx * p.sx)
    with np.errstate(invalid='ignore', divide='ignore'):
        t_side = (-b - np.sqrt(disc)) / a
        z_side = oz + t_side * dz
        t_side = np.where(
            (disc >= 0) & (t_side > 0) & (z_side >= p.z0) & (z_side <= p.z1), t_side, np.inf
        )
        t_cap = (np.where(dz < 0, _F(p.z1), _F(p.z0)) - oz) / dz
    cx, cy = ox + t_cap * dx, oy + t_cap * dy
    t_cap = np.where((t_cap > 0) & (cx * cx + cy * cy <= p.sx * p.sx), t_cap, np.inf)
    return np.minimum(t_side, t_cap).astype(_F)


def _normals(p: Primitive, pts: np.ndarray) -> np.ndarray:
    """World normals of a primitive's surface at points on it, ``(N, 3)``: the nearest face."""
    x, y, z = pts[:, 0] - p.x, pts[:, 1] - p.y, pts[:, 2]
    n = np.zeros_like(pts)
    to_cap = np.minimum(p.z1 - z, z - p.z0)
    cap_sign = np.where(p.z1 - z < z - p.z0, 1.0, -1.0)
    if p.kind == 'cylinder':
        r = np.maximum(np.hypot(x, y), 1e-6)
        side = (p.sx - r) < to_cap
        n[:, 0] = np.where(side, x / r, 0.0)
        n[:, 1] = np.where(side, y / r, 0.0)
        n[:, 2] = np.where(side, 0.0, cap_sign)
        return n
    c, s = math.cos(p.yaw), math.sin(p.yaw)
    lx, ly = c * x + s * y, -s * x + c * y
    gaps = np.stack([p.sx - np.abs(lx), p.sy - np.abs(ly), to_cap], axis=1)
    face = gaps.argmin(axis=1)
    nx = np.where(face == 0, np.sign(lx), 0.0)
    ny = np.where(face == 1, np.sign(ly), 0.0)
    n[:, 0] = c * nx - s * ny
    n[:, 1] = s * nx + c * ny
    n[:, 2] = np.where(face == 2, cap_sign, 0.0)
    return n


@dataclass(frozen=True)
class Look:
    """Lighting and table appearance."""

    light_dir: tuple[float, float, float] = (0.35, -0.45, 0.82)
    """Direction towards the light, world (normalised on use)."""
    ambient: float = 0.42
    """Ambient share of the shading."""
    table_radius: float = 300.0
    """Radius of the round table top, mm."""
    table_albedo: tuple[float, float, float] = (0.86, 0.86, 0.9)
    """Table colour, RGB 0..1."""
    checker_mm: float = 40.0
    """Side of the table's faint checker squares, mm."""
    checker_contrast: float = 0.07
    """Relative brightness difference of the checker squares."""
    background: tuple[float, float, float] = (0.16, 0.16, 0.18)
    """Colour beyond the table, RGB 0..1."""
    noise_std: float = 0.0
    """Pixel noise, grey levels."""


def render(
    objects: Sequence[SceneObject],
    cam: Camera,
    look: Look = Look(),
    rng: np.random.Generator | None = None,
    shade: bool = True,
    only: Sequence[int] | None = None,
) -> RenderedView:
    """Render a view of the objects on the table.

    :param objects: the objects.
    :param cam: the camera.
    :param look: lighting and table.
    :param rng: pixel noise generator (no noise when ``None``).
    :param shade: compute the RGB image (off for visibility-only renders).
    :param only: indices of the objects whose pixel counts are wanted; the others are then
        only traced inside their image rectangles (a fast visibility check). All by default.
    :return: image, depth, labels and per-object pixel counts (exact for ``only``).
    """
    h, w = cam.height, cam.width
    rays = cam.rays
    o = cam.center.astype(_F)
    n_parts = [len(obj.parts) for obj in objects]
    all_rects = cam.rects(np.stack([p.corners for obj in objects for p in obj.parts]))
    part_rects = np.split(all_rects, np.cumsum(n_parts)[:-1])
    zbuf = np.full((h, w), np.inf, dtype=_F)
    label = np.full((h, w), -1, dtype=np.int16)
    prim = np.full((h, w), -1, dtype=np.int32)  # global index of the visible primitive
    full = np.zeros(len(objects), dtype=np.int64)
    first = np.concatenate([[0], np.cumsum(n_parts)])
    silhouettes: list[tuple[int, int, np.ndarray] | None] = [None] * len(objects)
    roi = (0, h, 0, w)
    if only is not None:
        rects = [r for i in only for r in (_clip(q, roi) for q in part_rects[i]) if r is not None]
        if not rects:
            return RenderedView(
                np.zeros((h, w, 3), np.uint8), np.zeros((h, w), _F), label, full, full.copy()
            )
        roi = (
            min(r[0] for r in rects),
            max(r[1] for r in rects),
            min(r[2] for r in rects),
            max(r[3] for r in rects),
        )
    for i, obj in enumerate(objects):
        rects = [_clip(q, roi) for q in part_rects[i]]
        live = [r for r in rects if r is not None]
        if not live:
            continue
        y0, y1 = min(r[0] for r in live), max(r[1] for r in live)
        x0, x1 = min(r[2] for r in live), max(r[3] for r in live)
        if len(live) == 1:  # one visible part (most objects): no per-object buffer needed
            j = next(k for k, r in enumerate(rects) if r is not None)
            p = obj.parts[j]
            hit = _hit_box if p.kind == 'box' else _hit_cylinder
            t_o = hit(p, o, rays[y0:y1, x0:x1])
            p_o = np.int32(first[i] + j)
        else:
            t_o = np.full((y1 - y0, x1 - x0), np.inf, dtype=_F)
            p_o = np.full((y1 - y0, x1 - x0), -1, dtype=np.int32)
            for j, (p, r) in enumerate(zip(obj.parts, rects)):
                if r is None:
                    continue
                py0, py1, px0, px1 = r
                hit = _hit_box if p.kind == 'box' else _hit_cylinder
                t = hit(p, o, rays[py0:py1, px0:px1])
                sub_t = t_o[py0 - y0 : py1 - y0, px0 - x0 : px1 - x0]
                closer = t < sub_t
                sub_t[closer] = t[closer]
                p_o[py0 - y0 : py1 - y0, px0 - x0 : px1 - x0][closer] = first[i] + j
        inside = np.isfinite(t_o)
        full[i] = int(inside.sum())
        if shade:
            silhouettes[i] = (y0, x0, inside)
        z_sub = zbuf[y0:y1, x0:x1]
        closer = t_o < z_sub
        z_sub[closer] = t_o[closer]
        label[y0:y1, x0:x1][closer] = i
        prim[y0:y1, x0:x1][closer] = p_o if p_o.ndim == 0 else p_o[closer]
    if only is not None and not shade:
        counts = np.bincount(label[label >= 0].ravel(), minlength=len(objects))
        return RenderedView(np.zeros((h, w, 3), np.uint8), zbuf, label, full, counts)
    # The table top: the plane z = 0 inside a disc.
    dz = rays[..., 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        t_tab = np.where(dz < 0, -o[2] / dz, np.inf).astype(_F)
    tx, ty = o[0] + t_tab * rays[..., 0], o[1] + t_tab * rays[..., 1]
    on_table = np.isfinite(t_tab) & (tx * tx + ty * ty <= look.table_radius**2) & (t_tab < zbuf)
    zbuf[on_table] = t_tab[on_table]
    label[on_table] = -2
    prim[on_table] = -1
    counts = np.bincount(label[label >= 0].ravel(), minlength=len(objects))[: len(objects)]
    depth = np.where(np.isfinite(zbuf), zbuf, 0.0).astype(_F)
    rgb = np.zeros((h, w, 3), dtype=np.uint8)
    if shade:
        parts = [p for obj in objects for p in obj.parts]
        normal = np.zeros((h, w, 3), dtype=np.float64)
        hit = prim >= 0
        ids = prim[hit]
        pts = o[None].astype(np.float64) + depth[hit][:, None] * rays[hit]
        n_hit = np.zeros_like(pts)
        for g in np.unique(ids):
            sel = ids == g
            n_hit[sel] = _normals(parts[g], pts[sel])
        normal[hit] = n_hit
        rgb = _shade(objects, label, normal, tx, ty, look, rng)
    return RenderedView(rgb, depth, label, full, counts.astype(np.int64), tuple(silhouettes))


def _shade(
    objects: Sequence[SceneObject],
    label: np.ndarray,
    normal: np.ndarray,
    tx: np.ndarray,
    ty: np.ndarray,
    look: Look,
    rng: np.random.Generator | None,
) -> np.ndarray:
    light = np.asarray(look.light_dir, dtype=_F)
    light /= np.linalg.norm(light)
    img = np.empty(label.shape + (3,), dtype=_F)
    img[:] = np.asarray(look.background, dtype=_F)
    table = label == -2
    sq = look.checker_mm
    with np.errstate(invalid='ignore'):
        checker = np.nan_to_num((np.floor(tx / sq) + np.floor(ty / sq)) % 2).astype(_F)
    tab_shade = _F(look.ambient + (1 - look.ambient) * light[2])
    tab = (1.0 - look.checker_contrast * checker)[..., None] * np.asarray(look.table_albedo, _F)
    img[table] = (tab * tab_shade)[table]
    obj = label >= 0
    if obj.any():
        albedo = np.asarray([o.albedo for o in objects], dtype=_F)[label[obj]]
        lam = np.clip(normal[obj] @ light, 0.0, 1.0)
        img[obj] = (albedo * (look.ambient + (1 - look.ambient) * lam))[:, None]
    out = img * 255.0
    if rng is not None and look.noise_std > 0:
        out += rng.normal(0.0, look.noise_std, size=out.shape).astype(_F)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)
