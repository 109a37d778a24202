"""Procedural street scene of analytic primitives along a drive.

The street is cut into segments of 60-250 m. Each segment draws a road half-width per side (3-15 m, varying
smoothly along the segment and blended over 15 m between segments) and a *side type* per side, which decides
what stands there (:data:`SIDE_TYPES`): continuous urban facades, residential houses with gardens, hedges and
fences, tree-lined avenues, open areas (parking lots and squares) and green land with scattered trees on
rising or falling terrain. Side streets leave the road every 80-300 m. What stands beside the road is placed
by :mod:`.placer` from :mod:`.primitives` (boxes, vertical cylinders, ellipsoids). Everything is a pure function
of the drive and :class:`SceneParams`.

With a style mix (``SceneParams.styles``, :mod:`.styles`) the drive is cut into stretches of 300-900 m, each of
one style drawn from the mix by a random stream of its own, and the segments of a stretch draw their widths and
side types from that style's table. Without one the street is the single style made of SceneParams' own fields,
which is today's street draw for draw.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from gdm_ros.datasets.synth.ground import HeightField, Stations, TerrainNoise
from gdm_ros.datasets.synth.placer import SIDE_TYPES, Placer
from gdm_ros.datasets.synth.primitives import LABEL_NAMES, PrimitiveBuilder, Primitives
from gdm_ros.datasets.synth.styles import ONE_SIDED_TYPES, STRETCH_LENGTH, StreetStyle
from gdm_ros.stage1.paths import resample_path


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
        styles: ((StreetStyle, weight), ...) drawn per stretch; empty: one style made of the fields above.
    """

    seed: int = 0
    segment_length: tuple[float, float] = (60.0, 250.0)
    side_weights: dict = field(default_factory=lambda: {'urban': 0.43, 'residential': 0.27, 'avenue': 0.23,
                                                        'open': 0.03, 'green': 0.04})
    road_classes: tuple = ((3.0, 4.5), (4.5, 7.0), (7.0, 11.0), (10.0, 15.0))
    road_class_weights: tuple = (0.25, 0.45, 0.22, 0.08)
    side_street_spacing: tuple[float, float] = (80.0, 300.0)
    reach: float = 48.0
    lead: float = 80.0
    styles: tuple = ()

    def style_mix(self) -> tuple[list[StreetStyle], np.ndarray]:
        """The styles and their normalised weights."""
        if not self.styles:
            own = StreetStyle('params', side_weights=self.side_weights, road_classes=self.road_classes,
                              road_class_weights=self.road_class_weights, segment_length=self.segment_length,
                              side_street_spacing=self.side_street_spacing)
            return [own], np.ones(1)
        styles = [st for st, _ in self.styles]
        w = np.array([float(wt) for _, wt in self.styles])
        return styles, w / w.sum()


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
    style_of: np.ndarray | None = None  # (S_driven,) index into style_names
    style_names: tuple = ()

    def stretch_table(self) -> list[dict]:
        """The stretches of the drive (the straight leads left out): arc-length interval [m], style and the side
        types that occur in it."""
        if self.style_of is None:
            return []
        on = np.flatnonzero((self.driven_s >= 0.0) & (self.driven_s <= self.driven_s[-1] - self.params.lead))
        if len(on) == 0:
            return []
        style_of, s, sides = self.style_of[on], self.driven_s[on], self.side_types[on]
        cut = np.flatnonzero(np.diff(style_of)) + 1
        starts, stops = np.concatenate([[0], cut]), np.concatenate([cut, [len(on)]])
        return [{'s_start': round(float(s[a]), 1), 's_end': round(float(s[b - 1]), 1),
                 'style': self.style_names[int(style_of[a])],
                 'sides': [list(SIDE_TYPES)[int(t)] for t in np.unique(sides[a:b])]}
                for a, b in zip(starts, stops)]

    def counts(self) -> dict[str, int]:
        """Number of primitives per label name."""
        out: dict[str, int] = {}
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
    styles, style_w = params.style_mix()
    stretch = _stretches(n, styles, style_w, types, np.random.default_rng([params.seed, 25]))
    side_type, width, sidewalk, curb, terrain, median = _segments(path.s, master, rng, styles, stretch, types)
    _inherit(master, xy, tangent, normal, side_type, width, sidewalk, curb, terrain)
    driven = Stations(xy, z, slope, tangent, normal, width, sidewalk, curb, terrain, np.ones(n, bool))
    style_of = stretch[0]
    stubs, stub_roots = _side_streets(driven, master, side_type, rng, styles, style_of, types)
    stations = Stations.concat([driven] + stubs) if stubs else driven
    ground = HeightField(stations, TerrainNoise(rng))
    boxes, cylinders, ellipsoids = PrimitiveBuilder('box'), PrimitiveBuilder('cyl'), PrimitiveBuilder('ell')
    placer = Placer(stations, ground, rng, boxes, cylinders, ellipsoids)
    fresh = master == np.arange(n)
    for side in (0, 1):
        for start, stop in _runs(side_type[:, side] + len(types) * style_of, fresh):
            placer.side(driven, start, stop, side, types[side_type[start, side]], stub_roots, params.reach,
                        styles[style_of[start]])
    for stub, (root, side, _) in zip(stubs, stub_roots):
        placer.side_street(stub, types[side_type[root, side]], params.reach, styles[style_of[root]])
    for start, stop in _runs((median[:, 1] > 0).astype(np.int64), fresh & (median[:, 1] > 0)):
        placer.median(driven, start, stop, median[:, 0], median[:, 1])
    return Scene(stations, ground, boxes.build(), cylinders.build(), ellipsoids.build(), side_type,
                 path.s, params, style_of, tuple(st.name for st in styles))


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


def _stretches(n: int, styles: list[StreetStyle], weights: np.ndarray, types: list[str],
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per driven station: its style index, the side made one-sided (-1: none) and that side's type index.

    Each stretch draws a style other than the previous stretch's from the mix.
    """
    style_of = np.zeros(n, dtype=np.int64)
    one_side = np.full(n, -1, dtype=np.int64)
    one_type = np.zeros(n, dtype=np.int64)
    if len(styles) == 1 and styles[0].one_sided <= 0:
        return style_of, one_side, one_type
    start, k = 0, -1
    while start < n:
        stop = min(n, start + int(rng.uniform(*STRETCH_LENGTH)))
        p = weights.copy()
        if len(styles) > 1 and k >= 0:  # a new stretch is a new style: a drive of a few stretches sees most
            p[k] = 0.0
        k = int(rng.choice(len(styles), p=p / p.sum()))
        style_of[start:stop] = k
        style = styles[k]
        if style.one_sided_types and rng.random() < style.one_sided:
            one_side[start:stop] = int(rng.integers(2))
            one_type[start:stop] = types.index(style.one_sided_types[int(rng.integers(len(style.one_sided_types)))])
        start = stop
    return style_of, one_side, one_type


def _segments(s, master, rng, styles: list[StreetStyle], stretch, types):
    """Per-station road parameters, one segment after the other, each drawn from the style of its first
    station; returns them and the median's (inner offset, width) per station (zero width: none)."""
    n = len(s)
    side_type = np.zeros((n, 2), dtype=np.int64)
    width = np.zeros((n, 2))
    sidewalk = np.zeros((n, 2))
    curb = np.zeros((n, 2))
    terrain = np.zeros((n, 2))
    median = np.zeros((n, 2))
    style_of, one_side, one_type = stretch
    weights = []
    for style in styles:
        w = np.array([style.side_weights.get(t, 0.0) for t in types], float)
        weights.append(w / w.sum())
    start = 0
    while start < n:
        style = styles[style_of[start]]
        length = int(rng.uniform(*style.segment_length))
        stop = min(n, start + length)
        cls = rng.choice(len(style.road_classes), p=np.asarray(style.road_class_weights) / sum(
            style.road_class_weights))
        lo, hi = style.road_classes[cls]
        base = rng.uniform(lo, hi)
        ss = s[start:stop]
        wlo, whi = style.width_clip
        for side in (0, 1):
            t = int(rng.choice(len(types), p=weights[style_of[start]]))
            if one_side[start] == side:
                t = int(one_type[start])
            spec = style.spec(SIDE_TYPES[types[t]])
            side_type[start:stop, side] = t
            w0 = np.clip(base * rng.uniform(0.75, 1.3), wlo, whi)
            lam, phase = rng.uniform(40, 120), rng.uniform(0, 2 * np.pi)
            width[start:stop, side] = np.clip(w0 * (1 + 0.12 * np.sin(2 * np.pi * ss / lam + phase)), wlo, whi)
            if side == 0 and style.median is not None:
                mw = rng.uniform(*style.median)
                median[start:stop] = (w0, mw)
                width[start:stop, 0] = w0 + mw + rng.uniform(*style.opposite)
            sidewalk[start:stop, side] = rng.uniform(*spec['sidewalk'])
            curb[start:stop, side] = rng.uniform(*spec['curb']) if sidewalk[start, side] > 0.5 else 0.0
            amplitude = rng.uniform(*spec['terrain'])
            sign = rng.choice([-1.0, 1.0, 1.0])
            if style.hillside:
                sign = 1.0 if side == 0 else -1.0
            terrain[start:stop, side] = amplitude * spec.get('terrain_sign', sign)
        start = stop
    for arr in (width, sidewalk, terrain):  # blend segment changes over 15 m
        for side in (0, 1):
            arr[:, side] = _smooth(arr[:, side], 15)
    return side_type, width, sidewalk, curb, terrain, median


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


def _side_streets(driven: Stations, master, side_type, rng, styles: list[StreetStyle], style_of, types):
    """Straight side-street stubs leaving the driven road (none from a one-sided side or a style without
    them), and their roots (station, side, half-width of the stub's road and sidewalk)."""
    stubs, roots = [], []
    n = len(driven)
    spacing = styles[style_of[0]].side_street_spacing
    i = int(rng.uniform(*spacing) / 2) if spacing is not None else 50
    curvature = np.abs(np.gradient(np.unwrap(np.arctan2(driven.tangent[:, 1], driven.tangent[:, 0]))))
    while i < n - 10:
        spacing = styles[style_of[i]].side_street_spacing
        if spacing is None:
            i += 50
            continue
        ok = (master[max(0, i - 15):i + 15] == np.arange(max(0, i - 15), min(n, i + 15))).all()
        if ok and curvature[max(0, i - 10):i + 10].max() < 0.03:
            sides = [0, 1] if rng.random() < 0.3 else [int(rng.integers(2))]
            for side in sides:
                if types[side_type[i, side]] in ONE_SIDED_TYPES:
                    continue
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
        i += int(rng.uniform(*spacing))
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
