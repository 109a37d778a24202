"""Procedural street scene of analytic primitives along a drive.

The street is cut into segments of 60-250 m. Each segment draws a road half-width per side (3-15 m, varying
smoothly along the segment and blended over 15 m between segments) and a *side type* per side, which decides
what stands there (:data:`SIDE_TYPES`): continuous urban facades, residential houses with gardens, hedges and
fences, tree-lined avenues, open areas (parking lots and squares) and green land with scattered trees on
rising or falling terrain. Side streets leave the road every 80-300 m. Objects: buildings (boxes, 4-30 m tall,
some with a set-back upper storey), trees (trunk cylinder + crown ellipsoid the LiDAR penetrates a little),
poles with lamp arms, parked cars (body + cabin), fences (porous) and hedges. Nothing is placed on a road or
sidewalk of any part of the network. Everything is a pure function of the drive and :class:`SceneParams`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from gdm_ros.datasets.synth.ground import ROAD, SIDEWALK, TERRAIN, HeightField, Stations, TerrainNoise
from gdm_ros.paths import resample_path

BUILDING, VEGETATION, TRUNK, POLE, CAR, FENCE = 3, 4, 5, 6, 7, 8
LABEL_NAMES = ('road', 'sidewalk', 'terrain', 'building', 'vegetation', 'trunk', 'pole', 'car', 'fence')
#: Label groups used by the statistics.
LABEL_GROUPS = {'ground': (ROAD, SIDEWALK, TERRAIN), 'facades': (BUILDING,),
                'vegetation': (VEGETATION, TRUNK), 'objects': (POLE, CAR, FENCE)}

#: What stands on each side type. Ranges are uniform draws; ``*_p`` are probabilities; lengths in metres.
SIDE_TYPES: dict[str, dict] = {
    'urban': dict(sidewalk=(2.0, 5.0), curb=(0.10, 0.16), terrain=(0.0, 0.3), building_p=1.0,
                  setback=(0.0, 1.5), height=(12.0, 30.0), length=(10.0, 40.0), depth=(12.0, 20.0),
                  gap_p=0.15, gap=(2.0, 10.0), back_p=0.8, street_trees_p=0.6, tree_spacing=(6.0, 11.0),
                  garden_trees=0.0, hedge_p=0.0, fence_p=0.0, cars_p=0.7, pole_spacing=(25.0, 35.0)),
    'residential': dict(sidewalk=(1.5, 3.0), curb=(0.10, 0.15), terrain=(0.2, 1.5), building_p=1.0,
                        setback=(1.5, 5.0), height=(6.0, 15.0), length=(8.0, 18.0), depth=(8.0, 14.0),
                        gap_p=0.5, gap=(2.0, 8.0), back_p=0.4, street_trees_p=0.8, tree_spacing=(6.0, 11.0),
                        garden_trees=0.08, hedge_p=0.5, fence_p=0.3, cars_p=0.5, pole_spacing=(30.0, 45.0)),
    'avenue': dict(sidewalk=(3.0, 6.0), curb=(0.12, 0.16), terrain=(0.0, 0.3), building_p=1.0,
                   setback=(1.0, 6.0), height=(14.0, 30.0), length=(15.0, 40.0), depth=(12.0, 20.0),
                   gap_p=0.3, gap=(3.0, 12.0), back_p=0.7, street_trees_p=1.0, tree_spacing=(7.0, 10.0),
                   garden_trees=0.0, hedge_p=0.1, fence_p=0.0, cars_p=0.6, pole_spacing=(25.0, 35.0)),
    'open': dict(sidewalk=(2.0, 4.0), curb=(0.10, 0.15), terrain=(0.0, 0.1), building_p=0.7,
                 setback=(15.0, 30.0), height=(6.0, 20.0), length=(20.0, 50.0), depth=(15.0, 30.0),
                 gap_p=0.5, gap=(10.0, 30.0), back_p=0.3, street_trees_p=0.6, tree_spacing=(8.0, 14.0),
                 garden_trees=0.0, hedge_p=0.2, fence_p=0.1, cars_p=0.2, pole_spacing=(20.0, 30.0)),
    'green': dict(sidewalk=(0.0, 2.0), curb=(0.0, 0.12), terrain=(1.0, 4.0), building_p=0.4,
                  setback=(8.0, 25.0), height=(4.0, 9.0), length=(8.0, 15.0), depth=(8.0, 12.0),
                  gap_p=0.9, gap=(15.0, 40.0), back_p=0.1, street_trees_p=0.6, tree_spacing=(7.0, 12.0),
                  garden_trees=0.08, hedge_p=0.3, fence_p=0.2, cars_p=0.1, pole_spacing=(35.0, 50.0)),
}


@dataclass(frozen=True)
class SceneParams:
    """Parameters of the street scene.

    Attributes:
        seed: seed of every random draw of the scene.
        segment_length: range of street segment lengths [m].
        side_weights: probability of each side type (keys of :data:`SIDE_TYPES`).
        road_classes: (low, high) half-width ranges [m] of narrow/normal/wide/boulevard roads.
        road_class_weights: their probabilities.
        side_street_spacing: range of distances between side streets [m].
        reach: objects are placed up to this lateral distance from the path [m].
        lead: the street goes on this far before the first and after the last pose [m] (straight), so that
            the ends of a drive look like the rest of it.
    """

    seed: int = 0
    segment_length: tuple[float, float] = (60.0, 250.0)
    side_weights: dict = field(default_factory=lambda: {'urban': 0.4, 'residential': 0.25, 'avenue': 0.2,
                                                        'open': 0.05, 'green': 0.1})
    road_classes: tuple = ((3.0, 4.5), (4.5, 7.0), (7.0, 11.0), (10.0, 15.0))
    road_class_weights: tuple = (0.35, 0.45, 0.15, 0.05)
    side_street_spacing: tuple[float, float] = (80.0, 300.0)
    reach: float = 48.0
    lead: float = 80.0


@dataclass
class Primitives:
    """Analytic primitives of one kind, as arrays.

    Boxes: ``center`` (n, 3), ``size`` (n, 3) half extents in the box frame, ``yaw`` (n,).
    Cylinders (vertical): ``center`` (n, 3) with z the bottom, ``size`` (n, 3) = (radius, radius, height).
    Ellipsoids: ``center`` (n, 3), ``size`` (n, 3) radii (axis aligned).
    ``label`` (n,) uint8, ``porous`` (n,) probability that a ray passes through, ``soft`` (n,) mean extra
    penetration of a hit into the volume [m] (foliage), ``radius`` (n,) horizontal bounding radius.
    """

    center: np.ndarray
    size: np.ndarray
    yaw: np.ndarray
    label: np.ndarray
    porous: np.ndarray
    soft: np.ndarray
    kind: str = 'box'

    def __post_init__(self) -> None:
        self.radius = np.hypot(self.size[:, 0], self.size[:, 1]) if len(self.center) else np.zeros(0)
        if self.kind == 'cyl':
            self.radius = self.size[:, 0].copy()
            self.zlo, self.zhi = self.center[:, 2], self.center[:, 2] + self.size[:, 2]
        else:
            if self.kind == 'ell':
                self.radius = np.maximum(self.size[:, 0], self.size[:, 1])
            self.zlo, self.zhi = self.center[:, 2] - self.size[:, 2], self.center[:, 2] + self.size[:, 2]
        self.tree = cKDTree(self.center[:, :2]) if len(self.center) else None
        self.max_radius = float(self.radius.max()) if len(self.radius) else 0.0

    def __len__(self) -> int:
        return len(self.center)

    def near(self, xy: np.ndarray, distance: float) -> np.ndarray:
        """Indices of primitives whose footprint may come within ``distance`` of ``xy``."""
        if self.tree is None:
            return np.zeros(0, dtype=np.int64)
        idx = np.asarray(self.tree.query_ball_point(xy, distance + self.max_radius), dtype=np.int64)
        if len(idx) == 0:
            return idx
        d = np.linalg.norm(self.center[idx, :2] - xy, axis=1)
        return np.sort(idx[d <= distance + self.radius[idx]])


class _Builder:
    def __init__(self, kind: str):
        self.kind = kind
        self.rows: list[tuple] = []

    def add(self, center, size, yaw=0.0, label=BUILDING, porous=0.0, soft=0.0) -> None:
        self.rows.append((tuple(center), tuple(size), yaw, label, porous, soft))

    def build(self) -> Primitives:
        if not self.rows:
            z3 = np.zeros((0, 3))
            z = np.zeros(0)
            return Primitives(z3, z3, z, z.astype(np.uint8), z, z, self.kind)
        c, s, y, lab, p, soft = zip(*self.rows)
        return Primitives(np.array(c, float), np.array(s, float), np.array(y, float),
                          np.array(lab, np.uint8), np.array(p, float), np.array(soft, float), self.kind)


@dataclass
class Scene:
    """A built street scene: road network, ground and primitives."""

    stations: Stations
    ground: HeightField
    boxes: Primitives
    cylinders: Primitives
    ellipsoids: Primitives
    side_types: np.ndarray  # (S_driven, 2) index into list(SIDE_TYPES)
    driven_s: np.ndarray    # (S_driven,) arc length of the driven stations
    params: SceneParams

    def counts(self) -> dict[str, int]:
        out = {}
        for prims in (self.boxes, self.cylinders, self.ellipsoids):
            for lab in np.unique(prims.label):
                name = LABEL_NAMES[int(lab)]
                out[name] = out.get(name, 0) + int((prims.label == lab).sum())
        return out


def build_scene(positions: np.ndarray, ground_offset: float, params: SceneParams) -> Scene:
    """Build the scene along a drive.

    Args:
        positions: (N, 3) pose-frame positions of the drive (any rate; stops allowed).
        ground_offset: height of the pose frame above the road [m].
        params: scene parameters (the seed included).

    Raises:
        PathError: the drive is shorter than a metre.
    """
    rng = np.random.default_rng(params.seed)
    positions = _extend(np.asarray(positions, dtype=np.float64), params.lead)
    path = resample_path(positions, spacing=1.0, tangent_window=3.0, s_offset=-params.lead)
    n = len(path)
    xy = path.points[:, :2]
    z = path.points[:, 2] - ground_offset
    tangent, normal = path.tangents[:, :2], path.normals[:, :2]
    slope = np.gradient(z, path.s) if n > 1 else np.zeros(n)
    master = _revisits(xy, tangent, path.s)
    types = list(SIDE_TYPES)
    side_type, width, sidewalk, curb, terrain = _segments(path.s, master, rng, params, types)
    _inherit(master, xy, tangent, normal, side_type, width, sidewalk, curb, terrain)
    driven = Stations(xy, z, slope, tangent, normal, width, sidewalk, curb, terrain, np.ones(n, bool))
    stubs, stub_roots = _side_streets(driven, master, side_type, rng, params, types)
    stations = Stations.concat([driven] + stubs) if stubs else driven
    ground = HeightField(stations, TerrainNoise(rng))
    boxes, cylinders, ellipsoids = _Builder('box'), _Builder('cyl'), _Builder('ell')
    placer = _Placer(stations, ground, rng, boxes, cylinders, ellipsoids)
    fresh = master == np.arange(n)
    for side in (0, 1):
        for start, stop in _runs(side_type[:, side], fresh):
            placer.side(driven, start, stop, side, types[side_type[start, side]], stub_roots, params.reach)
    return Scene(stations, ground, boxes.build(), cylinders.build(), ellipsoids.build(), side_type,
                 path.s, params)


def _extend(positions: np.ndarray, lead: float) -> np.ndarray:
    """The path with straight pieces of ``lead`` metres added before its start and after its end."""
    if lead <= 0:
        return positions
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(positions[:, :2], axis=0), axis=1))])
    if s[-1] < 1.0:
        return positions
    k = np.arange(int(lead), 0, -1, dtype=float)[:, None]

    def direction(a, b):
        d = positions[b, :2] - positions[a, :2]
        return d / max(np.linalg.norm(d), 1e-9)

    i5 = int(np.searchsorted(s, min(5.0, s[-1])))
    j5 = int(np.searchsorted(s, max(s[-1] - 5.0, 0.0)))
    head = positions[0] - np.concatenate([k * direction(0, i5), np.zeros((len(k), 1))], axis=1)
    tail = positions[-1] + np.concatenate([k[::-1] * direction(j5, len(s) - 1), np.zeros((len(k), 1))], axis=1)
    return np.concatenate([head, positions, tail])


def _revisits(xy: np.ndarray, tangent: np.ndarray, s: np.ndarray) -> np.ndarray:
    """For each station the earliest station of the same street (itself when the street is new)."""
    n = len(xy)
    master = np.arange(n)
    tree = cKDTree(xy)
    for i, near in enumerate(tree.query_ball_point(xy, 6.0)):
        best, best_d = -1, np.inf
        for j in near:
            if s[j] < s[i] - 40.0 and abs(tangent[i] @ tangent[j]) > 0.85:
                d = float(np.sum((xy[i] - xy[j]) ** 2))
                if d < best_d:
                    best, best_d = j, d
        if best >= 0:
            master[i] = master[best]
    return master


def _segments(s, master, rng, params: SceneParams, types):
    n = len(s)
    side_type = np.zeros((n, 2), dtype=np.int64)
    width = np.zeros((n, 2))
    sidewalk = np.zeros((n, 2))
    curb = np.zeros((n, 2))
    terrain = np.zeros((n, 2))
    weights = np.array([params.side_weights.get(t, 0.0) for t in types], float)
    weights /= weights.sum()
    start = 0
    while start < n:
        length = int(rng.uniform(*params.segment_length))
        stop = min(n, start + length)
        cls = rng.choice(len(params.road_classes), p=np.asarray(params.road_class_weights) / sum(
            params.road_class_weights))
        lo, hi = params.road_classes[cls]
        base = rng.uniform(lo, hi)
        ss = s[start:stop]
        for side in (0, 1):
            t = int(rng.choice(len(types), p=weights))
            spec = SIDE_TYPES[types[t]]
            side_type[start:stop, side] = t
            w0 = np.clip(base * rng.uniform(0.75, 1.3), 3.0, 15.0)
            lam, phase = rng.uniform(40, 120), rng.uniform(0, 2 * np.pi)
            width[start:stop, side] = np.clip(w0 * (1 + 0.12 * np.sin(2 * np.pi * ss / lam + phase)), 3.0, 15.0)
            sidewalk[start:stop, side] = rng.uniform(*spec['sidewalk'])
            curb[start:stop, side] = rng.uniform(*spec['curb']) if sidewalk[start, side] > 0.5 else 0.0
            terrain[start:stop, side] = rng.uniform(*spec['terrain']) * rng.choice([-1.0, 1.0, 1.0])
        start = stop
    for arr in (width, sidewalk, terrain):  # blend segment changes over 15 m
        for side in (0, 1):
            arr[:, side] = _smooth(arr[:, side], 15)
    return side_type, width, sidewalk, curb, terrain


def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    if len(x) < 2:
        return x
    pad = np.concatenate([np.full(k, x[0]), x, np.full(k, x[-1])])
    return np.convolve(pad, np.ones(k) / k, mode='same')[k:-k]


def _inherit(master, xy, tangent, normal, *arrays) -> None:
    """Revisiting stations take their street's parameters, seen from their own lane and direction."""
    side_type, width, sidewalk, curb, terrain = arrays
    for i in np.flatnonzero(master != np.arange(len(master))):
        m = master[i]
        off = float((xy[i] - xy[m]) @ normal[m])
        same = float(tangent[i] @ tangent[m]) > 0
        order = [0, 1] if same else [1, 0]
        for arr in (side_type, sidewalk, curb, terrain):
            arr[i] = arr[m, order]
        if same:
            width[i] = [width[m, 0] - off, width[m, 1] + off]
        else:
            width[i] = [width[m, 1] + off, width[m, 0] - off]
        width[i] = np.maximum(width[i], 2.0)


def _side_streets(driven: Stations, master, side_type, rng, params: SceneParams, types):
    stubs, roots = [], []
    n = len(driven)
    i = int(rng.uniform(*params.side_street_spacing) / 2)
    curvature = np.abs(np.gradient(np.unwrap(np.arctan2(driven.tangent[:, 1], driven.tangent[:, 0]))))
    while i < n - 10:
        ok = (master[max(0, i - 15):i + 15] == np.arange(max(0, i - 15), min(n, i + 15))).all()
        if ok and curvature[max(0, i - 10):i + 10].max() < 0.03:
            sides = [0, 1] if rng.random() < 0.3 else [int(rng.integers(2))]
            for side in sides:
                if types[side_type[i, side]] == 'green' and rng.random() < 0.7:
                    continue
                sign = 1.0 if side == 0 else -1.0
                direction = sign * driven.normal[i]
                lateral = np.arange(max(driven.width[i, side] - 1.0, 0.0), 75.0, 1.0)
                k = len(lateral)
                xy = driven.xy[i] + lateral[:, None] * direction
                w = rng.uniform(3.0, 5.5, 2)
                sw = rng.uniform(1.5, 3.0)
                stubs.append(Stations(
                    xy=xy, z=np.full(k, driven.z[i]), slope=np.zeros(k),
                    tangent=np.tile(direction, (k, 1)),
                    normal=np.tile([-direction[1], direction[0]], (k, 1)),
                    width=np.tile(w, (k, 1)), sidewalk=np.full((k, 2), sw),
                    curb=np.full((k, 2), driven.curb[i, side]), terrain=np.full((k, 2), 0.3),
                    driven=np.zeros(k, bool)))
                roots.append((i, side, float(w.max()) + sw))
        i += int(rng.uniform(*params.side_street_spacing))
    return stubs, roots


def _runs(values: np.ndarray, mask: np.ndarray):
    """Maximal runs [start, stop) of equal ``values`` where ``mask`` holds."""
    out = []
    start = None
    for i in range(len(values) + 1):
        good = i < len(values) and mask[i] and (start is None or values[i] == values[start])
        if good and start is None:
            start = i
        elif not good and start is not None:
            out.append((start, i))
            start = i if (i < len(values) and mask[i]) else None
    return out


class _Placer:
    """Places the objects of one side of a run of fresh stations."""

    def __init__(self, stations: Stations, ground: HeightField, rng, boxes, cylinders, ellipsoids):
        self.st = stations
        self.ground = ground
        self.rng = rng
        self.boxes, self.cyl, self.ell = boxes, cylinders, ellipsoids

    # geometry helpers -------------------------------------------------------------------------------------
    def _frame(self, dr: Stations, i: int, side: int):
        sign = 1.0 if side == 0 else -1.0
        return dr.xy[i], dr.tangent[i], sign * dr.normal[i]

    @staticmethod
    def _footprint(center, half, yaw, step=1.0):
        c, s = np.cos(yaw), np.sin(yaw)
        ex = np.arange(-half[0], half[0] + 1e-9, step)
        if ex[-1] < half[0]:
            ex = np.append(ex, half[0])
        ey = np.arange(-half[1], half[1] + 1e-9, step)
        if ey[-1] < half[1]:
            ey = np.append(ey, half[1])
        pts = np.concatenate([
            np.stack([ex, np.full_like(ex, -half[1])], 1), np.stack([ex, np.full_like(ex, half[1])], 1),
            np.stack([np.full_like(ey, -half[0]), ey], 1), np.stack([np.full_like(ey, half[0]), ey], 1)])
        R = np.array([[c, -s], [s, c]])
        return pts @ R.T + center[:2]

    def _clear(self, pts, **kw) -> bool:
        return not self.st.inside(pts, **kw).any()

    # object kinds -----------------------------------------------------------------------------------------
    def building(self, dr, i0, length, side, offset, height, depth) -> bool:
        for attempt in range(2):
            L = length / (2 ** attempt)
            ic = min(len(dr) - 1, int(i0 + L / 2))
            p, t, n = self._frame(dr, ic, side)
            yaw = float(np.arctan2(t[1], t[0]))
            center = p + n * (dr.width[ic, side] + dr.sidewalk[ic, side] + 0.4 + offset + depth / 2)
            half = np.array([L / 2, depth / 2])
            fp = self._footprint(center, half, yaw)
            if not self._clear(fp, sidewalk=True, margin=0.3):
                continue
            g = self.ground.height(fp)
            z0, z1 = g.min() - 0.5, g.max() + height
            self.boxes.add((center[0], center[1], (z0 + z1) / 2), (L / 2, depth / 2, (z1 - z0) / 2), yaw, BUILDING)
            if height > 8 and self.rng.random() < 0.3:  # set-back upper storey
                top = self.rng.uniform(2.5, 6.0)
                back = self.rng.uniform(1.0, 3.0)
                c2 = center + n * back / 2
                self.boxes.add((c2[0], c2[1], z1 + top / 2), (L / 2 - 0.5, depth / 2 - back / 2, top / 2), yaw,
                               BUILDING)
            return True
        return False

    def tree(self, xy, big=False) -> None:
        rng = self.rng
        g = float(self.ground.height(np.asarray(xy)[None])[0])
        rxy = rng.uniform(3.0, 5.0) if big else rng.uniform(2.0, 4.0)
        rz = rxy * rng.uniform(0.8, 1.3)
        trunk_h = rng.uniform(2.0, 4.0)
        cz = g + trunk_h + 0.85 * rz
        self.cyl.add((xy[0], xy[1], g - 0.2), (rng.uniform(0.12, 0.3),) * 2 + (cz - g + 0.2,), 0.0, TRUNK)
        self.ell.add((xy[0], xy[1], cz), (rxy, rxy * rng.uniform(0.85, 1.15), rz), 0.0, VEGETATION,
                     porous=0.08, soft=0.5)

    def pole(self, xy, toward) -> None:
        rng = self.rng
        g = float(self.ground.height(np.asarray(xy)[None])[0])
        h = rng.uniform(6.0, 9.0)
        self.cyl.add((xy[0], xy[1], g - 0.2), (0.09, 0.09, h + 0.2), 0.0, POLE)
        arm = xy + toward * 0.8
        self.boxes.add((arm[0], arm[1], g + h - 0.1), (0.8, 0.06, 0.06), float(np.arctan2(toward[1], toward[0])),
                       POLE)
        if rng.random() < 0.3:  # a sign
            self.boxes.add((xy[0], xy[1], g + rng.uniform(2.2, 2.8)), (0.05, 0.35, 0.35),
                           float(np.arctan2(toward[1], toward[0])), POLE)

    def car(self, xy, yaw) -> bool:
        rng = self.rng
        L, W = rng.uniform(3.8, 4.9), rng.uniform(1.7, 1.9)
        fp = self._footprint(xy, np.array([L / 2, W / 2]), yaw)
        if not self._clear(fp, sidewalk=False, lane=2.6):
            return False
        g = float(self.ground.height(np.asarray(xy)[None])[0])
        body_top = rng.uniform(0.9, 1.05)
        self.boxes.add((xy[0], xy[1], g + (0.25 + body_top) / 2), (L / 2, W / 2, (body_top - 0.25) / 2), yaw, CAR)
        cab = rng.uniform(0.4, 0.55)
        shift = np.array([np.cos(yaw), np.sin(yaw)]) * rng.uniform(-0.3, 0.1) * L
        self.boxes.add((xy[0] + shift[0], xy[1] + shift[1], g + body_top + cab / 2),
                       (L * 0.28, W / 2 - 0.1, cab / 2), yaw, CAR)
        return True

    def barrier(self, dr, i, side, offset, kind) -> None:
        """A 4 m piece of fence or hedge along the property line."""
        rng = self.rng
        ic = min(len(dr) - 1, i + 2)
        p, t, n = self._frame(dr, ic, side)
        lateral = dr.width[ic, side] + dr.sidewalk[ic, side] + offset
        thick = 0.03 if kind == 'fence' else rng.uniform(0.35, 0.6)
        center = p + n * (lateral + thick)
        yaw = float(np.arctan2(t[1], t[0]))
        fp = self._footprint(center, np.array([2.0, thick]), yaw)
        if not self._clear(fp, sidewalk=True, margin=0.05):
            return
        g = float(self.ground.height(center[None])[0])
        h = rng.uniform(1.0, 1.8) if kind == 'fence' else rng.uniform(0.9, 2.2)
        if kind == 'fence':
            self.boxes.add((center[0], center[1], g + h / 2 - 0.1), (2.0, thick, h / 2 + 0.1), yaw, FENCE, porous=0.5)
        else:
            self.boxes.add((center[0], center[1], g + h / 2 - 0.1), (2.0, thick, h / 2 + 0.1), yaw, VEGETATION,
                           porous=0.05, soft=0.25)

    # one side of a run ------------------------------------------------------------------------------------
    def side(self, dr: Stations, start: int, stop: int, side: int, kind: str, stub_roots, reach: float) -> None:
        spec = SIDE_TYPES[kind]
        rng = self.rng
        # buildings
        if rng.random() < spec['building_p']:
            i = start + int(rng.uniform(0, 6))
            while i < stop - 4:
                L = min(rng.uniform(*spec['length']), stop - i)
                if L >= 6.0:
                    setback = rng.uniform(*spec['setback'])
                    height = rng.uniform(*spec['height'])
                    depth = rng.uniform(*spec['depth'])
                    setback = min(setback, reach - dr.width[i, side] - dr.sidewalk[i, side] - 3.0)
                    self.building(dr, i, L, side, max(setback, 0.0), height, depth)
                    if rng.random() < spec['back_p']:  # a second row behind it
                        self.building(dr, i, L * rng.uniform(0.6, 1.0), side,
                                      max(setback, 0.0) + depth + rng.uniform(3.0, 10.0),
                                      rng.uniform(*spec['height']), rng.uniform(*spec['depth']))
                i += int(np.ceil(L))
                if rng.random() < spec['gap_p']:
                    gap = int(rng.uniform(*spec['gap']))
                    if gap >= 6 and rng.random() < spec['back_p']:  # seen through the gap: a building behind
                        self.building(dr, i, gap + 4.0, side, rng.uniform(6.0, 15.0) + max(setback, 0.0),
                                      rng.uniform(*spec['height']), rng.uniform(*spec['depth']))
                    i += gap
        # fences / hedges along the property line, with driveway gaps
        barrier = 'hedge' if rng.random() < spec['hedge_p'] else ('fence' if rng.random() < spec['fence_p']
                                                                  else None)
        if barrier is not None:
            offset = rng.uniform(0.2, 1.0)
            for i in range(start, stop - 4, 4):
                if rng.random() > 0.12:
                    self.barrier(dr, i, side, offset, barrier)
        # street trees on the sidewalk (or just behind it when there is none)
        if rng.random() < spec['street_trees_p']:
            big = kind == 'avenue'
            i = start + rng.uniform(0, 5)
            while i < stop:
                k = int(i)
                p, _, n = self._frame(dr, k, side)
                sw = dr.sidewalk[k, side]
                lateral = dr.width[k, side] + (sw * 0.5 if sw >= 1.5 else sw + 1.0)
                xy = p + n * lateral
                if self._clear(xy[None], sidewalk=False, margin=0.6):
                    self.tree(xy, big)
                i += rng.uniform(*spec['tree_spacing'])
        # trees in gardens and green land: a Poisson pattern behind the sidewalk
        density = spec['garden_trees']
        if density > 0:
            area_len = stop - start
            count = rng.poisson(density * area_len * 10.0)
            for _ in range(count):
                k = int(rng.integers(start, stop))
                p, _, n = self._frame(dr, k, side)
                edge = dr.width[k, side] + dr.sidewalk[k, side]
                far = 12.0 if kind == 'residential' else reach - edge
                xy = p + n * (edge + rng.uniform(1.5, max(far, 2.0)))
                if self._clear(xy[None], sidewalk=True, margin=1.0):
                    self.tree(xy, big=rng.random() < 0.3)
        # poles at the curb
        i = start + rng.uniform(0, 10)
        while i < stop:
            k = int(i)
            p, _, n = self._frame(dr, k, side)
            xy = p + n * (dr.width[k, side] + 0.4)
            if self._clear(xy[None], sidewalk=False, margin=0.2):
                self.pole(xy, -n)
            i += rng.uniform(*spec['pole_spacing'])
        # parked cars along the road edge
        if rng.random() < spec['cars_p']:
            i = start + rng.uniform(0, 5)
            while i < stop - 3:
                k = int(i)
                w = dr.width[k, side]
                near_root = any(abs(k - r) < 12 and s == side for r, s, _ in stub_roots)
                if w >= 5.0 and not near_root and rng.random() < 0.75:
                    p, t, n = self._frame(dr, k, side)
                    self.car(p + n * (w - 1.15), float(np.arctan2(t[1], t[0])))
                i += rng.uniform(5.3, 8.0)
        # parking lots: rows of cars standing across, behind the sidewalk
        if kind == 'open' and rng.random() < 0.6:
            rows = int(rng.integers(2, 5))
            for r in range(rows):
                lat0 = 3.0 + r * 6.0  # 6 m per row: a car length plus half an aisle
                i = start + 3.0
                while i < stop - 3:
                    k = int(i)
                    p, t, n = self._frame(dr, k, side)
                    edge = dr.width[k, side] + dr.sidewalk[k, side]
                    if rng.random() < 0.6:
                        self.car(p + n * (edge + lat0 + 2.5), float(np.arctan2(n[1], n[0])))
                    i += 2.7
