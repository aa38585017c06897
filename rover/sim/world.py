"""The simulated world: terrain heights, what blocks the rover, surface colours, ground truth, spawns.

Two sources: the Unity world rebuilt from the files extracted from the real simulator
(``map_bw.png``, the terrain heightfield and the 33 sample spawn points), and procedurally
generated canyons (:func:`generate_world`) so that a machine without those files can run a
whole mission. Both end up as the same :class:`World`: fine square grids (``resolution`` m a
cell, row = z, col = x) that the dynamics and the camera sample, plus the 1 m ground-truth map
that missions are scored against.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from rover.supporting_functions import load_ground_truth, load_spawn_points

WORLD_SIZE = 200.0  # [m] both worlds span x, z in [0, 200]
UNITY_START = (99.67, 85.589)  # [m] the rover prefab's position in proto3.unity
WALL_COLOUR = (62, 42, 34)  # RGB, canyon wall in full sun (dataset walls: median (34, 23, 19), 95 % (66, 46, 40))
BOULDER_COLOUR = (40, 36, 35)  # RGB, the dark obstacle rocks
FLAT_TOLERANCE = 1e-3  # [m] terrain up to this high counts as flat floor in relief_clearance
ROVER_WIDTH = 0.85  # [m] the footprint's width, wheels included (SimParams.body_half_width x 2)
ROVER_PASSAGE = ROVER_WIDTH + 0.3  # [m] the rover's width and a margin: a gap narrower than this does not let it by
TOUCHING = 0.3  # [m] a gap this narrow beside a boulder is a crevice (the rover is 0.85 m wide), not a passage
# [m] (x, z) of proto3.unity's obstacle rocks that stand on the canyon floor against a wall (centre
# less than 6 m up) [A]; the free-standing ones need no list, map_bw's isolated holes are them.
UNITY_WALL_ROCKS = ((92.88, 73.17), (110.0, 87.29), (84.8, 74.29), (107.15, 80.02), (81.09, 71.52),
                    (106.78, 102.93), (114.88, 92.9), (97.14, 70.11), (152.01, 106.19), (13.86, 93.52))

ALBEDO_BAND_ROWS = 200  # rows of the fine grid coloured at a time by _bake_albedo


@dataclass(frozen=True)
class WorldParams:
    """How terrain becomes collision and texture; the simulator's choices, not measured facts."""

    resolution: float = 0.1  # [m] fine grid cell
    blocked_height: float = 0.25  # [m] terrain higher than this above the floor stops the rover
    # Boulders (Unity's decorative obstacle rocks, layer 9, 27 instances under `Rocks` in proto3.unity).
    # Known [A]: their positions and scales; the ones on the canyon floor near the start are
    # rockSnailFossil (convex mesh ~2.0 x 1.55 m, ~1.0 m tall at scale 1, its centre 0.42 m up) and
    # rockClusterDirectional at scale 0.7 (sphere colliders of 0.2-0.46 m, tops ~0.45-0.6 m above the
    # floor); each matches a hole in map_bw, which gives its footprint to 1 m. Big ones (Rocks 02/03
    # at scale 3.8-6) stand against the walls, most of it inside them; most others sit on the walls
    # high above the floor. Assumed [E]: a rock is as tall as boulder_height_per_width times its
    # footprint's equivalent diameter, within boulder_height_range (the two kinds above give 0.5 and
    # ~1.0 m); the mesh shapes and rotations are not reproduced, a lumpy dome stands in.
    boulder_height_per_width: float = 0.5
    boulder_height_range: tuple[float, float] = (0.4, 1.6)  # [m]
    unity_wall_rock_reach: float = 2.5  # [m] [E] unmapped floor this near a wall rock's centre is that rock
    # Floor colour, fitted on the real recordings together (../shared/recordings and the Udacity
    # test_dataset, 100 frames each, every floor pixel seen in plain view within 3 m ahead, binned by the
    # distance of its ground point from the nearest wall; `python benchmarks/sim_vs_real.py` re-measures):
    floor_colour: tuple[int, int, int] = (238, 217, 202)  # RGB, median real floor >= 2.5 m from walls, in sunlight
    # The floor darkens towards a wall's foot as D * exp(-(d / R)^2) at d m from it, on top of the light below:
    # the terrain's splat map [A: SplatAlpha 0/1 of Proto3 Terrain.asset] blends the sand texture (splat 0) into
    # darker rock ones there, sand weight 0.60 / 0.79 / 0.90 / 0.97 / 1.00 at 0-0.5 / 0.5-1 / 1-1.5 / 1.5-2 / > 2 m
    # from the floor's edge. D and R (and the noise and normal smoothing below) are the grid-search best of the
    # pooled navigable IoU over every recording together (30 frames each, mean per-frame IoU: 0.778 at the
    # session-6 start; with shadows and D 0 0.749, D 0.35 0.780, D 0.5 0.783, D 0.7 0.779; D 0.5 with the
    # noise below 0.806). Unity's ambient light has no occlusion (no AO, no GI: proto3.unity's
    # LightmapSettings; no light or reflection probes in the scene) [A], so nothing else darkens a sunlit wall foot;
    # the splat map's sand weight follows the wall distance alone (an enclosure term explains < 1 % more of it).
    # Re-measured with the shipped floor mask (shaded floor at 140 beside bright floor; 50 frames each): pooled mean
    # IoU 0.808 at D 0.5, 0.806 at 0.6, 0.801 at 0.75, though D 0.75 (LOO 0.65-0.8) matches the real near-wall
    # floor's median brightness best (README, "How close the simulator is to Unity"): D stays 0.5.
    floor_shadow_depth: float = 0.5  # D (0..1)
    floor_shadow_range: float = 0.8  # [m] R (1.0: 0.787, 1.2 with D 0.4: 0.776)
    # Texture: brightness noise at three feature sizes (60 m, 0.6 m, 0.25 m). The 60 m patches vary the albedo;
    # the fine and speckle noise vary the sunlight only (the splats' normal maps [A: every TerrainData splat
    # has one] tilt the surface against the sun, not against the ambient sky): real open floor in sunlight
    # reads blue p10/50/90 175-194/198-210/224-247, in the terrain's cast shadow 159-163/165-172/168-189
    # (per recording, 0-6 m ahead, > 1.5 m from walls, the asset sun), a spread that shrinks with the sunlight
    # as this does. Amplitudes: relative to the albedo (60 m), to the sunlight (0.6 m, 0.25 m), fitted to the
    # shadowed floor's lower tail (median - p10 real 2-13, here 5-7), the one that meets the 160 threshold
    # (0.21, 0.08 gave 9-14 and mean IoU 0.785; 0.08, 0.03 gave 0.809 but 100 % of ancabilloni's open floor
    # navigable, real 91 %).
    floor_noise: tuple[float, float, float] = (0.02, 0.10, 0.04)
    # The real floor's brightness is skewed: sunlit open floor's blue p90 - p50 is 36, p50 - p10 10 (pooled); the
    # fine and speckle noise brighten this many times more than they darken [E, that ratio].
    floor_bright_skew: float = 3.5
    wall_foot_height: float = 0.25  # [m] terrain this high is wall-coloured; lower slopes blend from floor to wall
    # (real floor within 0.3 m of a wall reads red 80-93, not the old model's 50-56)
    # The light, as proto3.unity has it [A] (its one Directional Light and RenderSettings; gamma colour space,
    # ProjectSettings m_ActiveColorSpace 0, so lighting adds up in pixel values). Every surface gets
    # colour = albedo * (ambient(normal) + sun_intensity * sun_colour * max(normal . sun, 0) * (1 - shadow_strength *
    # shadowed)), the albedo scaled so that flat sunlit floor shows floor_colour.
    # The sun: the light's rotation (0.4082, -0.2346, 0.1094, 0.8754) = Euler (50, -30, 0) shines along
    # (-0.321, -0.766, 0.557) in Unity (x, y up, z): towards it is (x, z, up) below, elevation 50 deg, azimuth
    # -60 deg (CCW from +x). Fitted on the recordings instead (real open floor > 1.5 m from walls, all six
    # pooled, share of log-blue variance the cast shadow explains, 5 deg grid): best azimuth -55, elevation 50
    # (0.249; the asset's 0.232), and leaving out any one recording the 10 deg grid's best is the asset's own.
    sun_direction: tuple[float, float, float] = (0.3214, -0.5567, 0.7660)  # unit (x, z, up) towards the sun [A]
    sun_intensity: float = 0.7  # [A] m_Intensity
    sun_colour: tuple[float, float, float] = (1.0, 0.8898, 0.8162)  # [A] m_Color (RGB 0..1)
    shadow_strength: float = 0.38  # [A] m_Shadows.m_Strength: a cast shadow keeps 62 % of the sunlight
    shadow_bias: float = 0.05  # [m] [A] m_Shadows.m_Bias: terrain must rise this far above the sun ray to shade
    shadow_softness: float = 0.15  # [m] [E] soft shadows (m_Shadows.m_Type 2, PCF): edge blur, Gaussian sigma
    # Trilight ambient (m_AmbientMode 1) [A]: sky (0.882, 0.776, 0.694), equator (0.133, 0.123, 0.114), ground
    # (0.544, 0.377, 0.256). Modelled as hemisphere light between sky and ground, (1 + n_up) / 2 of the sky
    # (the equator band only narrows the transition; it is left out: an assumption) [E].
    ambient_sky: tuple[float, float, float] = (0.8824, 0.7760, 0.6942)
    ambient_ground: tuple[float, float, float] = (0.5441, 0.3766, 0.2561)
    # Unity lights the terrain mesh with per-vertex normals of its 0.39 m heightmap, interpolated across its
    # triangles [A: heightmap 513 x 513 over 200 m], so floor within a vertex or two of a wall is shaded with
    # the wall's slope (lit where the wall faces the sun, dark where it faces away). The normals here: the
    # heights blurred with this Gaussian sigma before the gradient; central differences over two 0.39 m
    # cells interpolated across a triangle spread about that far (0.39: mean IoU 0.782, 0.25: 0.782, 0.6: 0.785).
    normal_smoothing: float = 0.6  # [m]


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
    boulders: np.ndarray | None = None  # (n, n) bool: the blocked cells that are obstacle rocks, not walls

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

    @functools.cached_property
    def obstacle_distance(self) -> np.ndarray:
        """(n, n) float32 [m]: signed distance from each cell centre to the edge of blocked terrain,
        positive on free floor, negative inside walls and boulders (the world's rim counts as blocked).

        Contact samples it bilinearly, so the edge it sees runs between cell centres instead of
        along the 0.1 m staircase of the grid; a light blur rounds the staircase's corners, which
        would otherwise catch a footprint corner the way no terrain mesh does (Unity's walls are
        a smooth heightfield and its boulders meshes).
        """
        blocked = self.blocked.copy()
        blocked[0, :] = blocked[-1, :] = blocked[:, 0] = blocked[:, -1] = True
        outside = cv2.distanceTransform((~blocked).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        inside = cv2.distanceTransform(blocked.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        signed = np.where(blocked, 0.5 - inside, outside - 0.5) * np.float32(self.resolution)
        return cv2.GaussianBlur(signed.astype(np.float32), (0, 0), 1.0)

    def obstacle_distance_at(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Bilinear :attr:`obstacle_distance` [m] at world points, and its gradient (d/dx, d/dz):
        the outward normal of the nearest obstacle edge, unnormalised."""
        res = self.resolution
        n = self.blocked.shape[0]
        fx, fz = x / res - 0.5, z / res - 0.5
        x0 = _clamp(np.floor(fx).astype(np.int64), 0, n - 2)
        z0 = _clamp(np.floor(fz).astype(np.int64), 0, n - 2)
        tx, tz = _clamp(fx - x0, 0.0, 1.0), _clamp(fz - z0, 0.0, 1.0)
        field = self.obstacle_distance
        d00, d01 = field[z0, x0], field[z0, x0 + 1]
        d10, d11 = field[z0 + 1, x0], field[z0 + 1, x0 + 1]
        top, bottom = d00 + (d01 - d00) * tx, d10 + (d11 - d10) * tx
        distance = top + (bottom - top) * tz
        grad_x = ((d01 - d00) * (1 - tz) + (d11 - d10) * tz) / res
        grad_z = (bottom - top) / res
        return distance, grad_x, grad_z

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


def cast_shadow(heights: np.ndarray, resolution: float, sun: tuple[float, float, float],
                bias: float = 0.0) -> np.ndarray:
    """(n, n) bool: cells of a [z][x] heightfield that the terrain hides from a sun in direction ``sun``
    (x, z, up; above the horizon): some terrain towards the sun rises more than ``bias`` above the ray.

    The grid is rotated so that the sun lies along +columns; along a row the ray from column j meets
    column k > j at H[j] + (k - j) r tan(elevation), so j is shaded when max_k>j (H[k] - k r tan) + j r tan
    exceeds H[j] + bias: one reversed running maximum per row, no march.
    """
    sx, sz, up = sun
    horizontal = math.hypot(sx, sz)
    if up <= 0.0:
        return np.ones(heights.shape, bool)
    if horizontal < 1e-9:
        return np.zeros(heights.shape, bool)
    c, s = sx / horizontal, sz / horizontal
    n_rows, n_cols = heights.shape
    size = int(math.ceil(math.hypot(n_rows, n_cols))) + 2
    centre, middle = ((n_cols - 1) / 2, (n_rows - 1) / 2), (size - 1) / 2
    # (col, row) -> (along the sun, across it), both about the canvas centre
    to_canvas = np.array([[c, s, middle - c * centre[0] - s * centre[1]],
                          [-s, c, middle + s * centre[0] - c * centre[1]]])
    empty = float(heights.min())  # outside the world: flat ground at its lowest, which shades nothing
    rotated = cv2.warpAffine(heights.astype(np.float32), to_canvas, (size, size), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=empty)
    rise = (np.arange(size, dtype=np.float32) * np.float32(resolution * up / horizontal))[None, :]
    for top in range(0, size, ALBEDO_BAND_ROWS):
        band = rotated[top:top + ALBEDO_BAND_ROWS]
        horizon = np.maximum.accumulate((band - rise)[:, ::-1], axis=1)[:, ::-1]
        shaded = np.empty_like(band)
        shaded[:, :-1] = horizon[:, 1:] + rise[:, :-1] - band[:, :-1] - bias
        shaded[:, -1] = -1.0
        band[:] = shaded > 0.0
    back = cv2.warpAffine(rotated, to_canvas, (n_cols, n_rows), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)
    return back > 0.5


def _bake_albedo(heights: np.ndarray, boulders: np.ndarray, floor_distance: np.ndarray,
                 params: WorldParams, rng: np.random.Generator) -> np.ndarray:
    """Surface colour with Unity's lighting baked in (WorldParams: the sun with cast shadows, trilight ambient,
    the terrain's smooth normals): sandy floor, textured walls and boulders.

    The per-cell light terms are whole-grid 2-D arrays; the colours are mixed in bands of rows, so
    no whole-grid 3-channel float temporary is ever held (it cost a worker ~420 MB at build time).
    """
    res = params.resolution
    n = heights.shape[0]
    sun = np.asarray(params.sun_direction, np.float64)
    sun /= np.linalg.norm(sun)
    sunlight = cast_shadow(heights, res, tuple(sun), params.shadow_bias).astype(np.float32)
    if params.shadow_softness > 0:
        sunlight = cv2.GaussianBlur(sunlight, (0, 0), params.shadow_softness / res)
    sunlight *= -params.shadow_strength
    sunlight += 1.0  # the share of the sun a cast shadow leaves
    relief = cv2.GaussianBlur(heights.astype(np.float32), (0, 0), params.normal_smoothing / res)
    gz, gx = np.gradient(relief, res)
    del relief
    up = np.sqrt(gx * gx + gz * gz + 1.0)
    np.reciprocal(up, out=up)  # the normal's up component; the normal is (-gx, -gz, 1) * up
    sunlight *= np.maximum((sun[2] - gx * sun[0] - gz * sun[1]) * up, 0.0)  # normal . sun
    del gz, gx
    large = _smooth_noise(rng, n, 60.0 / res)
    fine = _smooth_noise(rng, n, 0.6 / res)
    speckle = _smooth_noise(rng, n, 0.25 / res)
    large_amp, fine_amp, speckle_amp = params.floor_noise
    wall_texture = 1.0 + 0.2 * fine + 0.06 * speckle + 0.1 * large
    bumps = fine_amp * fine + speckle_amp * speckle  # the floor's normal map, on its sunlight
    del fine, speckle
    np.multiply(bumps, params.floor_bright_skew, out=bumps, where=bumps > 0)
    floor_texture = 1.0 + large_amp * large - params.floor_shadow_depth * np.exp(
        -(floor_distance / params.floor_shadow_range) ** 2)
    del large
    wall_mix = np.clip(heights.astype(np.float32) / params.wall_foot_height, 0.0, 1.0)
    bumps *= 1.0 - wall_mix  # walls keep their texture in the albedo
    bumps += 1.0
    sunlight *= bumps
    del bumps
    sky, ground = np.asarray(params.ambient_sky, np.float32), np.asarray(params.ambient_ground, np.float32)
    sun_rgb = params.sun_intensity * np.asarray(params.sun_colour, np.float32)
    flat_sunlit = sky + sun_rgb * np.float32(sun[2])  # the light on open floor, which shows floor_colour
    floor_colour = np.asarray(params.floor_colour, np.float32) / flat_sunlit
    wall_colour = np.asarray(WALL_COLOUR, np.float32) / flat_sunlit
    boulder_colour = np.asarray(BOULDER_COLOUR, np.float32) / flat_sunlit
    albedo = np.empty((n, n, 3), np.uint8)
    for top in range(0, n, ALBEDO_BAND_ROWS):
        band = np.s_[top:top + ALBEDO_BAND_ROWS]
        mix = wall_mix[band][..., None]
        sky_share = (0.5 + 0.5 * up[band])[..., None]
        light = sky * sky_share + ground * (1.0 - sky_share) + sun_rgb * sunlight[band][..., None]
        floor = floor_colour * floor_texture[band][..., None]
        wall = np.where(boulders[band][..., None], boulder_colour, wall_colour) * wall_texture[band][..., None]
        albedo[band] = np.clip((floor * (1.0 - mix) + wall * mix) * light, 0, 255)
    return albedo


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
                 start=start, resolution=params.resolution, boulders=boulders)


def _boulder_relief(mask: np.ndarray, params: WorldParams, rng: np.random.Generator) -> np.ndarray:
    """Rounded lumpy heights over a boulder mask, each rock as tall as its footprint's size makes it
    (``boulder_height_per_width`` of its equivalent diameter within ``boulder_height_range``)."""
    res = params.resolution
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    diameter = 2.0 * np.sqrt(stats[:, cv2.CC_STAT_AREA] * res ** 2 / np.pi)
    low, high = params.boulder_height_range
    peak = np.clip(params.boulder_height_per_width * diameter, low, high).astype(np.float32)
    radius = np.maximum(diameter / 2, res).astype(np.float32)
    inside = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 5) * res
    lumps = 1.0 + 0.25 * _smooth_noise(rng, mask.shape[0], 0.8 / res)
    profile = np.clip(0.35 + inside / (0.6 * radius[labels]), 0, 1)
    return np.where(mask, np.minimum(peak[labels] * profile * lumps, high), 0.0)


def _keeps_corridors(blocked: np.ndarray, rock: np.ndarray, centre: tuple[int, int], radius: float,
                     res: float) -> bool:
    """May a generated boulder go here? Not if it leaves a gap beside another obstacle too narrow for
    the rover (ROVER_PASSAGE) or cuts the floor around it into more pieces the rover can reach."""
    pad = int((radius + 2 * ROVER_PASSAGE + 1.0) / res)
    row, col = centre
    window = np.s_[max(row - pad, 0):row + pad, max(col - pad, 0):col + pad]
    local, piece = blocked[window], rock[window]
    if TOUCHING < _gap_beside(local | piece, piece, res) < ROVER_PASSAGE:
        return False
    pieces = []
    for obstacles in (local, local | piece):
        _, _, stats, _ = cv2.connectedComponentsWithStats(passable(~obstacles, res).astype(np.uint8), connectivity=8)
        pieces.append(int((stats[1:, cv2.CC_STAT_AREA] * res ** 2 > 1.0).sum()))
    return pieces[1] <= pieces[0]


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
    marks non-navigable is a boulder where that patch does not touch a wall (each such hole holds
    one of the scene's rocks), or where it lies within ``unity_wall_rock_reach`` of a scene rock
    standing against a wall; other patches along the walls stay drivable floor (the recorded
    rover drove through some of them).
    """
    ground_truth = load_ground_truth(map_path)
    heights = load_heights(heights_path, params.resolution)
    n = heights.shape[0]
    coarse_floor = cv2.resize((heights < 0.01).astype(np.uint8), (200, 200), interpolation=cv2.INTER_AREA) > 0
    near_wall = cv2.dilate((~coarse_floor).astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    unmapped_floor = coarse_floor & (ground_truth == 0)
    count, labels = cv2.connectedComponents(unmapped_floor.astype(np.uint8), connectivity=4)
    touching_wall = np.unique(labels[unmapped_floor & near_wall])
    centres = np.arange(200) + 0.5
    near_rock = np.zeros((200, 200), bool)
    for rock_x, rock_z in UNITY_WALL_ROCKS:
        near_rock |= np.hypot(*np.meshgrid(centres - rock_x, centres - rock_z)) <= params.unity_wall_rock_reach
    boulder_cells = unmapped_floor & (~np.isin(labels, touching_wall) | near_rock)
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
    del outside, steepness, wall_noise  # whole-grid temporaries: a bench worker's peak is this build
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
        if not _keeps_corridors((heights > params.blocked_height) | boulders, mask > 0, (row, col), radius, res):
            continue
        boulders |= mask > 0
        placed += 1
    boulders &= floor
    del inside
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



def passable(free: np.ndarray, resolution: float, width: float = ROVER_PASSAGE) -> np.ndarray:
    """Cells where a body ``width`` m across fits: free cells at least width / 2 from anything blocked."""
    return cv2.distanceTransform(free.astype(np.uint8), cv2.DIST_L2, 5) * resolution >= width / 2


def _gap_beside(blocked: np.ndarray, rock: np.ndarray, resolution: float) -> float:
    """[m] how far a rock (a mask within ``blocked``) stands from every other blocked cell."""
    others = (blocked & ~rock).astype(np.uint8)
    if not others.any():
        return math.inf
    distance = cv2.distanceTransform(1 - others, cv2.DIST_L2, 5) * resolution
    return float(distance[rock].min())


def boulder_corridors(world: World, width: float = ROVER_PASSAGE) -> dict:
    """How the boulders narrow the canyon for a rover ``width`` m across (rover plus margin).

    ``crevices``: boulders that stand clear of every other obstacle (more than TOUCHING) by less
    than the rover's own width (0.85 m): a slot it cannot enter. ``narrow_gaps``: those clear by
    0.85 m up to ``width``: a squeeze the rover's body might enter but not pass. ``blocked_corridors``: the
    pieces of floor (over 2 m^2) the rover could reach from the start without the boulders and
    cannot with them, and ``cut_off_m2`` their area.
    """
    res = world.resolution
    boulders = world.boulders if world.boulders is not None else np.zeros_like(world.blocked)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(boulders.astype(np.uint8), connectivity=8)
    pad = int(math.ceil(2 * width / res))
    narrow = touching = crevices = 0
    for i in range(1, count):
        left, top, w, h = stats[i, :4]
        window = np.s_[max(top - pad, 0):top + h + pad, max(left - pad, 0):left + w + pad]
        gap = _gap_beside(world.blocked[window], labels[window] == i, res)
        touching += gap <= TOUCHING
        crevices += TOUCHING < gap < ROVER_WIDTH
        narrow += ROVER_WIDTH <= gap < width
    row, col = world.cell(*world.start)
    reach = []
    for blocked in (world.blocked & ~boulders, world.blocked):
        _, parts = cv2.connectedComponents(passable(~blocked, res, width).astype(np.uint8), connectivity=8)
        reach.append(parts == parts[row, col] if parts[row, col] else np.zeros_like(blocked))
    lost = reach[0] & ~reach[1] & ~cv2.dilate(boulders.astype(np.uint8), np.ones((3, 3), np.uint8),
                                                iterations=int(math.ceil(width / res))).astype(bool)
    pieces, _, piece_stats, _ = cv2.connectedComponentsWithStats(lost.astype(np.uint8), connectivity=8)
    large = piece_stats[1:, cv2.CC_STAT_AREA] * res ** 2 > 2.0
    return {"boulders": count - 1, "touching": int(touching), "crevices": int(crevices), "narrow_gaps": int(narrow),
            "blocked_corridors": int(large.sum()), "cut_off_m2": float(piece_stats[1:, cv2.CC_STAT_AREA][large].sum() * res ** 2)}
