"""Road network and ground height field of a synthetic world.

The road network is a set of *stations* (1 m apart along the driven path, plus straight stubs for side
streets), each with a position, a road height, a direction and per-side road, sidewalk and terrain parameters.
Where the drive comes back along a street it drove before, its stations inherit that street's parameters, so
the world stays one consistent world. The ground is a height field sampled on a 0.5 m grid in 64 m tiles,
computed on demand and cached: road (with a 1.5 % camber), sidewalks behind a curb, and terrain that starts at
curb height and rises or falls away from the road (smooth seeded noise).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

#: Ground labels (the object labels continue in :mod:`.scene`).
ROAD, SIDEWALK, TERRAIN = 0, 1, 2
CAMBER = 0.015
TILE_NODES = 128
RESOLUTION = 0.5


@dataclass
class Stations:
    """Road stations; per-side arrays are (S, 2) with column 0 = left, 1 = right of the station direction.

    Attributes:
        xy: (S, 2) positions; z: (S,) road height; slope: (S,) dz/ds along the direction.
        tangent, normal: (S, 2) horizontal unit direction and its left normal.
        width: road half-width per side [m]; sidewalk: sidewalk width [m]; curb: curb height [m];
        terrain: signed terrain amplitude [m] (height reached far from the road).
        driven: (S,) whether the station is on the driven path (False: side-street stub).
    """

    xy: np.ndarray
    z: np.ndarray
    slope: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray
    width: np.ndarray
    sidewalk: np.ndarray
    curb: np.ndarray
    terrain: np.ndarray
    driven: np.ndarray

    def __post_init__(self) -> None:
        self.tree = cKDTree(self.xy)

    def __len__(self) -> int:
        return len(self.xy)

    @staticmethod
    def concat(parts: list['Stations']) -> 'Stations':
        names = ('xy', 'z', 'slope', 'tangent', 'normal', 'width', 'sidewalk', 'curb', 'terrain', 'driven')
        return Stations(**{n: np.concatenate([getattr(p, n) for p in parts]) for n in names})

    def _pairs(self, q: np.ndarray, k: int):
        k = min(k, len(self))
        dist, idx = self.tree.query(q, k=k)
        if k == 1:
            dist, idx = dist[:, None], idx[:, None]
        d = q[:, None, :] - self.xy[idx]
        along = np.einsum('mkc,mkc->mk', d, self.tangent[idx])
        lateral = np.einsum('mkc,mkc->mk', d, self.normal[idx])
        side = (lateral < 0).astype(np.int64)
        near = np.abs(along) <= 0.6 + 0.03 * np.abs(lateral)
        return dist, idx, along, lateral, side, near

    def inside(self, q: np.ndarray, *, sidewalk: bool, margin: float = 0.0, lane: float | None = None,
               k: int = 32) -> np.ndarray:
        """Whether points lie on a road (``sidewalk``: or its sidewalks) of any station, widened by ``margin``.

        With ``lane`` set, driven stations only count a band of ``lane`` metres either side of the path (the
        driving lane), while stubs count their full road; used to keep parked cars off the lane.
        """
        q = np.atleast_2d(np.asarray(q, dtype=np.float64))
        if len(q) == 0:
            return np.zeros(0, dtype=bool)
        _, idx, _, lateral, side, near = self._pairs(q, k)
        reach = self.width[idx, side] + margin
        if sidewalk:
            reach = reach + self.sidewalk[idx, side]
        if lane is not None:
            reach = np.where(self.driven[idx], lane + margin, reach)
        return (near & (np.abs(lateral) <= reach)).any(axis=1)

    def classify(self, q: np.ndarray, noise) -> tuple[np.ndarray, np.ndarray]:
        """Ground label and height at points ``q`` (M, 2).

        Args:
            noise: callable (M, 2) -> (M,) smooth terrain noise in about [-1, 1].
        """
        dist, idx, along, lateral, side, near = self._pairs(q, 32)
        w = self.width[idx, side]
        sw = self.sidewalk[idx, side]
        absl = np.abs(lateral)
        zone = np.where(near & (absl <= w), 2, np.where(near & (absl <= w + sw), 1, 0))
        # best station per point: the highest zone, then the smallest |along|
        score = zone * 100.0 - np.abs(along)
        best = np.argmax(score, axis=1)
        rows = np.arange(len(q))
        j = idx[rows, best]
        z_zone = zone[rows, best]
        a = along[rows, best]
        s = side[rows, best]
        base = self.z[j] + a * self.slope[j]
        lab = np.full(len(q), TERRAIN, dtype=np.uint8)
        height = np.empty(len(q))
        road = z_zone == 2
        lab[road] = ROAD
        height[road] = base[road] - CAMBER * absl[rows, best][road]
        walk = z_zone == 1
        lab[walk] = SIDEWALK
        height[walk] = base[walk] + self.curb[j, s][walk]
        far = z_zone == 0
        if far.any():
            # terrain: from the nearest station (column 0 of the k-nearest query)
            jn = idx[far, 0]
            sn = side[far, 0]
            excess = np.abs(lateral[far, 0]) - self.width[jn, sn] - self.sidewalk[jn, sn]
            ramp = np.clip(excess / 15.0, 0.0, 1.0)
            ramp = ramp * ramp * (3 - 2 * ramp)
            start = self.z[jn] + along[far, 0] * self.slope[jn] + self.curb[jn, sn]
            amp = self.terrain[jn, sn]
            nz = noise(q[far])
            height[far] = start + ramp * amp * (0.6 + 0.4 * nz) + 0.04 * np.sin(q[far, 0] * 1.3) * np.cos(
                q[far, 1] * 1.7)
        return lab, height


class TerrainNoise:
    """A smooth, seeded 2D function in about [-1, 1]: a sum of six plane waves of 25-150 m wavelength."""

    def __init__(self, rng: np.random.Generator):
        n = 6
        lam = rng.uniform(25.0, 150.0, n)
        ang = rng.uniform(0, 2 * np.pi, n)
        self.k = np.stack([np.cos(ang), np.sin(ang)], axis=1) * (2 * np.pi / lam)[:, None]
        self.phase = rng.uniform(0, 2 * np.pi, n)
        self.amp = rng.uniform(0.5, 1.0, n)
        self.amp /= self.amp.sum() / 1.6

    def __call__(self, q: np.ndarray) -> np.ndarray:
        return np.clip((np.sin(q @ self.k.T + self.phase) * self.amp).sum(axis=1), -1.0, 1.0)


class HeightField:
    """Ground height and label on a node grid of :data:`RESOLUTION` metres, in lazily computed tiles."""

    def __init__(self, stations: Stations, noise: TerrainNoise):
        self.stations = stations
        self.noise = noise
        self.tiles: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self.tile_size = TILE_NODES * RESOLUTION

    def _tile(self, key: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
        tile = self.tiles.get(key)
        if tile is None:
            ix, iy = key
            k = np.arange(TILE_NODES + 1) * RESOLUTION
            gx, gy = np.meshgrid(ix * self.tile_size + k, iy * self.tile_size + k)
            q = np.stack([gx.ravel(), gy.ravel()], axis=1)
            lab, h = self.stations.classify(q, self.noise)
            shape = (TILE_NODES + 1, TILE_NODES + 1)
            tile = (h.reshape(shape).astype(np.float64), lab.reshape(shape))
            self.tiles[key] = tile
        return tile

    def patch(self, xmin: float, ymin: float, xmax: float, ymax: float):
        """Node grid covering the box: (heights (ny, nx), labels, x0, y0) with x0, y0 the first node."""
        t0x, t0y = int(np.floor(xmin / self.tile_size)), int(np.floor(ymin / self.tile_size))
        t1x, t1y = int(np.floor(xmax / self.tile_size)), int(np.floor(ymax / self.tile_size))
        nx, ny = (t1x - t0x + 1) * TILE_NODES + 1, (t1y - t0y + 1) * TILE_NODES + 1
        H = np.empty((ny, nx))
        L = np.empty((ny, nx), dtype=np.uint8)
        for ty in range(t0y, t1y + 1):
            for tx in range(t0x, t1x + 1):
                h, lab = self._tile((tx, ty))
                oy, ox = (ty - t0y) * TILE_NODES, (tx - t0x) * TILE_NODES
                H[oy:oy + TILE_NODES + 1, ox:ox + TILE_NODES + 1] = h
                L[oy:oy + TILE_NODES + 1, ox:ox + TILE_NODES + 1] = lab
        return H, L, t0x * self.tile_size, t0y * self.tile_size

    def height(self, q: np.ndarray) -> np.ndarray:
        """Bilinear ground height at points (M, 2)."""
        q = np.atleast_2d(q)
        lo, hi = q.min(axis=0), q.max(axis=0)
        H, _, x0, y0 = self.patch(lo[0], lo[1], hi[0], hi[1])
        return bilinear(H, x0, y0, q[:, 0], q[:, 1])


def bilinear(H: np.ndarray, x0: float, y0: float, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Bilinear interpolation of a node grid with first node (x0, y0) and spacing :data:`RESOLUTION`."""
    ny, nx = H.shape
    fx = np.clip((x - x0) * (1.0 / RESOLUTION), 0, nx - 1.001)
    fy = np.clip((y - y0) * (1.0 / RESOLUTION), 0, ny - 1.001)
    ix, iy = fx.astype(np.int64), fy.astype(np.int64)
    fx -= ix
    fy -= iy
    flat = H.ravel()
    i = iy * nx + ix
    h0 = flat[i]
    h0 += (flat[i + 1] - h0) * fx
    h1 = flat[i + nx]
    h1 += (flat[i + nx + 1] - h1) * fx
    h0 += (h1 - h0) * fy
    return h0


def nearest_label(L: np.ndarray, x0: float, y0: float, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Label of the nearest node."""
    ix = np.clip(np.rint((x - x0) / RESOLUTION).astype(np.int64), 0, L.shape[1] - 1)
    iy = np.clip(np.rint((y - y0) / RESOLUTION).astype(np.int64), 0, L.shape[0] - 1)
    return L[iy, ix]
