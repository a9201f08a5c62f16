"""A numpy ray caster for the six-camera rig: textured ground, sky, fog and box-part agents.

Every pixel is one ray through its centre (``Camera.rays``), so what is drawn agrees with
``ego2img`` exactly. The ground is the plane z = 0 of the ego frame; its material comes from
``RoadMap.paint`` at the hit's world position, with a texture anchored to world coordinates
(asphalt patches move with the world, not with the camera). Agents are boxes intersected with
the slab method inside each part's projected rectangle, with a z-buffer for occlusion. All
lighting and colour choices live in ``Style`` and vary per sample, so a model has to learn
geometry rather than memorise pixel values. Colour buffers are planar ([3, C, H, W]) inside:
per-pixel scalars then broadcast over contiguous memory, which numpy does several times faster.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from model.world.camera import CameraRig
from model.world.roads import RoadMap
from model.world.shapes import part_corners
from model.world.style import TEXTURE_TILES, Style

FAR = 250.0  # m, ground hits beyond this are drawn as a plain fogged far field
_NEAR = 0.05  # m, boxes are clipped against this depth before their rectangle is taken
_TILE, _TEXEL = 512, 0.2  # ground texture: texels per side, metres per texel (a 102 m tile)
# Style colours of the ground materials, indexed by roads.OFFROAD .. roads.YELLOW_PAINT.
_MATERIALS = ("grass", "sidewalk", "curb", "asphalt", "white_paint", "yellow_paint")


# -- per-rig geometry, cached: none of it depends on the pose or the scene ---------------------
@dataclass(frozen=True, eq=False)
class _RigCache:
    dirs: np.ndarray  # float32 [3, C, H, W] unit rays, ego frame, one contiguous block per axis
    origins: np.ndarray  # float64 [C, 3] optical centres, ego frame
    ego2img: np.ndarray  # float64 [C, 4, 4]
    depth0: np.ndarray  # float32 [C, H, W] ray length to the plane z = 0, inf for upward rays
    row0: int  # ground block: rows [row0, H) hold every downward ray of every camera
    row1: int  # sky block: rows [0, row1) hold every upward ray
    ground: np.ndarray  # bool [C, H - row0, W]: hits z = 0 within FAR
    far: np.ndarray  # bool [C, H - row0, W]: hits z = 0 beyond FAR
    gx: np.ndarray  # float32 [C, H - row0, W]: ego-frame x of the ground hit (0 where none)
    gy: np.ndarray  # float32 [C, H - row0, W]
    sky_mix: np.ndarray  # float32 [C, row1, W]: 0 at the horizon .. 1 towards the zenith
    radius2: np.ndarray  # float32 [H, W]: squared distance from the image centre, 0 .. 1


_RIG_CACHE: dict[bytes, _RigCache] = {}


def _rig_cache(rig: CameraRig) -> _RigCache:
    key = b"".join(c.ego2cam.tobytes() + c.intrinsics.tobytes() for c in rig.cameras)
    key += np.array([rig.cameras[0].height, rig.cameras[0].width]).tobytes()
    if key in _RIG_CACHE:
        return _RIG_CACHE[key]
    dirs = np.stack([c.rays() for c in rig.cameras])  # float64 for the ground hit, cast below
    origins = np.stack([c.position for c in rig.cameras])
    dz = dirs[..., 2]
    down = dz < -1e-6
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(down, -origins[:, 2, None, None] / dz, np.inf)
    rows_down, rows_up = np.flatnonzero(down.any(axis=(0, 2))), np.flatnonzero((~down).any(axis=(0, 2)))
    h, w = dirs.shape[1:3]
    row0 = int(rows_down[0]) if len(rows_down) else h
    row1 = int(rows_up[-1]) + 1 if len(rows_up) else 0
    tb = t[:, row0:]
    ground = tb <= FAR
    xy = origins[:, None, None, :2] + np.where(ground, tb, 0.0)[..., None] * dirs[:, row0:, :, :2]
    xy = np.where(ground[..., None], xy, 0.0).astype(np.float32)
    v, u = np.mgrid[0:h, 0:w]
    r2 = (((u + 0.5) / w - 0.5) ** 2 + ((v + 0.5) / h - 0.5) ** 2) / 0.5
    sky_mix = np.clip(dz[:, :row1] / 0.6, 0.0, 1.0) ** 0.6
    gx, gy = (np.ascontiguousarray(xy[..., k]) for k in range(2))
    dirs32 = np.ascontiguousarray(np.moveaxis(dirs, -1, 0), dtype=np.float32)
    ego2img = np.stack([c.ego2img for c in rig.cameras])
    far = np.isfinite(tb) & ~ground
    cache = _RigCache(dirs32, origins, ego2img, t.astype(np.float32), row0, row1, ground, far, gx, gy,
                      sky_mix.astype(np.float32), r2.astype(np.float32))  # fmt: skip
    if len(_RIG_CACHE) >= 3:  # a full-size rig is ~200 MB of buffers: keep only a few
        _RIG_CACHE.pop(next(iter(_RIG_CACHE)))
    _RIG_CACHE[key] = cache
    return cache


# -- ground ---------------------------------------------------------------------------------------
@lru_cache(maxsize=TEXTURE_TILES)
def _texture_tile(seed: int) -> np.ndarray:
    """A periodic noise tile with a 1/f-like spectrum (patches of ~10 m down to grain), std 1.

    Raveled, with one wrapped row and column of padding so bilinear lookups need no wrap.
    """
    rng = np.random.default_rng(seed)
    k = np.hypot(np.fft.fftfreq(_TILE)[:, None], np.fft.rfftfreq(_TILE)[None, :]) / _TEXEL  # cycles/m
    spectrum = np.fft.rfft2(rng.standard_normal((_TILE, _TILE))) / (k + 1 / 12.0) ** 1.3
    tile = np.fft.irfft2(spectrum, s=(_TILE, _TILE))
    tile = ((tile - tile.mean()) / tile.std()).astype(np.float32)
    return np.pad(tile, ((0, 1), (0, 1)), mode="wrap").ravel()


def _sample(tile: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear lookup of ``tile`` at texel coordinates."""
    ix, iy = np.floor(x), np.floor(y)
    fx, fy = x - ix, y - iy
    n = _TILE + 1
    idx = (iy.astype(np.int32) & (_TILE - 1)) * n + (ix.astype(np.int32) & (_TILE - 1))
    a, b = tile.take(idx), tile.take(idx + 1)
    top = a + (b - a) * fx
    c, d = tile.take(idx + n), tile.take(idx + n + 1)
    return top + (c + (d - c) * fx - top) * fy


def _ground(cache: _RigCache, road_map: RoadMap, pose: tuple[float, float, float], style: Style):
    """Lit colour of the ground block, planar [3, C, H - row0, W]."""
    ex, ey, yaw = pose
    c, s = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
    wx = np.float32(ex) + c * cache.gx - s * cache.gy
    wy = np.float32(ey) + s * cache.gx + c * cache.gy
    mat = road_map.paint(np.stack([wx, wy], axis=-1))
    # Texture coordinates: the world, rotated and shifted per style, in texels.
    tx, ty, ang = style.texture_shift
    ca, sa = np.float32(np.cos(ang) / _TEXEL), np.float32(np.sin(ang) / _TEXEL)
    u, v = ca * wx - sa * wy + np.float32(tx / _TEXEL), sa * wx + ca * wy + np.float32(ty / _TEXEL)
    tile = _texture_tile(style.texture_seed)
    tex = np.clip(_sample(tile, u, v), -2.5, 2.5)
    amp = np.array([0.18, 0.08, 0.05, 0.1, 0.04, 0.04], dtype=np.float32) * np.float32(style.texture)
    shade = 1.0 + amp.take(mat) * tex
    dirt = np.clip(tex - 0.5, 0.0, 1.0) * (mat == 0)  # offroad: grass with dirt patches
    paint = np.flatnonzero(mat.ravel() >= 4)
    worn = np.zeros(mat.size, np.float32)  # paint wears in its own patches: a decorrelated lookup
    wear_tex = _sample(tile, v.ravel()[paint] * 3 + 201.0, u.ravel()[paint] * 3 + 77.0)
    worn[paint] = np.clip((wear_tex * 0.35 + style.paint_wear - 0.3) * 3.0, 0.0, 0.75)
    worn = worn.reshape(mat.shape)
    light = _light(np.array([0.0, 0.0, 1.0]), style.sun_dir, style)
    base = np.array([getattr(style, m) for m in _MATERIALS], dtype=np.float32)
    out = np.empty((3, *mat.shape), dtype=np.float32)
    far = (np.asarray(style.grass) + np.asarray(style.dirt)) / 2  # beyond FAR: a flat average
    for k in range(3):
        col = base[:, k].take(mat)
        col += (np.float32(style.dirt[k]) - col) * dirt
        col += (np.float32(style.asphalt[k]) - col) * worn
        col *= shade
        col[cache.far] = far[k]
        out[k] = col * light[k]
    return out


def _light(normals: np.ndarray, sun: np.ndarray, style: Style) -> np.ndarray:
    """Lambert + ambient light [..., 3] for unit normals [..., 3] and the sun in their frame."""
    lam = np.clip(normals @ np.asarray(sun, dtype=np.float64), 0.0, None)[..., None]
    light = np.asarray(style.ambient) + style.sun_intensity * lam * np.asarray(style.sun_color)
    return light.astype(np.float32)


# -- parts ----------------------------------------------------------------------------------------
def _pairs(corners: np.ndarray, ego2img: np.ndarray, h: int, w: int, row_lo: int = 0):
    """Visible (camera, part) pairs and each one's pixel rectangle [v0, v1) x [u0, u1).

    The box is clipped against the plane ``depth = _NEAR`` first, so a part beside a camera
    (a car in the next lane) gets the tight rectangle of its visible section, not the image.
    Corner pairs include diagonals; their crossings lie inside the clipped box, so they are
    harmless to the bounds and spare an edge table.
    """
    homo = np.einsum("cij,pkj->cpki", ego2img[:, :3, :3], corners) + ego2img[:, None, None, :3, 3]
    ia, ib = np.triu_indices(corners.shape[1], 1)
    da, db = homo[..., ia, 2], homo[..., ib, 2]
    cross = (da - _NEAR) * (db - _NEAR) < 0
    f = (_NEAR - da) / np.where(cross, db - da, 1.0)
    cut = homo[..., ia, :] + (homo[..., ib, :] - homo[..., ia, :]) * f[..., None]
    pts = np.concatenate([homo, cut], axis=2)
    valid = np.concatenate([homo[..., 2] >= _NEAR, cross], axis=2)
    depth = np.maximum(pts[..., 2], _NEAR)
    u, v = pts[..., 0] / depth, pts[..., 1] / depth
    # One pixel of slack each side: a pixel is in when its centre is inside the silhouette.
    u0 = np.clip(np.floor(np.where(valid, u, np.inf).min(-1)) - 1, 0, w)
    u1 = np.clip(np.ceil(np.where(valid, u, -np.inf).max(-1)) + 1, 0, w)
    v0 = np.clip(np.floor(np.where(valid, v, np.inf).min(-1)) - 1, row_lo, h)
    v1 = np.clip(np.ceil(np.where(valid, v, -np.inf).max(-1)) + 1, row_lo, h)
    keep = valid.any(-1) & (u0 < u1) & (v0 < v1)
    cam, part = np.nonzero(keep)
    return cam, part, *(a[keep].astype(np.int64) for a in (v0, v1, u0, u1))


def _pixels(v0, v1, u0, u1, budget: int = 1 << 20):
    """Chunks (pair of each pixel, rows, cols) over all the pairs' rectangles, ~``budget`` each."""
    sizes = (v1 - v0) * (u1 - u0)
    ends = np.cumsum(sizes)
    start = 0
    while start < len(sizes):
        stop = max(int(np.searchsorted(ends, ends[start] - sizes[start] + budget, "right")), start + 1)
        sz = sizes[start:stop]
        pair = np.repeat(np.arange(start, stop), sz)
        off = np.arange(sz.sum()) - np.repeat(np.cumsum(sz) - sz, sz)
        rw = (u1 - u0)[pair]
        yield pair, v0[pair] + off // rw, u0[pair] + off % rw
        start = stop


def _shadows(img_block, cache, parts, style) -> None:
    """Darken the ground under parts that touch it: a soft blob, cheap contact shading."""
    p = parts[parts[:, 2] <= 0.4]
    if not len(p):
        return
    # Drop parts inside a bigger one's footprint (a car's tyres): blobs must not stack.
    c, s = np.cos(p[:, 6]), np.sin(p[:, 6])
    dx, dy = p[None, :, 0] - p[:, None, 0], p[None, :, 1] - p[:, None, 1]  # [i, j]: j around i
    lx, ly = c[:, None] * dx + s[:, None] * dy, -s[:, None] * dx + c[:, None] * dy
    inside = (np.abs(lx) + p[None, :, 3] / 2 <= p[:, None, 3] / 2 + 0.1) & (
        np.abs(ly) + p[None, :, 4] / 2 <= p[:, None, 4] / 2 + 0.1
    )
    same_yaw = np.abs(np.sin(p[:, None, 6] - p[None, :, 6])) < 1e-3
    bigger = (p[:, 3] * p[:, 4])[:, None] > (p[:, 3] * p[:, 4])[None, :]
    p = p[~(inside & same_yaw & bigger).any(axis=0)]
    c, s = np.cos(p[:, 6]), np.sin(p[:, 6])
    soft = 0.25 + 0.1 * np.minimum(p[:, 3], p[:, 4])
    n_cam, hb, w = cache.ground.shape
    h, row0 = hb + cache.row0, cache.row0
    cam, pid, v0, v1, u0, u1 = _pairs(part_corners(p, grow=soft, flat=True), cache.ego2img, h, w, row0)
    shadow = np.zeros(n_cam * hb * w, dtype=np.float32)
    strength = 0.35 + 0.4 * style.sun_intensity  # flat overcast light casts weak shadows
    gx, gy, ground = cache.gx.ravel(), cache.gy.ravel(), cache.ground.ravel()
    for pair, rows, cols in _pixels(v0, v1, u0, u1):
        b = (cam[pair] * hb + rows - row0) * w + cols
        q = pid[pair]
        x, y = gx[b] - p[q, 0], gy[b] - p[q, 1]
        lx, ly = np.abs(c[q] * x + s[q] * y), np.abs(-s[q] * x + c[q] * y)
        ex = np.maximum(lx - p[q, 3] / 2 + soft[q], 0.0) / soft[q]
        ey = np.maximum(ly - p[q, 4] / 2 + soft[q], 0.0) / soft[q]
        np.maximum.at(shadow, b, (strength * np.exp(-(ex * ex + ey * ey)) * ground[b]).astype(np.float32))
    img_block *= 1.0 - shadow.reshape(n_cam, hb, w)  # planar [3, C, hb, W]: broadcasts over colour


def _cast(img, depth, ids, cache, parts, sun_ego, style) -> None:
    """Ray-cast every part into the flat colour [3, N], depth [N] and id [N] buffers."""
    n_cam, h, w = cache.depth0.shape
    cam, pid, v0, v1, u0, u1 = _pairs(part_corners(parts), cache.ego2img, h, w)
    if not len(cam):
        return
    c, s = np.cos(parts[:, 6]), np.sin(parts[:, 6])
    rel = cache.origins[cam] - np.column_stack([parts[pid, :2], parts[pid, 2] + parts[pid, 5] / 2])
    c_p, s_p, half = c[pid], s[pid], parts[pid, 3:6] / 2
    org = np.column_stack([c_p * rel[:, 0] + s_p * rel[:, 1], -s_p * rel[:, 0] + c_p * rel[:, 1], rel[:, 2]])
    # Per pair, one contiguous row each: rotation, then the slabs' near and far planes
    # relative to the ray origin in the part's frame (rotation about z only).
    prm = np.concatenate([np.stack([c_p, s_p]), (-half - org).T, (half - org).T]).astype(np.float32)
    dx_all, dy_all, dz_all = (cache.dirs[k].reshape(-1) for k in range(3))
    found = []
    for pair, rows, cols in _pixels(v0, v1, u0, u1):
        flat = (cam[pair] * h + rows) * w + cols
        q = [row.take(pair) for row in prm]
        dx, dy, dz = dx_all.take(flat), dy_all.take(flat), dz_all.take(flat)
        axes = (q[0] * dx + q[1] * dy, q[0] * dy - q[1] * dx, dz)
        with np.errstate(divide="ignore", invalid="ignore"):  # +-inf slabs for parallel rays
            lo, hi = [], []
            for a, da in enumerate(axes):  # slab method
                inv = 1.0 / da
                t1, t2 = q[2 + a] * inv, q[5 + a] * inv
                lo.append(np.minimum(t1, t2))
                hi.append(np.maximum(t1, t2))
        near = np.maximum(np.maximum(lo[0], lo[1]), lo[2])
        far = np.minimum(np.minimum(hi[0], hi[1]), hi[2])
        hit = np.flatnonzero((near <= far) & (near > 0) & (near < depth.take(flat)))
        t = near[hit]
        # The face the ray comes in through is the slab entered last; it is the + face of
        # that axis when the ray runs towards -.
        axis = np.where(t == lo[0][hit], 0, np.where(t == lo[1][hit], 1, 2))
        d_axis = np.choose(axis, [ax[hit] for ax in axes])
        z = t * dz[hit] - q[4][hit]  # height above the part's bottom: oz + t dz + h / 2
        found.append((flat[hit], t, pid[pair[hit]], 2 * axis + (d_axis < 0), z))
    flat, t, part, face, z = (np.concatenate(a) for a in zip(*found, strict=True))
    np.minimum.at(depth, flat, t)
    win = t <= depth[flat]
    flat, part, face, z = flat[win], part[win], face[win], z[win] + parts[part[win], 2]
    zero, one = np.zeros_like(c), np.ones_like(c)
    normals = np.stack(  # per part: -x, +x, -y, +y, -z, +z faces in the ego frame
        [np.stack(v, -1) for v in ((-c, -s, zero), (c, s, zero), (s, -c, zero), (-s, c, zero),
                                   (zero, zero, -one), (zero, zero, one))], axis=1
    )  # fmt: skip
    light = _light(normals, sun_ego, style)  # [P, 6, 3]
    # Darken surfaces near the ground: contact occlusion keeps boxes from looking pasted on.
    occl = (0.72 + 0.28 * np.clip(z / 0.6, 0.0, 1.0)).astype(np.float32)
    img[:, flat] = (parts[part, 7:10].astype(np.float32) * light[part, face] * occl[:, None]).T
    ids[flat] = part


def render_buffers(
    rig: CameraRig,
    road_map: RoadMap,
    ego_pose: tuple[float, float, float],
    parts: np.ndarray,
    style: Style,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``render`` plus its buffers: images uint8 [6, H, W, 3], the ray length to the visible
    surface float32 [6, H, W] (inf for sky) and the row of ``parts`` seen at each pixel int32
    [6, H, W] (-1 for ground and sky)."""
    cache = _rig_cache(rig)
    parts = np.asarray(parts, dtype=np.float64).reshape(-1, 10)
    n_cam, h, w = cache.depth0.shape
    pose = tuple(float(v) for v in ego_pose)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    sun_w = np.asarray(style.sun_dir)
    sun_ego = np.array([c * sun_w[0] + s * sun_w[1], -s * sun_w[0] + c * sun_w[1], sun_w[2]])

    img = np.zeros((3, n_cam, h, w), dtype=np.float32)
    img[:, :, cache.row0 :] = _ground(cache, road_map, pose, style)
    _shadows(img[:, :, cache.row0 :], cache, parts, style)
    depth = cache.depth0.copy()
    ids = np.full((n_cam, h, w), -1, dtype=np.int32)
    _cast(img.reshape(3, -1), depth.reshape(-1), ids.reshape(-1), cache, parts, sun_ego, style)

    # Fog towards the horizon colour over everything solid, then the sky where nothing was hit.
    fog = np.exp(-depth / np.float32(style.fog_distance))  # the share of the surface that survives
    r1 = cache.row1
    solid = np.isfinite(depth[:, :r1])
    glow = sum(cache.dirs[k, :, :r1] * np.float32(sun_ego[k]) for k in range(3))
    glow = np.clip(glow, 0.0, 1.0) ** 24 * np.float32(0.35 * style.sun_intensity)  # a halo round the sun
    # Sensor: exposure, per-camera white balance, vignetting; uniform noise from raw bytes,
    # several times cheaper than normal draws at camera size.
    vignette = 1.0 - np.float32(style.vignette) * cache.radius2
    noise = np.frombuffer(rng.bytes(img.size), dtype=np.uint8).reshape(img.shape)
    scale = np.float32(style.noise_sigma * np.sqrt(12.0))  # a byte's std is 255 / sqrt(12)
    out = np.empty((n_cam, h, w, 3), dtype=np.uint8)
    for k in range(3):
        hor, top = np.float32(style.sky_horizon[k]), np.float32(style.sky_top[k])
        ch = img[k]
        ch -= hor
        ch *= fog
        ch += hor
        sky = hor + (top - hor) * cache.sky_mix + glow * np.float32(style.sun_color[k])
        ch[:, :r1] = np.where(solid, ch[:, :r1], sky)
        gain = np.asarray(style.camera_gain, np.float32)[:, k] * np.float32(style.exposure * 255.0)
        ch *= gain[:, None, None] * vignette
        ch += noise[k] * scale
        ch += np.float32(0.5 - 127.5 * scale)  # centre the noise; + 0.5 rounds to nearest
        np.clip(ch, 0.0, 255.0, out=ch)
        out[..., k] = ch
    return out, depth, ids


def render(
    rig: CameraRig,
    road_map: RoadMap,
    ego_pose: tuple[float, float, float],
    parts: np.ndarray,
    style: Style,
    rng: np.random.Generator,
) -> np.ndarray:
    """Render the six views, uint8 [6, H, W, 3] in rig order.

    ``ego_pose`` is the ego's (x, y, yaw) in the world frame of ``road_map``; ``parts`` are
    float [P, 10] rows (cx, cy, z_bottom, l, w, h, yaw, r, g, b) in the EGO frame, as made by
    ``shapes.transform_parts``. ``rng`` only draws the sensor noise.
    """
    return render_buffers(rig, road_map, ego_pose, parts, style, rng)[0]
