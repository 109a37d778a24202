"""What stands beside the road: the side types of a street and the placer that puts their objects there.

Each side of a street segment has a *side type* (:data:`SIDE_TYPES`). The placer lays out, per side and run of
fresh stations: a near-continuous row of facades (with a second, often taller row behind), hedges or fences on
the property line, street trees at the curb whose crowns reach over the sidewalk and the parked cars, trees in
gardens and green land, lamp posts, parked cars, and rows of cars on parking lots. Nothing is placed on a road
or sidewalk of any part of the network.

The proportions are set so that an accumulated block map matches a real tree-lined street (DESIGN.md, realism
check: about half of the points more than 3 m above the road, a quarter within 0.5 m of it): what rises above
3 m in a real street is mostly facades and crowns, and what a facade row hides is ground the sensors never see.
"""
from __future__ import annotations

import numpy as np

from gdm_ros.datasets.synth.ground import TERRAIN, HeightField, Stations
from gdm_ros.datasets.synth.primitives import BUILDING, CAR, FENCE, POLE, TRUNK, VEGETATION, PrimitiveBuilder
from gdm_ros.datasets.synth.styles import StreetStyle

#: Probability that a ray passes through a crown: foliage lets a good share of LiDAR rays through to the
#: facades behind it (with 0.08 the street trees hid most of the upper facades from the pushbroom scanner).
CROWN_POROSITY = 0.35

#: What stands on each side type. Ranges are uniform draws; ``*_p`` are probabilities; lengths in metres.
#: ``crown``: street-tree crown radius range; ``trunk``: street-tree trunk height range (clearance over cars).
SIDE_TYPES: dict[str, dict] = {
    'urban': dict(sidewalk=(2.0, 5.0), curb=(0.10, 0.16), terrain=(0.0, 0.3), building_p=1.0,
                  setback=(0.0, 1.0), height=(16.0, 35.0), length=(10.0, 40.0), depth=(12.0, 20.0),
                  gap_p=0.06, gap=(2.0, 6.0), back_p=0.8, street_trees_p=0.8, tree_spacing=(7.0, 11.0),
                  crown=(3.0, 5.0), trunk=(3.0, 4.5), garden_trees=0.0, hedge_p=0.1, fence_p=0.0, cars_p=0.7,
                  pole_spacing=(18.0, 28.0)),
    'residential': dict(sidewalk=(1.5, 3.0), curb=(0.10, 0.15), terrain=(0.2, 1.2), building_p=1.0,
                        setback=(0.5, 3.0), height=(10.0, 20.0), length=(8.0, 18.0), depth=(8.0, 14.0),
                        gap_p=0.3, gap=(2.0, 6.0), back_p=0.5, street_trees_p=0.9, tree_spacing=(7.0, 11.0),
                        crown=(3.0, 5.0), trunk=(3.0, 4.5), garden_trees=0.06, hedge_p=0.6, fence_p=0.3,
                        cars_p=0.5, pole_spacing=(22.0, 35.0)),
    'avenue': dict(sidewalk=(3.0, 6.0), curb=(0.12, 0.16), terrain=(0.0, 0.3), building_p=1.0,
                   setback=(0.3, 2.5), height=(18.0, 35.0), length=(15.0, 40.0), depth=(12.0, 20.0),
                   gap_p=0.15, gap=(3.0, 8.0), back_p=0.7, street_trees_p=1.0, tree_spacing=(8.0, 11.0),
                   crown=(4.0, 6.0), trunk=(3.5, 5.0), garden_trees=0.0, hedge_p=0.25, fence_p=0.0, cars_p=0.6,
                   pole_spacing=(18.0, 28.0)),
    'open': dict(sidewalk=(2.0, 4.0), curb=(0.10, 0.15), terrain=(0.0, 0.1), building_p=0.9,
                 setback=(5.0, 15.0), height=(8.0, 22.0), length=(20.0, 50.0), depth=(15.0, 30.0),
                 gap_p=0.4, gap=(8.0, 20.0), back_p=0.3, street_trees_p=0.8, tree_spacing=(7.0, 11.0),
                 crown=(3.0, 5.0), trunk=(3.0, 4.5), garden_trees=0.0, hedge_p=0.3, fence_p=0.1, cars_p=0.2,
                 pole_spacing=(18.0, 26.0)),
    'green': dict(sidewalk=(0.0, 2.0), curb=(0.0, 0.12), terrain=(0.5, 2.5), building_p=0.5,
                  setback=(8.0, 20.0), height=(5.0, 12.0), length=(8.0, 15.0), depth=(8.0, 12.0),
                  gap_p=0.8, gap=(10.0, 30.0), back_p=0.1, street_trees_p=0.8, tree_spacing=(6.0, 10.0),
                  crown=(3.0, 5.5), trunk=(2.0, 4.0), garden_trees=0.08, hedge_p=0.4, fence_p=0.2, cars_p=0.1,
                  pole_spacing=(30.0, 45.0)),
    # one-sided streets (styles): nothing taller than a lamp post stands on such a side, whatever the style
    'river': dict(one_sided=True, sidewalk=(2.0, 4.0), curb=(0.10, 0.15), terrain=(2.0, 4.0), terrain_sign=-1.0,
                  building_p=0.0, setback=(0.0, 1.0), height=(0.0, 0.0), length=(10.0, 40.0), depth=(8.0, 12.0),
                  gap_p=0.0, gap=(2.0, 6.0), back_p=0.0, street_trees_p=0.0, tree_spacing=(7.0, 11.0),
                  crown=(3.0, 5.0), trunk=(3.0, 4.5), garden_trees=0.0, hedge_p=0.0, fence_p=0.9, cars_p=0.3,
                  pole_spacing=(25.0, 35.0)),
    'park': dict(one_sided=True, sidewalk=(1.5, 3.0), curb=(0.10, 0.15), terrain=(0.2, 1.0), building_p=0.0,
                 setback=(0.0, 1.0), height=(0.0, 0.0), length=(10.0, 40.0), depth=(8.0, 12.0),
                 gap_p=0.0, gap=(2.0, 6.0), back_p=0.0, street_trees_p=0.0, tree_spacing=(7.0, 11.0),
                 crown=(3.0, 5.0), trunk=(3.0, 4.5), garden_trees=0.0, hedge_p=0.5, fence_p=0.3, cars_p=0.2,
                 pole_spacing=(25.0, 40.0)),
    'rail': dict(one_sided=True, sidewalk=(0.0, 1.5), curb=(0.0, 0.12), terrain=(0.0, 0.4), building_p=0.0,
                 setback=(0.0, 1.0), height=(0.0, 0.0), length=(10.0, 40.0), depth=(8.0, 12.0),
                 gap_p=0.0, gap=(2.0, 6.0), back_p=0.0, street_trees_p=0.0, tree_spacing=(7.0, 11.0),
                 crown=(3.0, 5.0), trunk=(3.0, 4.5), garden_trees=0.0, hedge_p=0.0, fence_p=1.0, cars_p=0.0,
                 pole_spacing=(40.0, 60.0)),
}


class Placer:
    """Places the objects of one side of a run of fresh stations.

    Args:
        stations: every station of the road network (objects keep off all of them).
        ground: the ground height field (objects stand on it).
        rng: the scene's random stream (draw order is part of the scene's definition).
        boxes, cylinders, ellipsoids: where the primitives go.
    """

    def __init__(self, stations: Stations, ground: HeightField, rng: np.random.Generator,
                 boxes: PrimitiveBuilder, cylinders: PrimitiveBuilder, ellipsoids: PrimitiveBuilder):
        self.st = stations
        self.ground = ground
        self.rng = rng
        self.boxes, self.cyl, self.ell = boxes, cylinders, ellipsoids

    # geometry helpers -------------------------------------------------------------------------------------
    @staticmethod
    def _frame(dr: Stations, i: int, side: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        sign = 1.0 if side == 0 else -1.0
        return dr.xy[i], dr.tangent[i], sign * dr.normal[i]

    @staticmethod
    def _footprint(center: np.ndarray, half: np.ndarray, yaw: float, step: float = 1.0) -> np.ndarray:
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

    def _clear(self, pts: np.ndarray, **kw) -> bool:
        return not self.st.inside(pts, **kw).any()

    def _height(self, xy: np.ndarray) -> float:
        return float(self.ground.height(np.asarray(xy)[None])[0])

    # object kinds -----------------------------------------------------------------------------------------
    def building(self, dr: Stations, i0: int, length: float, side: int, offset: float, height: float,
                 depth: float) -> bool:
        """A box building of ``length`` along the street from station ``i0``, ``offset`` behind the sidewalk.

        Where the full box would touch a road (curves, side streets, the next street of a block), shorter and
        then shallower boxes are tried, so that a facade row stays continuous; False when none fits.
        """
        for L, D in ((length, depth), (length / 2, depth), (length / 2, depth / 2), (length / 4, depth / 2)):
            if L < 4.0:
                break
            ic = min(len(dr) - 1, int(i0 + L / 2))
            p, t, n = self._frame(dr, ic, side)
            yaw = float(np.arctan2(t[1], t[0]))
            center = p + n * (dr.width[ic, side] + dr.sidewalk[ic, side] + 0.4 + offset + D / 2)
            fp = self._footprint(center, np.array([L / 2, D / 2]), yaw)
            if not self._clear(fp, sidewalk=True, margin=0.3):
                continue
            g = self.ground.height(fp)
            z0, z1 = g.min() - 0.5, g.max() + height
            self.boxes.add((center[0], center[1], (z0 + z1) / 2), (L / 2, D / 2, (z1 - z0) / 2), yaw, BUILDING)
            if height > 8 and self.rng.random() < 0.3:  # set-back upper storey
                top = self.rng.uniform(2.5, 6.0)
                back = self.rng.uniform(1.0, 3.0)
                c2 = center + n * back / 2
                self.boxes.add((c2[0], c2[1], z1 + top / 2), (L / 2 - 0.5, D / 2 - back / 2, top / 2), yaw,
                               BUILDING)
            return True
        return False

    def tree(self, xy: np.ndarray, crown: tuple[float, float], trunk: tuple[float, float]) -> None:
        """A trunk cylinder and a crown ellipsoid (radius drawn from ``crown``, bottom about at ``trunk``)."""
        rng = self.rng
        g = self._height(xy)
        rxy = rng.uniform(*crown)
        rz = rxy * rng.uniform(0.8, 1.3)
        trunk_h = rng.uniform(*trunk)
        cz = g + trunk_h + 0.85 * rz
        self.cyl.add((xy[0], xy[1], g - 0.2), (rng.uniform(0.12, 0.3),) * 2 + (cz - g + 0.2,), 0.0, TRUNK)
        self.ell.add((xy[0], xy[1], cz), (rxy, rxy * rng.uniform(0.85, 1.15), rz), 0.0, VEGETATION,
                     porous=CROWN_POROSITY, soft=0.5)

    def pole(self, xy: np.ndarray, toward: np.ndarray) -> None:
        """A lamp post with its arm over the road (``toward``), sometimes with a sign."""
        rng = self.rng
        g = self._height(xy)
        h = rng.uniform(7.0, 10.0)
        self.cyl.add((xy[0], xy[1], g - 0.2), (0.09, 0.09, h + 0.2), 0.0, POLE)
        arm = xy + toward * 1.0
        yaw = float(np.arctan2(toward[1], toward[0]))
        self.boxes.add((arm[0], arm[1], g + h - 0.1), (1.0, 0.06, 0.06), yaw, POLE)
        self.boxes.add((arm[0] + toward[0], arm[1] + toward[1], g + h - 0.3), (0.3, 0.15, 0.12), yaw, POLE)  # lamp
        if rng.random() < 0.3:  # a sign
            self.boxes.add((xy[0], xy[1], g + rng.uniform(2.2, 2.8)), (0.05, 0.35, 0.35), yaw, POLE)

    def car(self, xy: np.ndarray, yaw: float) -> bool:
        """A parked car (body + cabin) unless it would touch the driving lane or a road of the network."""
        rng = self.rng
        L, W = rng.uniform(3.8, 4.9), rng.uniform(1.7, 1.9)
        fp = self._footprint(xy, np.array([L / 2, W / 2]), yaw)
        if not self._clear(fp, sidewalk=False, lane=2.6):
            return False
        g = self._height(xy)
        body_top = rng.uniform(0.9, 1.05)
        self.boxes.add((xy[0], xy[1], g + (0.25 + body_top) / 2), (L / 2, W / 2, (body_top - 0.25) / 2), yaw, CAR)
        cab = rng.uniform(0.4, 0.55)
        shift = np.array([np.cos(yaw), np.sin(yaw)]) * rng.uniform(-0.3, 0.1) * L
        self.boxes.add((xy[0] + shift[0], xy[1] + shift[1], g + body_top + cab / 2),
                       (L * 0.28, W / 2 - 0.1, cab / 2), yaw, CAR)
        return True

    def barrier(self, dr: Stations, i: int, side: int, offset: float, kind: str) -> None:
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
        g = self._height(center)
        h = rng.uniform(1.0, 1.8) if kind == 'fence' else rng.uniform(0.9, 2.2)
        if kind == 'fence':
            self.boxes.add((center[0], center[1], g + h / 2 - 0.1), (2.0, thick, h / 2 + 0.1), yaw, FENCE, porous=0.5)
        else:
            self.boxes.add((center[0], center[1], g + h / 2 - 0.1), (2.0, thick, h / 2 + 0.1), yaw, VEGETATION,
                           porous=0.05, soft=0.25)

    # one side of a run ------------------------------------------------------------------------------------
    def side(self, dr: Stations, start: int, stop: int, side: int, kind: str, stub_roots: list, reach: float,
             style: StreetStyle | None = None) -> None:
        """Everything that stands on one side (0 left, 1 right) of the driven stations [start, stop)."""
        spec = self._spec(kind, style)
        if self.rng.random() < spec['building_p']:
            self._facades(dr, start, stop, side, spec, reach)
        self._barriers(dr, start, stop, side, spec)
        self._street_trees(dr, start, stop, side, spec)
        self._garden_trees(dr, start, stop, side, spec, far=12.0 if kind == 'residential' else None, reach=reach)
        self._poles(dr, start, stop, side, spec)
        self._parked_cars(dr, start, stop, side, spec, stub_roots)
        if kind == 'open' and self.rng.random() < 0.6:
            self._parking_lot(dr, start, stop, side)

    def side_street(self, stub: Stations, kind: str, reach: float, style: StreetStyle | None = None) -> None:
        """Facades along both sides of a side street (of the side type of the street it leaves), so that a look
        down it ends at houses, not at the open land behind the main street's facades."""
        spec = self._spec(kind, style)
        for side in (0, 1):
            if self.rng.random() < spec['building_p']:
                self._facades(stub, 0, len(stub), side, spec, reach)

    def _spec(self, kind: str, style: StreetStyle | None) -> dict:
        """The side type's table with the style's overrides and its per-street draws (none without a style's
        ``street_height`` or ``tree_scale``, so that the classic street keeps its draws)."""
        if style is None:
            return SIDE_TYPES[kind]
        spec = style.spec(SIDE_TYPES[kind])
        if style.street_height is not None:
            h0 = self.rng.uniform(*style.street_height)
            spec['height'] = (0.75 * h0, 1.25 * h0)
        if style.tree_scale is not None:
            f = self.rng.uniform(*style.tree_scale)
            spec['crown'] = (spec['crown'][0] * f, spec['crown'][1] * f)
            spec['trunk'] = (spec['trunk'][0] * np.sqrt(f), spec['trunk'][1] * np.sqrt(f))
        return spec

    def median(self, dr: Stations, start: int, stop: int, inner: np.ndarray, width: np.ndarray) -> None:
        """A planted median on the left of the driven stations [start, stop): a raised grass strip from
        ``inner`` to ``inner + width`` metres off the path, with a row of trees and lamp posts; left open
        where a side street crosses."""
        for i in range(start, stop - 3, 4):
            p, t, n = self._frame(dr, i, 0)
            mw = float(width[i])
            center = p + n * (float(inner[i]) + mw / 2)
            yaw = float(np.arctan2(t[1], t[0]))
            fp = self._footprint(center, np.array([2.0, mw / 2]), yaw)
            if not self._clear(fp, sidewalk=False, lane=float(inner[i]) - 0.3):
                continue
            g = self._height(center)
            self.boxes.add((center[0], center[1], g + 0.02), (2.0, mw / 2, 0.15), yaw, TERRAIN)
            if (i - start) % 12 == 0 and mw >= 2.0:
                self.tree(center, (2.5, 4.0), (3.0, 4.5))
            elif (i - start) % 24 == 6:
                self.pole(center, -n)

    def _facades(self, dr: Stations, start: int, stop: int, side: int, spec: dict, reach: float) -> None:
        rng = self.rng
        i = start + int(rng.uniform(0, 6))
        setback = 0.0
        while i < stop - 4:
            L = min(rng.uniform(*spec['length']), stop - i)
            if L >= 6.0:
                setback = rng.uniform(*spec['setback'])
                height = rng.uniform(*spec['height'])
                depth = rng.uniform(*spec['depth'])
                setback = max(min(setback, reach - dr.width[i, side] - dr.sidewalk[i, side] - 3.0), 0.0)
                if not self.building(dr, i, L, side, setback, height, depth):
                    i += 3  # no room here (a junction, a tight curve): try again a little further on
                    continue
                if rng.random() < spec['back_p']:  # a second row behind it, seen above the first when taller
                    self.building(dr, i, L * rng.uniform(0.6, 1.0), side, setback + depth + rng.uniform(3.0, 10.0),
                                  rng.uniform(*spec['height']) * rng.uniform(1.0, 1.3), rng.uniform(*spec['depth']))
            i += int(np.ceil(L))
            if rng.random() < spec['gap_p']:
                gap = int(rng.uniform(*spec['gap']))
                if gap >= 6 and rng.random() < spec['back_p']:  # seen through the gap: a building behind
                    self.building(dr, i, gap + 4.0, side, rng.uniform(6.0, 15.0) + setback,
                                  rng.uniform(*spec['height']), rng.uniform(*spec['depth']))
                i += gap

    def _barriers(self, dr: Stations, start: int, stop: int, side: int, spec: dict) -> None:
        rng = self.rng
        kind = 'hedge' if rng.random() < spec['hedge_p'] else ('fence' if rng.random() < spec['fence_p'] else None)
        if kind is None:
            return
        offset = rng.uniform(0.2, 1.0)
        for i in range(start, stop - 4, 4):
            if rng.random() > 0.12:  # driveway gaps
                self.barrier(dr, i, side, offset, kind)

    def _street_trees(self, dr: Stations, start: int, stop: int, side: int, spec: dict) -> None:
        """Trees at the curb (behind the sidewalk when there is none), close enough that the crowns reach over
        the sidewalk and the parked cars, high enough to clear them."""
        rng = self.rng
        if rng.random() >= spec['street_trees_p']:
            return
        i = start + rng.uniform(0, 5)
        while i < stop:
            k = int(i)
            p, _, n = self._frame(dr, k, side)
            sw = dr.sidewalk[k, side]
            lateral = dr.width[k, side] + (min(1.0, 0.4 * sw) if sw >= 1.5 else sw + 1.0)
            xy = p + n * lateral
            if self._clear(xy[None], sidewalk=False, margin=0.6):
                self.tree(xy, spec['crown'], spec['trunk'])
            i += rng.uniform(*spec['tree_spacing'])

    def _garden_trees(self, dr: Stations, start: int, stop: int, side: int, spec: dict, far: float | None,
                      reach: float) -> None:
        """Trees in gardens and green land: a Poisson pattern behind the sidewalk."""
        rng = self.rng
        density = spec['garden_trees']
        if density <= 0:
            return
        for _ in range(rng.poisson(density * (stop - start) * 10.0)):
            k = int(rng.integers(start, stop))
            p, _, n = self._frame(dr, k, side)
            edge = dr.width[k, side] + dr.sidewalk[k, side]
            depth = far if far is not None else reach - edge
            xy = p + n * (edge + rng.uniform(1.5, max(depth, 2.0)))
            if self._clear(xy[None], sidewalk=True, margin=1.0):
                self.tree(xy, (3.0, 5.0) if rng.random() < 0.3 else (2.0, 4.0), (2.0, 4.0))

    def _poles(self, dr: Stations, start: int, stop: int, side: int, spec: dict) -> None:
        rng = self.rng
        i = start + rng.uniform(0, 10)
        while i < stop:
            k = int(i)
            p, _, n = self._frame(dr, k, side)
            xy = p + n * (dr.width[k, side] + 0.4)
            if self._clear(xy[None], sidewalk=False, margin=0.2):
                self.pole(xy, -n)
            i += rng.uniform(*spec['pole_spacing'])

    def _parked_cars(self, dr: Stations, start: int, stop: int, side: int, spec: dict, stub_roots: list) -> None:
        rng = self.rng
        if rng.random() >= spec['cars_p']:
            return
        i = start + rng.uniform(0, 5)
        while i < stop - 3:
            k = int(i)
            w = dr.width[k, side]
            near_root = any(abs(k - r) < 12 and s == side for r, s, _ in stub_roots)
            if w >= 5.0 and not near_root and rng.random() < 0.75:
                p, t, n = self._frame(dr, k, side)
                self.car(p + n * (w - 1.15), float(np.arctan2(t[1], t[0])))
            i += rng.uniform(5.3, 8.0)

    def _parking_lot(self, dr: Stations, start: int, stop: int, side: int) -> None:
        """Rows of cars standing across, behind the sidewalk."""
        rng = self.rng
        for r in range(int(rng.integers(2, 5))):
            lat0 = 3.0 + r * 6.0  # 6 m per row: a car length plus half an aisle
            i = start + 3.0
            while i < stop - 3:
                k = int(i)
                p, t, n = self._frame(dr, k, side)
                edge = dr.width[k, side] + dr.sidewalk[k, side]
                if rng.random() < 0.6:
                    self.car(p + n * (edge + lat0 + 2.5), float(np.arctan2(n[1], n[0])))
                i += 2.7
