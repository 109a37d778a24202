"""Vectorised ray casting of a simulated spinning LiDAR (and a pushbroom line scanner) against a scene.

The spinning sensor is HDL-64E-like: 64 beams in two blocks as on the real unit (32 upper beams evenly from
+2.0 to -8.33 degrees, 32 lower beams from -8.87 to -24.87 degrees), a full turn per scan, 80 m maximum range,
Gaussian range noise of 2 cm. The azimuth step is 0.6 degrees (600 columns; the real sensor turns at about
0.17 degrees per firing at 10 Hz), so a scan holds at most 38,400 returns; a block map accumulates about 75
scans and keeps 50,000 points, so the coarser step costs the maps nothing but time. Rays that hit nothing are dropped.

Cost control: a primitive is intersected only with the rays of the azimuth columns its bounding circle covers
(plus a margin for sensor pitch and roll), and only primitives within range are considered; the ground height
field is intersected by a coarse march with a sign-change bracket refined by regula falsi.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gdm_ros.datasets.synth.ground import bilinear, nearest_label
from gdm_ros.datasets.synth.primitives import Primitives
from gdm_ros.datasets.synth.scene import Scene

#: Samples of the ground march within the height window of a ray.
MARCH_SAMPLES = 10

#: Reflectance-like intensity per label (road, sidewalk, terrain, building, vegetation, trunk, pole, car,
#: fence), perturbed per point.
_INTENSITY = np.array([0.25, 0.35, 0.3, 0.4, 0.2, 0.3, 0.6, 0.7, 0.5], dtype=np.float32)


@dataclass(frozen=True)
class LidarModel:
    """Spinning LiDAR model (defaults: HDL-64E-like, see the module docstring).

    Attributes:
        beams: number of beams (the elevations are the real two-block layout, resampled when not 64).
        azimuth_step_deg: horizontal angle between columns.
        max_range, min_range: kept returns [m].
        range_noise: standard deviation of the range noise [m].
        fov_deg: (top, bottom) elevation [deg] of beams spread evenly (an OS1-like unit: (16.6, -16.6));
            None: the HDL-64E's two blocks.
    """

    beams: int = 64
    azimuth_step_deg: float = 0.6
    max_range: float = 80.0
    min_range: float = 0.9
    range_noise: float = 0.02
    fov_deg: tuple[float, float] | None = None

    def elevations(self) -> np.ndarray:
        """Beam elevations [rad], top first."""
        if self.fov_deg is not None:
            return np.radians(np.linspace(self.fov_deg[0], self.fov_deg[1], self.beams))
        upper = np.linspace(2.0, -8.33, 32)
        lower = np.linspace(-8.87, -24.87, 32)
        full = np.concatenate([upper, lower])
        if self.beams != 64:
            full = np.interp(np.linspace(0, 63, self.beams), np.arange(64), full)
        return np.radians(full)

    def directions(self) -> np.ndarray:
        """(columns * beams, 3) unit ray directions in the sensor frame, column-major (column, beam)."""
        az = np.radians(np.arange(0.0, 360.0, self.azimuth_step_deg))
        el = self.elevations()
        ca, sa = np.cos(az)[:, None], np.sin(az)[:, None]
        ce, se = np.cos(el)[None, :], np.sin(el)[None, :]
        d = np.stack([ca * ce, sa * ce, np.broadcast_to(se, (len(az), len(el)))], axis=-1)
        return d.reshape(-1, 3)


@dataclass(frozen=True)
class PushbroomModel:
    """A vertical line scanner (like the SICK LMS on KITTI-360's roof) that sweeps the street as the car
    moves: each line is a fan of rays in the plane across the direction of travel, from horizontal right
    over the zenith to horizontal left.

    Attributes:
        angle_step_deg: angle between the rays of a line.
        lines_per_meter: lines per metre of travel.
        max_range: kept returns [m].
        range_noise: standard deviation of the range noise [m].
    """

    angle_step_deg: float = 1.0
    lines_per_meter: float = 2.0
    max_range: float = 80.0
    range_noise: float = 0.02

    def directions(self) -> np.ndarray:
        """(R, 3) unit directions in the sensor frame (x forward, y left, z up)."""
        a = np.radians(np.arange(0.0, 180.0 + 1e-9, self.angle_step_deg))
        return np.stack([np.zeros_like(a), -np.cos(a), np.sin(a)], axis=1)


def cast(scene: Scene, origin: np.ndarray, dirs: np.ndarray, max_range: float, columns: int | None = None,
         yaw: float = 0.0, rng: np.random.Generator | None = None,
         plane: np.ndarray | None = None, elevations: np.ndarray | None = None,
         tilt: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Cast rays from one origin.

    Args:
        scene: the scene.
        origin: (3,) world position.
        dirs: (R, 3) world unit directions. With ``columns`` set they must be ordered (column, beam) with
            column c at sensor azimuth ``2 pi c / columns`` and the sensor heading ``yaw`` (world azimuth of
            column 0), which enables azimuth culling.
        max_range: rays longer than this return nothing.
        rng: randomness of porous and soft primitives.
        plane: horizontal unit normal of a vertical plane that holds all rays (a line scanner): primitives
            that do not reach the plane are skipped.

    Returns:
        (t (R,) range along each ray, inf where nothing was hit; label (R,) uint8).
    """
    rng = rng if rng is not None else np.random.default_rng(0)
    R = len(dirs)
    t = _ground(scene, origin, dirs, max_range)
    H_lab = np.full(R, 255, dtype=np.uint8)
    hit = np.isfinite(t)
    if hit.any():
        p = origin + t[hit, None] * dirs[hit]
        H, L, x0, y0 = scene.ground.patch(origin[0] - max_range - 1, origin[1] - max_range - 1,
                                          origin[0] + max_range + 1, origin[1] + max_range + 1)
        H_lab[hit] = nearest_label(L, x0, y0, p[:, 0], p[:, 1])
    for prims, kind in ((scene.boxes, 'box'), (scene.cylinders, 'cyl'), (scene.ellipsoids, 'ell')):
        idx = prims.near(origin[:2], max_range)
        if plane is not None and len(idx):
            idx = idx[np.abs((prims.center[idx, :2] - origin[:2]) @ plane[:2]) <= prims.radius[idx]]
        if len(idx) == 0:
            continue
        ray, prim = _pairs(prims, idx, origin, R, columns, yaw, elevations, tilt)
        if len(ray) == 0:
            continue
        # a primitive beyond the ray's current hit cannot be seen along it
        reach = np.linalg.norm(prims.center[prim, :2] - origin[:2], axis=1) - prims.radius[prim] - 0.5
        ahead = reach < t[ray]
        ray, prim = ray[ahead], prim[ahead]
        th = _intersect(kind, prims, prim, origin, dirs[ray], rng)
        ok = np.isfinite(th) & (th < t[ray])
        if not ok.any():
            continue
        ray, prim, th = ray[ok], prim[ok], th[ok]
        best = np.full(R, np.inf)
        np.minimum.at(best, ray, th)
        win = th <= best[ray]
        ray, prim, th = ray[win], prim[win], th[win]
        t[ray] = th
        H_lab[ray] = prims.label[prim]
    t[t > max_range] = np.inf
    return t, H_lab


def _pairs(prims: Primitives, idx: np.ndarray, origin: np.ndarray, R: int, columns: int | None, yaw: float,
           elevations: np.ndarray | None = None, tilt: float = 0.0):
    """(ray, primitive) candidate pairs, culled by azimuth and elevation when the rays form a column grid.

    ``elevations`` are the beam elevations (decreasing), ``tilt`` the sensor's tilt from level [rad]: a
    primitive is paired only with the beams whose elevation (widened by the tilt) meets its vertical extent.
    Without both ``columns`` and ``elevations`` every ray is paired with every primitive.
    """
    if columns is None or elevations is None:
        ray = np.tile(np.arange(R), len(idx))
        prim = np.repeat(idx, R)
        return ray, prim
    beams = R // columns
    rel = prims.center[idx, :2] - origin[:2]
    dist = np.linalg.norm(rel, axis=1)
    rad = prims.radius[idx]
    inside = dist <= rad + 0.5
    az = np.arctan2(rel[:, 1], rel[:, 0]) - yaw
    margin = np.radians(1.0) + tilt
    half = np.where(inside, np.pi, np.arcsin(np.clip(rad / np.maximum(dist, 1e-9), 0, 1))) + margin
    step = 2 * np.pi / columns
    k0 = np.floor((az - half) / step).astype(np.int64)
    k1 = np.ceil((az + half) / step).astype(np.int64)
    ncol = np.minimum(k1 - k0 + 1, columns)
    # beams: elevation interval of the primitive's vertical extent over its horizontal distance interval
    near = np.maximum(dist - rad, 0.3)
    far = dist + rad
    dz_lo = prims.zlo[idx] - origin[2]
    dz_hi = prims.zhi[idx] - origin[2]
    el_hi = np.arctan2(dz_hi, np.where(dz_hi > 0, near, far)) + margin
    el_lo = np.arctan2(dz_lo, np.where(dz_lo > 0, far, near)) - margin
    el_lo = np.where(inside, -np.pi, el_lo)
    el_hi = np.where(inside & (dz_hi > 0), np.pi, el_hi)
    neg = -elevations  # increasing
    b0 = np.searchsorted(neg, -el_hi, side='left')
    b1 = np.searchsorted(neg, -el_lo, side='right')
    nb = np.maximum(b1 - b0, 0)
    ncol = np.where(nb > 0, ncol, 0)
    entry_prim = np.repeat(np.arange(len(idx)), ncol)
    offsets = np.arange(ncol.sum()) - np.repeat(np.cumsum(ncol) - ncol, ncol)
    cols = (np.repeat(k0, ncol) + offsets) % columns
    nbe = nb[entry_prim]
    start = cols * beams + b0[entry_prim]
    total = int(nbe.sum())
    ray = np.repeat(start, nbe) + (np.arange(total) - np.repeat(np.cumsum(nbe) - nbe, nbe))
    prim_local = np.repeat(entry_prim, nbe)
    return ray, idx[prim_local]


def _intersect(kind: str, prims: Primitives, prim: np.ndarray, o: np.ndarray, d: np.ndarray,
               rng: np.random.Generator) -> np.ndarray:
    c = prims.center[prim]
    s = prims.size[prim]
    inf = np.inf
    if kind == 'box':
        cy, sy = np.cos(prims.yaw[prim]), np.sin(prims.yaw[prim])
        rel = o - c
        ox = cy * rel[:, 0] + sy * rel[:, 1]
        oy = -sy * rel[:, 0] + cy * rel[:, 1]
        oz = rel[:, 2]
        dx = cy * d[:, 0] + sy * d[:, 1]
        dy = -sy * d[:, 0] + cy * d[:, 1]
        dz = d[:, 2]
        tmin = np.full(len(prim), -inf)
        tmax = np.full(len(prim), inf)
        for oo, dd, hh in ((ox, dx, s[:, 0]), (oy, dy, s[:, 1]), (oz, dz, s[:, 2])):
            with np.errstate(divide='ignore', invalid='ignore'):
                inv = 1.0 / np.where(np.abs(dd) < 1e-12, 1e-12, dd)
            a = (-hh - oo) * inv
            b = (hh - oo) * inv
            tmin = np.maximum(tmin, np.minimum(a, b))
            tmax = np.minimum(tmax, np.maximum(a, b))
        th = np.where((tmax >= tmin) & (tmin > 0), tmin, inf)
        chord = tmax - tmin
    elif kind == 'cyl':
        rel = o[:2] - c[:, :2]
        a = d[:, 0] ** 2 + d[:, 1] ** 2
        b = 2 * (rel[:, 0] * d[:, 0] + rel[:, 1] * d[:, 1])
        cc = (rel ** 2).sum(axis=1) - s[:, 0] ** 2
        disc = b * b - 4 * a * cc
        with np.errstate(invalid='ignore', divide='ignore'):
            th = (-b - np.sqrt(disc)) / (2 * a)
        z = o[2] + th * d[:, 2]
        good = (disc > 0) & (th > 0) & (z >= c[:, 2]) & (z <= c[:, 2] + s[:, 2])
        th = np.where(good, th, inf)
        chord = np.zeros(len(prim))
    else:
        rel = (o - c) / s
        dd = d / s
        a = (dd ** 2).sum(axis=1)
        b = 2 * (rel * dd).sum(axis=1)
        cc = (rel ** 2).sum(axis=1) - 1.0
        disc = b * b - 4 * a * cc
        with np.errstate(invalid='ignore'):
            root = np.sqrt(disc)
        t1 = (-b - root) / (2 * a)
        t2 = (-b + root) / (2 * a)
        th = np.where((disc > 0) & (t1 > 0), t1, inf)
        chord = np.where(disc > 0, t2 - t1, 0.0)
    soft = prims.soft[prim]
    if soft.any():
        extra = np.minimum(rng.exponential(1.0, len(prim)) * soft, 0.8 * np.maximum(chord, 0.0))
        th = th + np.where(soft > 0, extra, 0.0)
    porous = prims.porous[prim]
    if porous.any():
        th = np.where(rng.random(len(prim)) < porous, inf, th)
    return th


def _ground(scene: Scene, o: np.ndarray, d: np.ndarray, max_range: float) -> np.ndarray:
    """First crossing of each ray with the ground height field (inf when none within ``max_range``).

    A ray can only meet the ground where its height lies between the lowest and highest ground of the patch
    around the sensor; it is marched with :data:`MARCH_SAMPLES` samples over that window (denser near its
    start) and the first sign change is refined by regula falsi.
    """
    H, _, x0, y0 = scene.ground.patch(o[0] - max_range - 1, o[1] - max_range - 1,
                                      o[0] + max_range + 1, o[1] + max_range + 1)
    hmin, hmax = float(H.min()) - 0.05, float(H.max()) + 0.05
    dz = d[:, 2]
    with np.errstate(divide='ignore', invalid='ignore'):
        t_top = (hmax - o[2]) / dz      # where the ray passes the highest ground
        t_bot = (hmin - o[2]) / dz      # ... and the lowest
    lo = np.where(dz < 0, np.maximum(t_top, 0.0), 0.0)
    hi = np.where(dz < 0, t_bot, np.where(dz > 0, t_top, max_range))
    hi = np.minimum(np.where(np.isfinite(hi), hi, max_range), max_range)
    t = np.full(len(d), np.inf)
    rows = np.flatnonzero((hi > lo) & (o[2] > hmin))
    if len(rows) == 0:
        return t
    u = np.linspace(0.0, 1.0, MARCH_SAMPLES) ** 1.5
    lo_r, hi_r = lo[rows], hi[rows]
    ts = lo_r[:, None] + (hi_r - lo_r)[:, None] * u[None, :]
    dr = d[rows]
    f = o[2] + dr[:, 2:3] * ts - bilinear(H, x0, y0, o[0] + dr[:, 0:1] * ts, o[1] + dr[:, 1:2] * ts)
    below = f < 0
    first = np.argmax(below, axis=1)
    good = below.any(axis=1) & (first > 0)
    rows, first, ts, f, dr = rows[good], first[good], ts[good], f[good], dr[good]
    if len(rows) == 0:
        return t
    i = np.arange(len(rows))
    ta, tb = ts[i, first - 1], ts[i, first]
    fa, fb = f[i, first - 1], f[i, first]
    for _ in range(4):
        tm = ta - fa * (tb - ta) / (fb - fa)
        fm = o[2] + dr[:, 2] * tm - bilinear(H, x0, y0, o[0] + dr[:, 0] * tm, o[1] + dr[:, 1] * tm)
        pos = fm > 0
        ta, fa = np.where(pos, tm, ta), np.where(pos, fm, fa)
        tb, fb = np.where(pos, tb, tm), np.where(pos, fb, fm)
    t[rows] = ta - fa * (tb - ta) / (fb - fa)
    return t


def spin_scan(scene: Scene, T_world_velo: np.ndarray, model: LidarModel, rng: np.random.Generator,
              dirs_velo: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One full turn of the spinning LiDAR at ``T_world_velo``.

    Returns:
        (points (K, 4) float32 x y z intensity in the sensor frame, labels (K,) uint8).
    """
    if dirs_velo is None:
        dirs_velo = model.directions()
    R = T_world_velo[:3, :3]
    dirs = dirs_velo @ R.T
    columns = int(round(360.0 / model.azimuth_step_deg))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    tilt = float(np.arccos(np.clip(R[2, 2], -1.0, 1.0)))
    t, lab = cast(scene, T_world_velo[:3, 3], dirs, model.max_range, columns, yaw, rng,
                  elevations=model.elevations(), tilt=tilt)
    return _finish(t, lab, dirs_velo, model.min_range, model.max_range, model.range_noise, rng)


def pushbroom_lines(scene: Scene, T_world_velo_lines: np.ndarray, T_velo_ref: np.ndarray,
                    model: PushbroomModel, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Lines of the pushbroom scanner at several sensor poses, expressed in one reference sensor frame.

    Args:
        T_world_velo_lines: (L, 4, 4) sensor poses of the lines.
        T_velo_ref: 4x4 world-to-reference transform (``inv(T_world_velo)`` of the frame the points belong to).

    Returns:
        (points (K, 4) float32 in the reference frame, labels (K,) uint8).
    """
    dirs_s = model.directions()
    pts, labs = [], []
    for T in T_world_velo_lines:
        dirs = dirs_s @ T[:3, :3].T
        across = T[:3, 0] - T[2, 0] * np.array([0.0, 0.0, 1.0])
        t, lab = cast(scene, T[:3, 3], dirs, model.max_range, None, 0.0, rng,
                      plane=across / max(np.linalg.norm(across), 1e-9))
        p, lb = _finish(t, lab, dirs_s, 0.5, model.max_range, model.range_noise, rng)
        M = T_velo_ref @ T
        p[:, :3] = p[:, :3] @ M[:3, :3].T.astype(np.float32) + M[:3, 3].astype(np.float32)
        pts.append(p)
        labs.append(lb)
    if not pts:
        return np.zeros((0, 4), np.float32), np.zeros(0, np.uint8)
    return np.concatenate(pts), np.concatenate(labs)


def _finish(t, lab, dirs_sensor, min_range, max_range, noise, rng):
    keep = np.isfinite(t)
    r = t[keep] + rng.normal(0.0, noise, int(keep.sum()))
    ok = (r >= min_range) & (r <= max_range)
    r = r[ok]
    lab = lab[keep][ok]
    xyz = dirs_sensor[keep][ok] * r[:, None]
    inten = np.clip(_INTENSITY[np.minimum(lab, len(_INTENSITY) - 1)] + rng.normal(0, 0.05, len(r)), 0, 1)
    out = np.empty((len(r), 4), np.float32)
    out[:, :3] = xyz
    out[:, 3] = inten
    return out, lab
