"""The static street: layout, ground surfaces, buildings and vegetation.

Everything is planned in a *street frame* ``(s, t)``: ``s`` along the main road (the ego's
driving direction), ``t`` to its left, the ego (LiDAR) at ``s = t = 0`` on the road.
:class:`StreetFrame` turns street coordinates into lidar-frame primitives. A main road (with a
parking lane and a raised traffic island), sidewalks, a terrain strip and a row of hollow
buildings on each side, a parallel back road behind each row with a second row beyond it, and
optionally a perpendicular crossing road with its own sidewalks. Buildings are shells (their
inside is never observed, as in the real labels), which keeps the class statistics street-like.
"""
from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np

from .primitives import EMPTY_KIND, Box, Cylinder, Ellipsoid

GROUND_THICKNESS = 0.4  # m below the road surface
CURB_HEIGHT = 0.15  # m, sidewalks and traffic islands
STREET_HALF_LENGTH = 90.0  # m, covers the grid diagonal of nuScenes
SIDES = (1, -1)  # +1 = left of the road (t > 0), -1 = right
BACK_SIDEWALK = 2.5  # m, sidewalks of the back roads
BUILDING_SHELL = 0.5  # m, wall and roof thickness of the hollow buildings


@dataclass(frozen=True)
class StreetFrame:
    """Street (s, t, height above road) -> lidar frame.

    Args:
        yaw (float): direction of +s in the lidar frame (rad).
        ground_z (float): road surface height in the lidar frame.
    """

    yaw: float
    ground_z: float

    def xy(self, s: float, t: float) -> Tuple[float, float]:
        c, n = np.cos(self.yaw), np.sin(self.yaw)
        return float(c * s - n * t), float(n * s + c * t)

    def box(self,
            kind: str,
            s: float,
            t: float,
            size: Tuple[float, float, float],
            bottom: float = 0.0,
            yaw: float = 0.0,
            shell: Optional[float] = None) -> Box:
        """A box centred at (s, t), standing ``bottom`` m above the road, yaw relative to +s."""
        x, y = self.xy(s, t)
        z = self.ground_z + bottom + size[2] / 2
        return Box(kind, (x, y, z), tuple(size), self.yaw + yaw, shell)

    def cylinder(self,
                 kind: str,
                 s: float,
                 t: float,
                 radius: float,
                 height: float,
                 bottom: float = 0.0) -> Cylinder:
        z0 = self.ground_z + bottom
        return Cylinder(kind, self.xy(s, t), (z0, z0 + height), radius)

    def ellipsoid(self, kind: str, s: float, t: float, radii: Tuple[float, float, float],
                  center_height: float) -> Ellipsoid:
        x, y = self.xy(s, t)
        return Ellipsoid(kind, (x, y, self.ground_z + center_height), tuple(radii))


@dataclass(frozen=True)
class StreetLayout:
    """Across-street geometry (metres). ``side`` is +1 (left) or -1 (right).

    Args:
        road_center (float): t of the main road's centre line (the ego is at t = 0).
        road_width (float): main road width.
        parking_side (int): side with a parking lane, 0 for none.
        parking_width (float): parking lane width.
        sidewalk_width (tuple[float, float]): left and right sidewalk widths.
        terrain_width (tuple[float, float]): left and right terrain strips before the buildings.
        crossing_s (float, optional): s of the crossing road's centre line, None for none.
        crossing_width (float): crossing road width.
        back_road_gap (tuple[float, float]): left and right distance from the building line to
            the parallel back road behind the first row of buildings.
        back_road_width (float): back road width (it has sidewalks of ``BACK_SIDEWALK``).
    """

    road_center: float
    road_width: float
    parking_side: int
    parking_width: float
    sidewalk_width: Tuple[float, float]
    terrain_width: Tuple[float, float]
    crossing_s: Optional[float]
    crossing_width: float
    back_road_gap: Tuple[float, float]
    back_road_width: float

    def road_edge(self, side: int) -> float:
        return self.road_center + side * self.road_width / 2

    def curb(self, side: int) -> float:
        """t where the sidewalk starts (after the parking lane if any)."""
        lane = self.parking_width if self.parking_side == side else 0.0
        return self.road_edge(side) + side * lane

    def sidewalk_end(self, side: int) -> float:
        return self.curb(side) + side * self.sidewalk_width[SIDES.index(side)]

    def building_line(self, side: int) -> float:
        return self.sidewalk_end(side) + side * self.terrain_width[SIDES.index(side)]

    def back_road(self, side: int) -> Tuple[float, float]:
        """Near and far edge (t) of the back road on ``side``."""
        near = self.building_line(side) + side * self.back_road_gap[SIDES.index(side)]
        return near, near + side * self.back_road_width

    def crossing_interval(self, margin: float = 0.0) -> Optional[Tuple[float, float]]:
        """s interval of the crossing road plus its sidewalks and ``margin``."""
        if self.crossing_s is None:
            return None
        half = self.crossing_width / 2 + max(self.sidewalk_width) + margin
        return self.crossing_s - half, self.crossing_s + half

    def blocked_by_crossing(self, s0: float, s1: float, margin: float = 0.0) -> bool:
        interval = self.crossing_interval(margin)
        return interval is not None and s0 < interval[1] and s1 > interval[0]


def sample_layout(rng: np.random.Generator, crossing_s_range: Tuple[float, float]) -> StreetLayout:
    """Random across-street geometry with the ego on the main road."""
    road_width = rng.uniform(7.0, 12.0)
    has_crossing = rng.random() < 0.75
    terrain = [rng.uniform(4.0, 8.0), rng.uniform(1.5, 7.0)]  # one side wide enough to park on
    rng.shuffle(terrain)
    return StreetLayout(
        road_center=rng.uniform(-road_width / 2 + 2.0, road_width / 2 - 2.0),
        road_width=road_width,
        parking_side=int(rng.choice(SIDES)),
        parking_width=rng.uniform(2.7, 3.2),
        sidewalk_width=(rng.uniform(2.0, 4.5), rng.uniform(2.0, 4.5)),
        terrain_width=tuple(terrain),
        crossing_s=rng.uniform(*crossing_s_range) if has_crossing else None,
        crossing_width=rng.uniform(7.0, 10.0),
        back_road_gap=(rng.uniform(16.0, 26.0), rng.uniform(16.0, 26.0)),
        back_road_width=rng.uniform(6.0, 9.0))


def ground_primitives(layout: StreetLayout, frame: StreetFrame) -> List[Box]:
    """Terrain everywhere, then sidewalks, parking and roads, in paint order.

    Every road first erases the raised sidewalk strips crossing it (an ``EMPTY_KIND`` box just
    above the road surface), which overpainting alone would leave at coarse grids.
    """
    length = 2 * STREET_HALF_LENGTH
    slab = GROUND_THICKNESS
    prims = [frame.box('terrain', 0.0, 0.0, (length, length, slab), bottom=-slab)]

    def strip(kind: str, t0: float, t1: float, raised: float = 0.0) -> List[Box]:
        size = (length, abs(t1 - t0), slab + raised)
        road = [frame.box(kind, 0.0, (t0 + t1) / 2, size, bottom=-slab)]
        if kind != 'road':
            return road
        return [frame.box(EMPTY_KIND, 0.0, (t0 + t1) / 2, size[:2] + (0.5, ))] + road

    def cross_strip(kind: str, s0: float, s1: float, raised: float = 0.0) -> List[Box]:
        size = (abs(s1 - s0), length, slab + raised)
        road = [frame.box(kind, (s0 + s1) / 2, 0.0, size, bottom=-slab)]
        if kind != 'road':
            return road
        return [frame.box(EMPTY_KIND, (s0 + s1) / 2, 0.0, size[:2] + (0.5, ))] + road

    if layout.crossing_s is not None:
        half, walk = layout.crossing_width / 2, max(layout.sidewalk_width)
        for sign in (-1, 1):
            edge = layout.crossing_s + sign * half
            prims += cross_strip('sidewalk', edge, edge + sign * walk, CURB_HEIGHT)
    for side in SIDES:
        prims += strip('sidewalk', layout.curb(side), layout.sidewalk_end(side), CURB_HEIGHT)
        near, far = layout.back_road(side)
        prims += strip('sidewalk', near - side * BACK_SIDEWALK, far + side * BACK_SIDEWALK,
                       CURB_HEIGHT)
        prims += strip('road', near, far)
    if layout.parking_side:
        side = layout.parking_side
        prims += strip('parking', layout.road_edge(side), layout.curb(side))
    prims += strip('road', layout.road_edge(-1), layout.road_edge(1))
    if layout.crossing_s is not None:
        half = layout.crossing_width / 2
        prims += cross_strip('road', layout.crossing_s - half, layout.crossing_s + half)
    return prims


def traffic_island(layout: StreetLayout, frame: StreetFrame, rng: np.random.Generator,
                   s_range: Tuple[float, float]) -> List[Box]:
    """A raised island on the main road's centre line, away from the ego and the crossing."""
    for _ in range(200):
        s = rng.uniform(*s_range)
        length = rng.uniform(6.0, 14.0)
        if abs(s) > length / 2 + 4.0 and not layout.blocked_by_crossing(
                s - length / 2, s + length / 2, 2.0):
            size = (length, rng.uniform(1.0, 1.8), GROUND_THICKNESS + CURB_HEIGHT)
            return [frame.box('median', s, layout.road_center, size, bottom=-GROUND_THICKNESS)]
    raise RuntimeError(f'synthetic/street.py: no room for a traffic island in s {s_range}')


def building_row(layout: StreetLayout,
                 frame: StreetFrame,
                 rng: np.random.Generator,
                 side: int,
                 line: float,
                 max_depth: float,
                 shell: float = BUILDING_SHELL) -> Tuple[List[Box], List[Tuple[float, float, int]]]:
    """Hollow buildings (walls and roof ``shell`` m thick) whose fronts stand on the line
    ``t = line``; also the gaps between."""
    prims, gaps = [], []
    s = -STREET_HALF_LENGTH
    while s < STREET_HALF_LENGTH:
        gap = rng.uniform(4.0, 12.0) if rng.random() < 0.3 else rng.uniform(0.0, 2.0)
        length = rng.uniform(8.0, 25.0)
        s0, s1 = s + gap, s + gap + length
        if gap > 3.0:
            gaps.append((s, s + gap, side))
        s = s1
        if layout.blocked_by_crossing(s0, s1, 1.0):
            continue
        depth = rng.uniform(8.0, max_depth)
        size = (length, depth, rng.uniform(4.0, 18.0))
        prims.append(
            frame.box('building', (s0 + s1) / 2, line + side * depth / 2, size, shell=shell))
    return prims, gaps


def building_primitives(layout: StreetLayout,
                        frame: StreetFrame,
                        rng: np.random.Generator,
                        shell: float = BUILDING_SHELL
                        ) -> Tuple[List[Box], List[Tuple[float, float, int]]]:
    """Two rows per side (main street, behind the back road); gaps of the first row only."""
    prims, gaps = [], []
    for side in SIDES:
        front_depth = min(16.0, layout.back_road_gap[SIDES.index(side)] - 6.0)
        row, row_gaps = building_row(layout, frame, rng, side, layout.building_line(side),
                                     front_depth, shell)
        back, _ = building_row(layout, frame, rng, side,
                               layout.back_road(side)[1] + side * (BACK_SIDEWALK + 1.0), 16.0,
                               shell)
        prims += row + back
        gaps += row_gaps
    return prims, gaps


def tree(frame: StreetFrame,
         rng: np.random.Generator,
         s: float,
         t: float,
         bottom: float = 0.0) -> List:
    """A trunk cylinder and an ellipsoidal crown on top of it."""
    trunk_height = rng.uniform(2.0, 4.0)
    crown = rng.uniform(1.5, 3.0)
    crown_z = rng.uniform(1.2, 2.5)
    return [
        frame.cylinder('trunk', s, t, rng.uniform(0.15, 0.3), trunk_height, bottom),
        frame.ellipsoid('vegetation', s, t, (crown, crown, crown_z),
                        bottom + trunk_height + 0.7 * crown_z)
    ]


def vegetation_primitives(layout: StreetLayout, frame: StreetFrame, rng: np.random.Generator,
                          gaps: List[Tuple[float, float, int]], first_s: float) -> List:
    """Trees along the sidewalks (the first one at ``first_s``), bushes, and trees in gaps."""
    prims = []
    for side in SIDES:
        t = layout.sidewalk_end(side) - side * 0.8
        s = first_s if side == 1 else -STREET_HALF_LENGTH + rng.uniform(0.0, 10.0)
        while s < STREET_HALF_LENGTH:
            if not layout.blocked_by_crossing(s - 3.0, s + 3.0) and abs(s) > 4.0:
                prims += tree(frame, rng, s, t, bottom=CURB_HEIGHT)
            s += rng.uniform(8.0, 18.0)
        for _ in range(rng.integers(3, 8)):
            s = rng.uniform(-STREET_HALF_LENGTH, STREET_HALF_LENGTH)
            offset = rng.uniform(0.3, 1.0) * layout.terrain_width[SIDES.index(side)]
            r = rng.uniform(0.6, 1.5)
            prims.append(
                frame.ellipsoid('vegetation', s,
                                layout.sidewalk_end(side) + side * offset, (r, r, r * 0.7),
                                r * 0.4))
    for s0, s1, side in gaps:
        t = layout.building_line(side) + side * rng.uniform(3.0, 8.0)
        prims += tree(frame, rng, (s0 + s1) / 2, t)
    return prims
