"""Path planning on the rover's own 1 m map: wall clearance, frontiers and shortest paths.

Grids are indexed like the world map, ``[row = world y, col = world x]``; cells are given
as ``(x, y)`` integer pairs and a cell's centre is ``(x + 0.5, y + 0.5)`` metres. The
planner only ever sees what the rover itself mapped (plus where it has driven), never the
ground truth. Shortest paths are Dijkstra searches that stop at the first goal cell
popped, so one search finds the nearest of many goals (A* when a single goal is given), or,
with an arrival cost per goal cell, the goal cheapest to reach and arrive at.
"""

from __future__ import annotations

import heapq
import math

import cv2
import numpy as np

SQRT2 = math.sqrt(2.0)
_STEPS = ((1, 0, 1.0), (-1, 0, 1.0), (0, 1, 1.0), (0, -1, 1.0),
          (1, 1, SQRT2), (1, -1, SQRT2), (-1, 1, SQRT2), (-1, -1, SQRT2))


def clearance_map(passable: np.ndarray) -> np.ndarray:
    """[m] Euclidean distance from each passable cell to the nearest impassable one (0 off passable).

    Cells beyond the map edge count as impassable, so the border has clearance 1.
    """
    padded = np.pad(passable.astype(np.uint8), 1)
    return cv2.distanceTransform(padded, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)[1:-1, 1:-1]


def traversal_cost(clearance: np.ndarray, margin: float, weight: float) -> np.ndarray:
    """Per-cell cost of entering a cell: 1 in the open, rising quadratically within ``margin`` [m] of a wall.

    Impassable cells (clearance 0) cost infinity.
    """
    shortfall = np.clip(margin - clearance, 0.0, None) / max(margin, 1e-9)
    cost = 1.0 + weight * shortfall ** 2
    cost[clearance <= 0] = np.inf
    return cost.astype(np.float64)


def bridge_cells(passable: np.ndarray, barred: np.ndarray, reach: float) -> np.ndarray:
    """Impassable cells within ``reach`` [m] of passable ground, less the ``barred`` ones.

    A neck of floor narrower than about two wall feet reads as wall on a 1 m map (the floor by a
    wall's foot is dark, and every cell of the neck is part wall). Letting a path enter these cells
    lets it cross a band of "wall" at most about 2 * reach thick between two stretches of passable
    ground; where it is a true wall the rover is stopped and the cell barred.
    """
    return (distance_to(passable) <= reach) & ~passable & ~barred


def frontier_mask(navigable: np.ndarray, known: np.ndarray, min_cells: int = 1) -> np.ndarray:
    """Navigable cells that touch (8-neighbourhood) an unknown cell, in clusters of >= ``min_cells``.

    The area outside the map is not unknown: nothing can be explored there.
    """
    unknown = (~known).astype(np.uint8)
    touches = cv2.dilate(unknown, np.ones((3, 3), np.uint8), borderType=cv2.BORDER_CONSTANT, borderValue=0) > 0
    return drop_small_clusters(navigable & known & touches, min_cells)


def drop_small_clusters(mask: np.ndarray, min_cells: int) -> np.ndarray:
    """``mask`` without its 8-connected clusters of fewer than ``min_cells`` cells."""
    if min_cells <= 1 or not mask.any():
        return mask.astype(bool)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    big = np.zeros(count, bool)
    big[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_cells
    return big[labels]


def distance_to(mask: np.ndarray) -> np.ndarray:
    """[m] Euclidean distance from every cell to the nearest cell of ``mask`` (large when it is empty)."""
    if not mask.any():
        return np.full(mask.shape, np.float32(1e6))
    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)


def known_share(known: np.ndarray, radius: int, walls: np.ndarray | None = None) -> np.ndarray:
    """Share of each cell's (2 radius + 1)-cell square that ``known`` covers, leaving out the known
    ``walls`` (nothing is to be found in them, so a corridor's mouth between walls is judged by the
    ground along it) and the area outside the map; a square with nothing else counts as known. A
    frontier with much unknown ground around it opens onto more unexplored ground than one at a
    pocket's end."""
    side = 2 * radius + 1
    counted = np.ones(known.shape, np.float32) if walls is None else (~walls).astype(np.float32)
    sums = [cv2.boxFilter(np.pad(plane, radius), -1, (side, side), normalize=False,
                          borderType=cv2.BORDER_CONSTANT)[radius:-radius or None, radius:-radius or None]
            for plane in (counted * known, counted)]
    return np.divide(sums[0], sums[1], out=np.ones_like(sums[0]), where=sums[1] > 0.5)


def disk_mask(shape: tuple[int, int], points: list[tuple[float, float]], radius: float) -> np.ndarray:
    """Boolean grid of the cells whose centres lie within ``radius`` [m] of any of ``points`` (x, y)."""
    mask = np.zeros(shape, np.uint8)
    for x, y in points:
        cv2.circle(mask, (int(x), int(y)), int(math.ceil(radius)), 1, thickness=-1)
    return mask.astype(bool)


def shortest_path(cost: np.ndarray, start: tuple[int, int], goals: np.ndarray,
                  target: tuple[int, int] | None = None,
                  arrival: np.ndarray | None = None) -> list[tuple[int, int]] | None:
    """Cheapest 8-connected path from ``start`` to the nearest cell of the boolean ``goals`` grid.

    A step's cost is its length [cells] times the cost of the cell entered; the start cell
    itself may be impassable (the rover can always drive off the cell it stands on). With
    ``target`` (the single goal) the search is A* with the octile distance as heuristic.
    With ``arrival`` (a grid of costs >= 0) the goal minimises path cost plus its arrival cost:
    a goal popped becomes an arrival entry at that total, and the first arrival popped wins.
    Returns the cells (x, y) from start to goal inclusive, or None when no goal is reachable.
    """
    rows, cols = cost.shape
    sx, sy = start
    if not (0 <= sx < cols and 0 <= sy < rows):
        return None
    flat_cost = cost.ravel()
    flat_goal = goals.ravel()
    flat_arrival = None if arrival is None else arrival.ravel()
    arrived = rows * cols  # an index >= this is the arrival at goal index - arrived
    start_index = sy * cols + sx
    best = {start_index: 0.0}
    parent = {start_index: -1}
    tx, ty = target if target is not None else (0, 0)

    def heuristic(x: int, y: int) -> float:
        if target is None:
            return 0.0
        dx, dy = abs(x - tx), abs(y - ty)
        return max(dx, dy) + (SQRT2 - 1.0) * min(dx, dy)

    queue = [(heuristic(sx, sy), 0.0, start_index)]
    closed = set()
    while queue:
        _, g, index = heapq.heappop(queue)
        if index >= arrived:
            return _walk_back(parent, index - arrived, cols)
        if index in closed:
            continue
        closed.add(index)
        if flat_goal[index]:
            if flat_arrival is None:
                return _walk_back(parent, index, cols)
            total = g + float(flat_arrival[index])
            heapq.heappush(queue, (total, total, index + arrived))
        y, x = divmod(index, cols)
        for dx, dy, length in _STEPS:
            nx, ny = x + dx, y + dy
            if not (0 <= nx < cols and 0 <= ny < rows):
                continue
            n = ny * cols + nx
            step = flat_cost[n]
            if step == math.inf or n in closed:
                continue
            if dx and dy and (flat_cost[y * cols + nx] == math.inf or flat_cost[ny * cols + x] == math.inf):
                continue  # no cutting corners past a wall
            candidate = g + length * step
            if candidate < best.get(n, math.inf):
                best[n] = candidate
                parent[n] = index
                heapq.heappush(queue, (candidate + heuristic(nx, ny), candidate, n))
    return None


def _walk_back(parent: dict[int, int], index: int, cols: int) -> list[tuple[int, int]]:
    cells = []
    while index != -1:
        y, x = divmod(index, cols)
        cells.append((x, y))
        index = parent[index]
    return cells[::-1]


def cell_centres(cells: list[tuple[int, int]]) -> np.ndarray:
    """(N, 2) float array of the centres [m] of path cells."""
    return np.asarray(cells, np.float64).reshape(-1, 2) + 0.5


def pursuit_point(path: np.ndarray, position: tuple[float, float], lookahead: float,
                  start_index: int = 0, window: int = 20) -> tuple[np.ndarray, int]:
    """The point to steer at: the first path point >= ``lookahead`` [m] away, past the closest one.

    Returns (point, index of the closest path point). The closest point is searched only in
    the ``window`` points from ``start_index`` on, so the rover neither slides back nor
    skips ahead along a path that passes near itself.
    """
    rest = path[start_index:]
    near = rest[:window]
    closest = int(np.argmin(np.hypot(near[:, 0] - position[0], near[:, 1] - position[1])))
    gaps = np.hypot(rest[:, 0] - position[0], rest[:, 1] - position[1])
    beyond = np.nonzero(gaps[closest:] >= lookahead)[0]
    ahead = closest + int(beyond[0]) if beyond.size else len(rest) - 1
    return rest[ahead], start_index + closest


def straight_run(path: np.ndarray, position: tuple[float, float], start_index: int, lookahead: float,
                 bend: float) -> float:
    """[m] How far the path ahead runs straight: distance to the first point past ``lookahead``
    whose bearing from ``position`` turns more than ``bend`` [deg] from the pursuit point's,
    or to the path's end."""
    rest = path[start_index:]
    offsets = rest - np.asarray(position, np.float64)
    dists = np.hypot(offsets[:, 0], offsets[:, 1])
    ahead = np.flatnonzero(dists >= lookahead)
    if ahead.size == 0:
        return float(dists[-1])
    bearings = np.arctan2(offsets[ahead, 1], offsets[ahead, 0])
    turn = np.abs((bearings - bearings[0] + math.pi) % (2 * math.pi) - math.pi)
    bent = np.flatnonzero(turn > math.radians(bend))
    return float(dists[ahead[bent[0]]] if bent.size else dists[-1])
