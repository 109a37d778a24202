"""Analytic primitives of a street scene (boxes, vertical cylinders, ellipsoids) and their labels."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from gdm_ros.datasets.synth.ground import ROAD, SIDEWALK, TERRAIN

BUILDING, VEGETATION, TRUNK, POLE, CAR, FENCE = 3, 4, 5, 6, 7, 8
LABEL_NAMES = ('road', 'sidewalk', 'terrain', 'building', 'vegetation', 'trunk', 'pole', 'car', 'fence')
#: Label groups used by the statistics.
LABEL_GROUPS = {'ground': (ROAD, SIDEWALK, TERRAIN), 'facades': (BUILDING,),
                'vegetation': (VEGETATION, TRUNK), 'objects': (POLE, CAR, FENCE)}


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


class PrimitiveBuilder:
    """Collects primitives of one kind row by row, then freezes them into :class:`Primitives`."""

    def __init__(self, kind: str):
        self.kind = kind
        self.rows: list[tuple] = []

    def add(self, center, size, yaw: float = 0.0, label: int = BUILDING, porous: float = 0.0,
            soft: float = 0.0) -> None:
        """Add one primitive (see :class:`Primitives` for the meaning of ``center`` and ``size``)."""
        self.rows.append((tuple(center), tuple(size), yaw, label, porous, soft))

    def build(self) -> Primitives:
        """The collected rows as :class:`Primitives`."""
        if not self.rows:
            z3 = np.zeros((0, 3))
            z = np.zeros(0)
            return Primitives(z3, z3, z, z.astype(np.uint8), z, z, self.kind)
        c, s, y, lab, p, soft = zip(*self.rows)
        return Primitives(np.array(c, float), np.array(s, float), np.array(y, float),
                          np.array(lab, np.uint8), np.array(p, float), np.array(soft, float), self.kind)
