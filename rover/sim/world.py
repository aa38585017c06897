"""The simulated world: terrain heights, what blocks the rover, surface colours, ground truth, spawns.

Two sources: the Unity world rebuilt from the files extracted from the real simulator
(``map_bw.png``, the terrain heightfield and the 33 sample spawn points), and procedurally
generated canyons (:func:`generate_world`) so that a machine without those files can run a
whole mission. Both end up as the same :class:`World`: fine square grids (``resolution`` m a
cell, row = z, col = x) that the dynamics and the camera sample, plus the 1 m ground-truth map
that missions are scored against.
"""

from __future__ import annotations

import csv
import functools
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

WORLD_SIZE = 200.0  # [m] both worlds span x, z in [0, 200]
UNITY_START = (99.67, 85.589)  # [m] the rover prefab's position in proto3.unity
WALL_COLOUR = (62, 42, 34)  # RGB, lit canyon wall (dataset walls: median (34, 23, 19), 95 % (66, 46, 40))
BOULDER_COLOUR = (40, 36, 35)  # RGB, the dark obstacle rocks
FLAT_TOLERANCE = 1e-3  # [m] terrain up to this high counts as flat floor in relief_clearance


@dataclass(frozen=True)
class WorldParams:
    """How terrain becomes collision and texture; the simulator's choices, not measured facts."""

    resolution: float = 0.1  # [m] fine grid cell
    blocked_height: float = 0.25  # [m] terrain higher than this above the floor stops the rover
    boulder_height: float = 1.6  # [m] peak height given to boulders
    # Floor colour, fitted on the real recordings together (../shared/recordings and the Udacity
    # test_dataset, 100 frames each, every floor pixel seen in plain view within 3 m ahead, binned by the
    # distance of its ground point from the nearest wall; `python benchmarks/sim_vs_real.py` re-measures):
    floor_colour: tuple[int, int, int] = (238, 217, 202)  # RGB, median real floor >= 2.5 m from walls
    # The floor darkens towards a wall's foot as D * exp(-(d / R)^2) at d m from it. Real blue (the channel
    # that decides the 160 threshold) over open-floor blue is 0.38 / 0.51 / 0.65 / 0.74 / 0.86 / 0.90 / 0.97
    # at 0.35 / 0.55 / 0.75 / 0.95 / 1.3 / 1.5 / 1.9 m, but walls differ: some are lit to their foot, others
    # shadowed. D and R are the grid-search best of the pooled navigable IoU over every recording together
    # (mean per-frame IoU 0.767 on 60 frames each; the median-colour fit D 0.6, R 1.07 gave 0.737, R 0.9 0.756,
    # R 0.6-0.7 0.773-0.775 but with 1.4-2.3 points less pixel agreement). The old 0.45 * exp(-d / 1.2) left
    # the floor 1.5-2.5 m from walls 6-9 % too dark (86-95 % of open floor navigable, real 98-99 %).
    floor_shadow_depth: float = 0.7  # D (0..1)
    floor_shadow_range: float = 0.8  # [m] R
    # Texture: relative brightness noise at three feature sizes (60 m, 0.6 m, 0.25 m). Real open floor spans
    # 0.82-1.25 of its median (min channel p5-p95) and falls below the 160 threshold on 0.2-0.5 % of its
    # pixels; the old 0.1 of 60 m patches put 8-9 % of some recordings' open floor below it.
    floor_noise: tuple[float, float, float] = (0.02, 0.08, 0.03)
    wall_foot_height: float = 0.25  # [m] terrain this high is wall-coloured; lower slopes blend from floor to wall
    # (real floor within 0.3 m of a wall reads red 80-93, not the old model's 50-56)
    light_direction: tuple[float, float, float] = (-0.45, 0.55, 0.70)  # unit-ish (x, z, up) towards the sun


@dataclass(frozen=True)
class World:
    """Everything the simulator knows about the terrain. Fine grids: row = z, col = x."""

    name: str
    heights: np.ndarray  # (n, n) float32 [m] terrain incl. boulders
    blocked: np.ndarray  # (n, n) bool: cells the rover body cannot enter
    albedo: np.ndarray  # (n, n, 3) uint8 RGB surface colour with baked lighting
    ground_truth: np.ndarray  # (200, 200) uint8 0/255 navigable, row = int(z), col = int(x)
    spawn_points: np.ndarray  # (N, 2) float64 [m] (x, z) where samples may appear
    start: tuple[float, float]  # [m] (x, z) rover spawn
    resolution: float = 0.1  # [m] fine grid cell
    size: float = WORLD_SIZE  # [m]

    def cell(self, x, z):
        """Fine-grid (row, col) indices of world points, clipped to the grid."""
        n = self.heights.shape[0]
        col = _clamp((np.asarray(x) / self.resolution).astype(np.int64), 0, n - 1)
        row = _clamp((np.asarray(z) / self.resolution).astype(np.int64), 0, n - 1)
        return row, col

    def height_at(self, x, z) -> np.ndarray:
        """Bilinear terrain height [m] at world points."""
        fx = np.asarray(x, np.float64) / self.resolution - 0.5
        fz = np.asarray(z, np.float64) / self.resolution - 0.5
        n = self.heights.shape[0]
        x0 = _clamp(np.floor(fx).astype(np.int64), 0, n - 2)
        z0 = _clamp(np.floor(fz).astype(np.int64), 0, n - 2)
        tx = _clamp(fx - x0, 0.0, 1.0)
        tz = _clamp(fz - z0, 0.0, 1.0)
        h = self.heights
        top = h[z0, x0] * (1 - tx) + h[z0, x0 + 1] * tx
        bottom = h[z0 + 1, x0] * (1 - tx) + h[z0 + 1, x0 + 1] * tx
        return top * (1 - tz) + bottom * tz

    def height_at_point(self, x: float, z: float) -> float:
        """:meth:`height_at` for one point in plain floats (the physics asks four per step; numpy's
        per-call overhead would be most of the cost). Same arithmetic, same result."""
        n = self.heights.shape[0]
        fx, fz = x / self.resolution - 0.5, z / self.resolution - 0.5
        x0, z0 = min(max(math.floor(fx), 0), n - 2), min(max(math.floor(fz), 0), n - 2)
        tx, tz = min(max(fx - x0, 0.0), 1.0), min(max(fz - z0, 0.0), 1.0)
        h = self.heights
        top = h.item(z0, x0) * (1 - tx) + h.item(z0, x0 + 1) * tx
        bottom = h.item(z0 + 1, x0) * (1 - tx) + h.item(z0 + 1, x0 + 1) * tx
        return top * (1 - tz) + bottom * tz

    def blocked_at(self, x: float, z: float) -> bool:
        """:meth:`is_blocked` for one point in plain floats."""
        if not (0 <= x < self.size and 0 <= z < self.size):
            return True
        n = self.blocked.shape[0]
        return bool(self.blocked.item(min(int(z / self.resolution), n - 1), min(int(x / self.resolution), n - 1)))

    @functools.cached_property
    def relief_clearance(self) -> np.ndarray:
        """(n, n) float32 [m]: distance from each cell to the nearest raised (> FLAT_TOLERANCE) or blocked cell.

        Where it exceeds the rover's reach, the ground under it is flat and nothing can touch it,
        which lets the physics skip its terrain and contact queries on open floor.
        """
        flat = ((self.heights <= FLAT_TOLERANCE) & ~self.blocked).astype(np.uint8)
        return cv2.distanceTransform(flat, cv2.DIST_L2, 5) * np.float32(self.resolution)

    def clearance_at(self, x: float, z: float) -> float:
        """:attr:`relief_clearance` [m] at one world point (0 outside the world)."""
        if not (0 <= x < self.size and 0 <= z < self.size):
            return 0.0
        n = self.heights.shape[0]
        return float(self.relief_clearance[min(int(z / self.resolution), n - 1), min(int(x / self.resolution), n - 1)])

    def is_blocked(self, x, z) -> np.ndarray:
        """True where world points fall on a blocked cell or outside the world."""
        x = np.asarray(x)
        z = np.asarray(z)
        outside = (x < 0) | (z < 0) | (x >= self.size) | (z >= self.size)
        return self.blocked[self.cell(x, z)] | outside


def _clamp(values: np.ndarray, low, high) -> np.ndarray:
    """np.clip without its per-call overhead (this runs several times per physics step)."""
    return np.minimum(np.maximum(values, low), high)


def _grid_centres(n: int, resolution: float) -> np.ndarray:
    return (np.arange(n, dtype=np.float32) + 0.5) * resolution


def _smooth_noise(rng: np.random.Generator, n: int, scale_cells: float) -> np.ndarray:
    """Zero-mean, unit-ish noise with features about ``scale_cells`` wide."""
    coarse = max(2, int(n / scale_cells))
    noise = rng.standard_normal((coarse, coarse)).astype(np.float32)
    noise = cv2.resize(noise, (n, n), interpolation=cv2.INTER_CUBIC)
    return noise / max(float(noise.std()), 1e-6)


def _bake_albedo(heights: np.ndarray, boulders: np.ndarray, floor_distance: np.ndarray,
                 params: WorldParams, rng: np.random.Generator) -> np.ndarray:
    """Surface colour with lighting baked in: shaded walls, sandy floor with shadows at wall feet."""
    res = params.resolution
    n = heights.shape[0]
    relief = cv2.GaussianBlur(heights.astype(np.float32), (0, 0), 0.5 / res)
    gz, gx = np.gradient(relief, res)
    normal = np.dstack([-gx, -gz, np.ones_like(gx)])
    normal /= np.linalg.norm(normal, axis=2, keepdims=True)
    light = np.asarray(params.light_direction, np.float32)
    light /= np.linalg.norm(light)
    lambert = np.clip(normal @ light, 0.0, 1.0)
    large = _smooth_noise(rng, n, 60.0 / res)
    fine = _smooth_noise(rng, n, 0.6 / res)
    speckle = _smooth_noise(rng, n, 0.25 / res)
    large_amp, fine_amp, speckle_amp = params.floor_noise
    floor_light = (1.0 + large_amp * large + fine_amp * fine + speckle_amp * speckle
                   - params.floor_shadow_depth * np.exp(-(floor_distance / params.floor_shadow_range) ** 2))
    wall_light = (0.3 + 0.9 * lambert) * (1.0 + 0.2 * fine + 0.06 * speckle + 0.1 * large)
    wall_mix = np.clip(heights.astype(np.float32) / params.wall_foot_height, 0.0, 1.0)[..., None]
    floor = np.asarray(params.floor_colour, np.float32) * floor_light[..., None]
    wall = np.where(boulders[..., None], np.asarray(BOULDER_COLOUR, np.float32),
                    np.asarray(WALL_COLOUR, np.float32)) * wall_light[..., None]
    colour = floor * (1.0 - wall_mix) + wall * wall_mix
    return np.clip(colour, 0, 255).astype(np.uint8)


def assemble_world(name: str, heights: np.ndarray, boulders: np.ndarray, ground_truth: np.ndarray,
            spawn_points: np.ndarray, start: tuple[float, float], params: WorldParams,
            rng: np.random.Generator) -> World:
    """Blocked cells, shadows and baked colours for a heightfield; the constructor for custom worlds."""
    blocked = (heights > params.blocked_height) | boulders
    floor = (~blocked).astype(np.uint8)
    floor_distance = cv2.distanceTransform(floor, cv2.DIST_L2, 5) * params.resolution
    albedo = _bake_albedo(heights, boulders, floor_distance, params, rng)
    return World(name=name, heights=heights.astype(np.float32), blocked=blocked, albedo=albedo,
                 ground_truth=ground_truth, spawn_points=np.asarray(spawn_points, np.float64),
                 start=start, resolution=params.resolution)


def _boulder_relief(mask: np.ndarray, params: WorldParams, rng: np.random.Generator) -> np.ndarray:
    """Rounded lumpy heights over a boulder mask."""
    inside = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5) * params.resolution
    lumps = 1.0 + 0.25 * _smooth_noise(rng, mask.shape[0], 0.8 / params.resolution)
    return np.where(mask, params.boulder_height * np.clip(0.35 + inside / 0.8, 0, 1) * lumps, 0.0)


def load_ground_truth(path: str | Path) -> np.ndarray:
    """map_bw.png as a (200, 200) uint8 0/255 array, row = int(z), col = int(x)."""
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ValueError(f"{path}: not a readable image")
    if image.shape != (200, 200):
        raise ValueError(f"{path}: expected a 200x200 map, got {image.shape[1]}x{image.shape[0]}")
    return np.where(image > 127, 255, 0).astype(np.uint8)


def load_spawn_points(path: str | Path) -> np.ndarray:
    """The spawn CSV (header index,x,z) as an (N, 2) array of (x, z)."""
    points = []
    with open(path, newline="", encoding="utf-8") as handle:
        for row_number, row in enumerate(csv.DictReader(handle), start=2):
            try:
                points.append((float(row["x"]), float(row["z"])))
            except (KeyError, TypeError, ValueError):
                raise ValueError(f"{path}:{row_number}: expected columns index,x,z with numbers") from None
    if not points:
        raise ValueError(f"{path}: no spawn points")
    return np.asarray(points, np.float64)


def load_heights(path: str | Path, resolution: float) -> np.ndarray:
    """A [z][x] heightfield of any resolution spanning 200 m, resampled to the fine grid."""
    raw = np.load(path)
    if raw.ndim != 2 or raw.shape[0] != raw.shape[1] or raw.shape[0] < 2:
        raise ValueError(f"{path}: expected a square 2-D height array, got shape {raw.shape}")
    spacing = WORLD_SIZE / (raw.shape[0] - 1)
    n = int(round(WORLD_SIZE / resolution))
    centres = _grid_centres(n, resolution) / spacing
    map_x, map_z = np.meshgrid(centres, centres)
    return cv2.remap(raw.astype(np.float32), map_x, map_z, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def unity_world(map_path: str | Path, heights_path: str | Path, spawns_path: str | Path,
                params: WorldParams = WorldParams(), texture_seed: int = 0) -> World:
    """The real simulator's world.

    map_bw is the floor minus the obstacle rocks minus a margin along the walls, so floor it
    marks non-navigable is a boulder only where that patch does not touch a wall; patches along
    the walls stay drivable floor (the recorded rover drove through some of them).
    """
    ground_truth = load_ground_truth(map_path)
    heights = load_heights(heights_path, params.resolution)
    n = heights.shape[0]
    coarse_floor = cv2.resize((heights < 0.01).astype(np.uint8), (200, 200), interpolation=cv2.INTER_AREA) > 0
    near_wall = cv2.dilate((~coarse_floor).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    unmapped_floor = coarse_floor & (ground_truth == 0)
    count, labels = cv2.connectedComponents(unmapped_floor.astype(np.uint8), connectivity=4)
    touching_wall = np.unique(labels[unmapped_floor & near_wall])
    boulder_cells = unmapped_floor & ~np.isin(labels, touching_wall)
    boulders = cv2.resize(boulder_cells.astype(np.uint8), (n, n), interpolation=cv2.INTER_NEAREST) > 0
    boulders = cv2.GaussianBlur(boulders.astype(np.float32), (0, 0), 0.3 / params.resolution) > 0.5
    rng = np.random.default_rng(texture_seed)
    heights = np.maximum(heights, _boulder_relief(boulders, params, rng))
    return assemble_world("unity", heights, boulders, ground_truth, load_spawn_points(spawns_path), UNITY_START,
                   params, rng)


def generate_world(world_seed: int = 0, params: WorldParams = WorldParams()) -> World:
    """A canyon network: branches 3-15 m wide from a start junction, dead ends, boulders, sloped walls."""
    rng = np.random.default_rng(world_seed)
    res = params.resolution
    n = int(round(WORLD_SIZE / res))
    floor = np.zeros((n, n), np.uint8)
    start = (100.0 + rng.uniform(-10, 10), 100.0 + rng.uniform(-10, 10))
    junctions = [(start, 8.0)]
    frontier = [(start, rng.uniform(0, 2 * np.pi), 0)]
    branch_count = 0
    while frontier and branch_count < 14:
        (x, z), heading, depth = frontier.pop(0)
        for turn in rng.permutation([0.0, 2.1, -2.1, 1.0, -1.0])[: int(rng.integers(2, 4))]:
            direction = heading + turn + rng.uniform(-0.35, 0.35)
            width = rng.uniform(3.0, 15.0)
            px, pz = x, z
            length = rng.uniform(18.0, 45.0)
            travelled = 0.0
            while travelled < length:
                direction += rng.uniform(-0.35, 0.35)
                step = 3.0
                nx, nz = px + step * np.cos(direction), pz + step * np.sin(direction)
                if not (15 < nx < 185 and 15 < nz < 185):
                    break
                width = float(np.clip(width + rng.uniform(-1.2, 1.2), 3.0, 15.0))
                cv2.line(floor, (int(px / res), int(pz / res)), (int(nx / res), int(nz / res)), 1,
                         thickness=max(1, int(width / res)))
                cv2.circle(floor, (int(nx / res), int(nz / res)), int(width / 2 / res), 1, -1)
                px, pz, travelled = nx, nz, travelled + step
            branch_count += 1
            if travelled >= length * 0.6 and depth < 2 and rng.random() < 0.75:
                radius = rng.uniform(6.0, 11.0)
                junctions.append(((px, pz), radius))
                frontier.append(((px, pz), direction, depth + 1))
    for (jx, jz), radius in junctions:
        cv2.circle(floor, (int(jx / res), int(jz / res)), int(radius / res), 1, -1)
    floor = floor > 0
    outside = cv2.distanceTransform((~floor).astype(np.uint8), cv2.DIST_L2, 5) * res
    inside = cv2.distanceTransform(floor.astype(np.uint8), cv2.DIST_L2, 5) * res
    steepness = 2.2 + 0.8 * _smooth_noise(rng, n, 15.0 / res)
    wall_noise = 0.6 * _smooth_noise(rng, n, 2.0 / res) + 2.0 * _smooth_noise(rng, n, 12.0 / res)
    heights = np.where(floor, 0.0, np.minimum(outside * np.clip(steepness, 1.0, None), 25.0)
                       + np.clip(outside, 0, 1) * wall_noise).astype(np.float32)
    heights = np.maximum(heights, 0.0)
    boulders = np.zeros((n, n), bool)
    placed = 0
    for _ in range(400):
        if placed >= 30:
            break
        bx, bz = rng.uniform(15, 185, 2)
        radius = rng.uniform(0.5, 1.6)
        row, col = int(bz / res), int(bx / res)
        clearance = inside[row, col]
        if not floor[row, col] or np.hypot(bx - start[0], bz - start[1]) < 10:
            continue
        against_wall = clearance < radius + 0.2
        if not against_wall and clearance < radius + 3.0:
            continue
        axes = (int(radius / res), int(radius * rng.uniform(0.6, 1.0) / res))
        mask = np.zeros((n, n), np.uint8)
        cv2.ellipse(mask, (col, row), axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        boulders |= mask > 0
        placed += 1
    boulders &= floor
    heights = np.maximum(heights, _boulder_relief(boulders, params, rng).astype(np.float32))
    drivable = floor & ~boulders
    per_metre = int(round(1.0 / res))
    ground_truth = drivable.reshape(200, per_metre, 200, per_metre).all(axis=(1, 3))
    ground_truth = np.where(ground_truth, 255, 0).astype(np.uint8)
    clearance = cv2.distanceTransform(drivable.astype(np.uint8), cv2.DIST_L2, 5) * res
    candidates = np.argwhere((clearance > 0.35) & (clearance < 1.0) & floor)
    rng.shuffle(candidates)
    spawns: list[tuple[float, float]] = []
    for row, col in candidates:
        point = ((col + 0.5) * res, (row + 0.5) * res)
        if np.hypot(point[0] - start[0], point[1] - start[1]) < 6:
            continue
        if all(np.hypot(point[0] - sx, point[1] - sz) > 7.0 for sx, sz in spawns):
            spawns.append(point)
        if len(spawns) >= 40:
            break
    return assemble_world(f"generated:{world_seed}", heights, boulders, ground_truth, np.asarray(spawns), start,
                   params, rng)


def flat_world(params: WorldParams = WorldParams(), wall_margin: float = 5.0) -> World:
    """An open flat floor with a wall band around the border: a test bench for dynamics and camera."""
    n = int(round(WORLD_SIZE / params.resolution))
    heights = np.zeros((n, n), np.float32)
    band = int(wall_margin / params.resolution)
    heights[:band] = heights[-band:] = 5.0
    heights[:, :band] = heights[:, -band:] = 5.0
    ground_truth = np.zeros((200, 200), np.uint8)
    margin = int(wall_margin)
    ground_truth[margin:200 - margin, margin:200 - margin] = 255
    spawns = np.array([[100.0 + 10 * np.cos(a), 100.0 + 10 * np.sin(a)] for a in np.linspace(0, 6, 12)])
    return assemble_world("flat", heights, np.zeros((n, n), bool), ground_truth, spawns, (100.0, 100.0), params,
                          np.random.default_rng(0))
