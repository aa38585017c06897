"""Camera frame -> navigable / obstacle / rock evidence, in rover and world coordinates.

Geometry (sim-facts §1, §9): body frame X forward, Y left, Z up; the camera sits at body
(camera_forward, 0, camera_mount_height) and looks along +X; the rover origin is
``origin_below_ground`` under the floor. Image pixel (u, v) of a camera-frame point
(X, Y, Z) is u = cx - f·Y/X, v = cy - f·Z/X. Unity pitch (0..360, positive = nose down)
rotates the body about +Y by +pitch; Unity roll (positive = right side up) about +X by -roll.

Per frame the ground homography is built for the frame's pitch and roll (geometry "model":
the camera model alone; "calibrated": the source_points transform times the model's tilt
correction, equal to the calibration at zero tilt), cached for quantised pitch/roll. The
image is thresholded (only the rows the view can reach), the class labels are warped to a
rover-centric top-down view at grid_square_px per metre, and every top-down pixel's distance,
angle and rover-frame position come from tables computed once in :class:`Perceiver`.

Units: rover-frame distances in metres, angles in radians, counter-clockwise (left) positive;
world cells are 1 m, row = world y (telemetry y, Unity z), col = world x.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Callable

import cv2
import numpy as np

from rover.config import MappingConfig, PerceptionConfig

IMAGE_HEIGHT, IMAGE_WIDTH = 160, 320
TOP_DOWN_HEIGHT, TOP_DOWN_WIDTH = 160, 320  # [px] the rover-centric top-down view, like the starter's warp

# Class codes of the per-pixel label image; 0 = not in view.
OBSTACLE, ROCK, NAVIGABLE = 1, 2, 3
_VISION_CODES = (float(OBSTACLE), float(ROCK), float(NAVIGABLE), 0.0)  # vision_image's channels, in order
_CHANNEL_RUN = np.ones((1, 3), np.uint8)  # an RGB pixel's three bytes in a row of bytes
# [votes] evidence drawn at full brightness in the map image: obstacle, rock, navigable (medians on a
# Unity mission's known cells: 1.2 obstacle, 18 navigable)
MAP_FULL_VOTES = (6.0, 3.0, 20.0)


@dataclass(frozen=True)
class Pose:
    """The rover's pose as telemetry reports it."""

    x: float  # [m] world x
    y: float  # [m] world z
    yaw: float  # [deg] CCW from +x
    pitch: float = 0.0  # [deg] 0..360
    roll: float = 0.0  # [deg] 0..360


def _empty_cells() -> np.ndarray:
    return np.empty(0, np.int64)


class _Gathered:
    """A field of :class:`Perception` that is given, or left out (None) to be gathered by
    ``gather(perception, name)`` when first read.

    The decision step counts navigable points through :meth:`Perception.nav_histogram`, and the map
    counts cells from the mapping lattice (:meth:`MappedLattice.shares`), so driving pays for neither the
    some 30 000 polar points of a frame nor its mapped points selected class by class. ``marks_given``:
    a value assigned (not gathered) is what the map counts (:meth:`Perception.floor_shares`)."""

    def __init__(self, gather: Callable[["Perception", str], np.ndarray], marks_given: bool = False):
        self._gather, self._marks_given = gather, marks_given

    def __set_name__(self, owner, name: str) -> None:
        self._name, self._slot = name, "_" + name

    def __get__(self, obj, owner=None):
        if obj is None:
            return None  # the dataclass default: gather on first read
        value = obj.__dict__[self._slot]
        if value is None:
            value = obj.__dict__[self._slot] = self._gather(obj, self._name)
        return value

    def __set__(self, obj, value) -> None:
        obj.__dict__[self._slot] = value
        if self._marks_given and value is not None:
            obj.__dict__["_points_given"] = True


def _polar_points(code: int, polar: str) -> _Gathered:
    """The distances or angles (``polar``, a :class:`PixelGrid` attribute) of the top-down pixels of class ``code``."""
    def gather(perception: "Perception", name: str) -> np.ndarray:
        if perception.grid is None or perception.labels is None:
            raise AttributeError(f"{name} was not given and there are no labels to gather it from")
        return getattr(perception.grid, polar)[perception.labels.reshape(-1) == code]
    return _Gathered(gather)


def _mapped_points(code: int, quarters: bool) -> _Gathered:
    """The flat world cells (``quarters``: 0.5 m quarter-cells) of the mapped points of class ``code``, from the
    frame's :class:`MappedLattice` (empty without one)."""
    def gather(perception: "Perception", name: str) -> np.ndarray:
        lattice = perception.lattice
        return _empty_cells() if lattice is None else lattice.points(code, quarters)
    return _Gathered(gather, marks_given=True)


@dataclass
class Perception:
    """What one frame shows.

    The point arrays hold one entry per top-down pixel (a 1/grid_square_px m square of ground),
    so their sizes measure visible area as the starter's pixel counts did. Distances are metres
    from the rover origin, angles radians from the rover's heading, left positive.
    """

    vision_image: np.ndarray  # (160, 320, 3) uint8 top-down view: obstacle, rock, navigable at 255
    nav_dists: np.ndarray = _polar_points(NAVIGABLE, "dists")  # [m] navigable ground points
    nav_angles: np.ndarray = _polar_points(NAVIGABLE, "angles")  # [rad]
    obs_dists: np.ndarray = _polar_points(OBSTACLE, "dists")  # [m] obstacle points (in view, neither terrain nor rock)
    obs_angles: np.ndarray = _polar_points(OBSTACLE, "angles")  # [rad]
    rock_dist: float | None = None  # [m] nearest visible rock (its base on the ground)
    rock_angle: float | None = None  # [rad]
    rocks_world: list[tuple[float, float]] = field(default_factory=list)  # [m] world (x, y) of each rock seen
    nav_cells: np.ndarray = _mapped_points(NAVIGABLE, False)  # flat world cell (y·size + x) per mapped point
    obs_cells: np.ndarray = _mapped_points(OBSTACLE, False)
    # flat 0.5 m quarter-cell (y2·2·size + x2) per mapped point, gathered only for mapping.wall_part_share
    nav_parts: np.ndarray = _mapped_points(NAVIGABLE, True)
    obs_parts: np.ndarray = _mapped_points(OBSTACLE, True)
    mapped: bool = False  # False when the frame was gated out of mapping (tilt beyond max_tilt)
    origin: tuple[float, float] | None = None  # [m] world (x, y) of the rover when the frame was mapped
    viewpoint: tuple[float, float] | None = None  # [m] world (x, y) of the rover when the frame was taken
    labels: np.ndarray | None = field(default=None, repr=False)  # (160, 320) uint8 top-down class codes
    grid: "PixelGrid | None" = field(default=None, repr=False)  # the polar coordinates of the labels' pixels
    # the mapping lattice's classes and places (mapped frames): what the four point arrays are gathered
    # from when not given, and what the map counts from when none of them was given
    lattice: "MappedLattice | None" = field(default=None, repr=False)

    def _counted_lattice(self, size: int) -> "MappedLattice | None":
        """The lattice the map counts from: none when point arrays were given (they are what counts)."""
        lattice = self.lattice
        if lattice is None or lattice.size != size or self.__dict__.get("_points_given", False):
            return None
        return lattice

    def floor_shares(self, size: int, quarters: bool = False) -> "FloorShares | None":
        """The cells (``quarters``: 0.5 m quarter-cells) of a ``size`` m map this frame saw, each with
        the share of its points that were floor; None when it saw none."""
        lattice = self._counted_lattice(size)
        if lattice is not None:
            return lattice.shares(quarters)
        nav, obs = (self.nav_parts, self.obs_parts) if quarters else (self.nav_cells, self.obs_cells)
        return FloorShares.of_points(nav, obs, 2 * size if quarters else size)

    def brings_quarters(self, size: int) -> bool:
        """Whether the frame has quarter-cell points on a ``size`` m map (mapping.wall_part_share on,
        anything mapped)."""
        lattice = self._counted_lattice(size)
        if lattice is not None:
            return lattice.quarters and lattice.shares(False) is not None
        return bool(self.nav_parts.size or self.obs_parts.size)

    def nav_histogram(self, binner: Callable[..., np.ndarray], args: tuple, length: int) -> np.ndarray:
        """Navigable points per bin, where ``binner(dists, angles, *args)`` gives each point's bin in
        [0, length) or -1 for none (a pure function of a point's distance and angle).

        With the labels and their grid, the bins are the grid's, computed once per (binner, args):
        the same counts as binning :attr:`nav_dists` and :attr:`nav_angles`, without gathering them.
        """
        if self.grid is None or self.labels is None:
            bins = binner(self.nav_dists, self.nav_angles, *args)
            return np.bincount(bins[bins >= 0], minlength=length)
        pixels, bins = self.grid.bins(binner, args)
        return np.bincount(bins[self.labels.reshape(-1).take(pixels) == NAVIGABLE], minlength=length)


class PixelGrid:
    """Distance [m] and angle [rad] of every top-down pixel (flat float32, the values the point arrays
    hold), and per question asked of them the pixels that fall in a bin, with their bins."""

    _MAX_TABLES = 64

    def __init__(self, dists: np.ndarray, angles: np.ndarray):
        self.dists, self.angles = dists, angles
        self._tables: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}

    def bins(self, binner: Callable[..., np.ndarray], args: tuple) -> tuple[np.ndarray, np.ndarray]:
        """(flat indices of the pixels ``binner`` puts in a bin, their bins)."""
        key = (binner, args)
        table = self._tables.get(key)
        if table is None:
            bins = binner(self.dists, self.angles, *args)
            pixels = np.flatnonzero(bins >= 0)
            if len(self._tables) >= self._MAX_TABLES:
                self._tables.clear()
            table = self._tables[key] = (pixels, bins[pixels])
        return table


@dataclass(frozen=True)
class FloorShares:
    """The cells of a grid (row-major, ``width`` columns) that a frame saw, ascending, with their rows,
    columns and the share of each one's points that were floor."""

    flat: np.ndarray  # int64 row·width + column
    rows: np.ndarray  # int64
    cols: np.ndarray  # int64
    share: np.ndarray  # float64 floor points / points

    @classmethod
    def of_points(cls, floor: np.ndarray, other: np.ndarray, width: int) -> "FloorShares | None":
        """From the flat cell of every floor and every other point (None when there are none)."""
        if not (floor.size or other.size):
            return None
        ends = [int(f(points)) for points in (floor, other) if points.size for f in (np.min, np.max)]
        low, high = min(ends), max(ends) + 1
        nav = np.bincount(floor - low, minlength=high - low)
        total = np.bincount(other - low, minlength=high - low)
        total += nav
        seen = np.flatnonzero(total > 0)  # on a bool array: some 2.5x faster than on the counts
        flat = seen + low
        rows, cols = np.divmod(flat, width)
        return cls(flat, rows, cols, nav[seen] / total[seen])

    @classmethod
    def of_grid(cls, floor: np.ndarray, total: np.ndarray, top: int, left: int, width: int) -> "FloorShares | None":
        """From per-cell counts of floor points and of all points over a window of the grid whose first
        row and column are ``top`` and ``left`` (None when it holds none)."""
        seen = total.ravel().nonzero()[0]
        if not seen.size:
            return None
        rows, cols = np.divmod(seen, total.shape[1])
        rows += top
        cols += left
        flat = rows * width
        flat += cols
        return cls(flat, rows, cols, np.take(floor, seen) / np.take(total, seen))


class MappedLattice:
    """A mapped frame's lattice points: their class codes and where they lie on the world's 0.5 m
    quarter-cell grid (``x2``, ``y2``: 2·(world + 1 m) truncated, which is the quarter's column and
    row + 2 for any point above -1 m). Cells and quarters are counted from these once, over the
    window the points span, instead of being selected class by class."""

    def __init__(self, classes: np.ndarray, x2: np.ndarray, y2: np.ndarray, size: int, quarters: bool):
        self.classes, self.x2, self.y2 = classes, x2, y2
        self.size = size  # [m] the map's side
        self.quarters = quarters  # whether the quarters are gathered (mapping.wall_part_share on)
        # _count(), counted when first asked for (False: not yet); and the shares asked for, per ``quarters``
        self._window: tuple[np.ndarray, int, int] | None | bool = False
        self._shares: dict[bool, FloorShares | None] = {}

    def points(self, code: int, quarters: bool) -> np.ndarray:
        """The flat cell (``quarters``: quarter-cell) of every point of class ``code`` on the map."""
        if quarters and not self.quarters:
            return _empty_cells()
        size = self.size
        x, y = self.x2 >> 1, self.y2 >> 1  # the cell's column and row + 1 (floor of a half)
        chosen = self.classes == code
        chosen &= ((x - 1).astype(np.uint64) < size) & ((y - 1).astype(np.uint64) < size)
        flat = self.y2 * (2 * size) + self.x2 - (4 * size + 2) if quarters else y * size + x - (size + 1)
        return flat[chosen]

    def shares(self, quarters: bool) -> FloorShares | None:
        """:meth:`FloorShares.of_points` of the floor and obstacle points' cells (or quarters), counted
        at once: one count per (quarter, class) over the window, quarters summed into cells."""
        if quarters in self._shares:
            return self._shares[quarters]
        if self._window is False:
            self._window = self._count()
        shares = None
        if self._window is not None and (self.quarters or not quarters):
            counts, top, left = self._window
            width = 2 * self.size
            if not quarters:  # whole cells: the window's 2x2 quarters summed
                counts = (counts[0::2, 0::2] + counts[0::2, 1::2]) + (counts[1::2, 0::2] + counts[1::2, 1::2])
                top, left, width = top // 2, left // 2, self.size
            floor = counts[..., NAVIGABLE]
            shares = FloorShares.of_grid(floor, floor + counts[..., OBSTACLE], top, left, width)
        self._shares[quarters] = shares
        return shares

    def _count(self) -> tuple[np.ndarray, int, int] | None:
        """(points per quarter and class code over the on-map window the points span, its first quarter
        row and column) or None when no point lies on the map."""
        x2, y2, size = self.x2, self.y2, self.size
        left, top = int(x2.min()) & ~1, int(y2.min()) & ~1  # the window, in whole cells
        width, height = (int(x2.max()) | 1) + 1 - left, (int(y2.max()) | 1) + 1 - top
        key = y2 * width
        key += x2
        key -= top * width + left
        key <<= 2
        key += self.classes  # 4 codes per quarter (code 4 lands in the next one's unused 0)
        cells = 4 * width * height
        counts = np.bincount(key, minlength=cells + 1)[:cells].reshape(height, width, 4)
        # the part on the map: quarter columns and rows x2 - 2, y2 - 2 within 0..2·size
        r0, r1 = max(2 - top, 0), min(2 * size + 2 - top, height)
        c0, c1 = max(2 - left, 0), min(2 * size + 2 - left, width)
        if r0 >= r1 or c0 >= c1:
            return None
        return counts[r0:r1, c0:c1], top - 2 + r0, left - 2 + c0  # even: whole cells


def color_thresh(image: np.ndarray, low, high) -> np.ndarray:
    """Binary (0/1 uint8) mask of the pixels within [low, high] (inclusive) in every channel."""
    return cv2.inRange(image, np.array(low, np.uint8), np.array(high, np.uint8)) // 255


def signed_angle(degrees: float) -> float:
    """Telemetry's 0..360 attitude angle as -180..180 degrees."""
    return degrees - 360.0 if degrees > 180.0 else degrees


def camera_rotation(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Level-from-body rotation for Unity pitch/roll in degrees (0..360 accepted), sim-facts §9."""
    return np.array(_rotation_rows(pitch_deg, roll_deg))


def _rotation_rows(pitch_deg: float, roll_deg: float) -> tuple[tuple[float, float, float], ...]:
    """:func:`camera_rotation` as plain floats: the rotation about +Y by pitch times the one about +X by -roll.

    Written out, since numpy's per-call cost on 3x3 matrices dominates a homography cache miss.
    """
    p = math.radians(signed_angle(pitch_deg))
    r = -math.radians(signed_angle(roll_deg))
    cp, sp, cr, sr = math.cos(p), math.sin(p), math.cos(r), math.sin(r)
    return (cp, sp * sr, sp * cr), (0.0, cr, -sr), (-sp, cp * sr, cp * cr)


def ground_to_image(config: PerceptionConfig, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """Homography from rover-frame ground (forward, left, 1) [m] to image (u, v, 1) [px].

    The ground is the plane origin_below_ground above the rover origin in the level frame;
    the body (and the camera with it) is tilted by the given pitch and roll about the origin.
    It is projection @ rotation.T @ plane, with plane the translation to the camera (rotation
    @ mount) and the ground's height below it, and projection the pinhole (u = cx - f·Y/X,
    v = cy - f·Z/X) of level-frame coordinates.
    """
    return np.array(_ground_to_image_rows(config, pitch_deg, roll_deg))


def _ground_to_image_rows(config: PerceptionConfig, pitch_deg: float, roll_deg: float) -> list[list[float]]:
    """:func:`ground_to_image` in plain floats (a homography cache miss runs on cold caches, where
    numpy's per-call cost on 3x3 matrices is several times that of the arithmetic)."""
    rotation = _rotation_rows(pitch_deg, roll_deg)
    forward, height = config.camera_forward, config.camera_mount_height
    camera = [row[0] * forward + row[2] * height for row in rotation]
    depth = config.origin_below_ground - camera[2]
    f = config.focal_px
    cx, cy = (IMAGE_WIDTH - 1) / 2, (IMAGE_HEIGHT - 1) / 2
    # rows of projection @ rotation.T: column j of the product is rotation's row j seen by the pinhole
    view = ([cx * row[0] - f * row[1] for row in rotation], [cy * row[0] - f * row[2] for row in rotation],
            [row[0] for row in rotation])
    return [[a, b, c * depth - a * camera[0] - b * camera[1]] for a, b, c in view]


def destination_points(config: PerceptionConfig) -> np.ndarray:
    """Top-down pixels of the calibration square's corners, in source_points order.

    The square (grid_square_px wide) is centred, its near edge bottom_offset_px above the
    bottom of the top-down view, like the starter's warp.
    """
    half = config.grid_square_px / 2
    bottom = TOP_DOWN_HEIGHT - config.bottom_offset_px
    centre = TOP_DOWN_WIDTH / 2
    return np.float32([[centre - half, bottom], [centre + half, bottom],
                       [centre + half, bottom - 2 * half], [centre - half, bottom - 2 * half]])


def top_down_to_ground(config: PerceptionConfig) -> np.ndarray:
    """Affine (as 3x3) from top-down pixel (col, row, 1) to rover-frame ground (forward, left, 1) [m]."""
    scale = config.grid_square_px
    origin_row = TOP_DOWN_HEIGHT - config.bottom_offset_px + config.grid_near_edge * scale
    origin_col = TOP_DOWN_WIDTH / 2
    return np.array([[0.0, -1.0 / scale, origin_row / scale],
                     [-1.0 / scale, 0.0, origin_col / scale],
                     [0.0, 0.0, 1.0]])


def calibrated_warp(config: PerceptionConfig) -> np.ndarray:
    """The calibrated perspective transform: image pixel -> top-down pixel (zero pitch and roll)."""
    return cv2.getPerspectiveTransform(np.float32(config.source_points), destination_points(config))


def image_to_ground(config: PerceptionConfig, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """Homography image (u, v, 1) -> rover-frame ground (forward, left, 1) [m] for a tilted frame.

    ``calibrated`` mode composes the calibrated warp with the camera model's tilt correction
    (tilted image -> ground -> level image), so at zero pitch and roll it *is* the calibration;
    otherwise the camera model alone is used.
    """
    return np.array(_image_to_ground_rows(config, pitch_deg, roll_deg))


def _image_to_ground_rows(config: PerceptionConfig, pitch_deg: float, roll_deg: float) -> list[list[float]]:
    """:func:`image_to_ground` in plain floats, as :func:`_ground_to_image_rows`."""
    homography = _inverse3(_ground_to_image_rows(config, pitch_deg, roll_deg))
    if config.geometry != "model":
        homography = _product3(_level_to_calibrated(config), homography)
    w = homography[2][2]
    return [[value / w for value in row] for row in homography]


def _product3(a: list[list[float]], b: list[list[float]]) -> list[list[float]]:
    """The 3x3 matrix product a @ b in plain floats."""
    columns = list(zip(*b))
    return [[row[0] * column[0] + row[1] * column[1] + row[2] * column[2] for column in columns] for row in a]


def _inverse3(m: list[list[float]]) -> list[list[float]]:
    """Inverse of a 3x3 matrix by its adjugate, in plain floats (np.linalg.inv takes some 25 us on cold caches)."""
    (a, b, c), (d, e, f), (g, h, i) = m
    co_a, co_b, co_c = e * i - f * h, f * g - d * i, d * h - e * g
    scale = 1.0 / (a * co_a + b * co_b + c * co_c)
    return [[co_a * scale, (c * h - b * i) * scale, (b * f - c * e) * scale],
            [co_b * scale, (a * i - c * g) * scale, (c * d - a * f) * scale],
            [co_c * scale, (b * g - a * h) * scale, (a * e - b * d) * scale]]


def _clipped_top(polygon: list[tuple[float, float]], right: float, bottom: float) -> float | None:
    """Smallest y of a convex polygon clipped to [0, right] x [0, bottom] (Sutherland-Hodgman).

    None if nothing is left."""
    for axis, bound, sign in ((0, 0.0, 1.0), (0, right, -1.0), (1, 0.0, 1.0), (1, bottom, -1.0)):
        clipped = []
        previous = polygon[-1]
        was_inside = sign * (previous[axis] - bound) >= 0.0
        for point in polygon:
            inside = sign * (point[axis] - bound) >= 0.0
            if inside != was_inside:
                t = (bound - previous[axis]) / (point[axis] - previous[axis])
                clipped.append((previous[0] + t * (point[0] - previous[0]), previous[1] + t * (point[1] - previous[1])))
            if inside:
                clipped.append(point)
            previous, was_inside = point, inside
        if len(clipped) < 3:
            return None
        polygon = clipped
    return min(y for _, y in polygon)


@functools.lru_cache(maxsize=8)
def _level_to_calibrated(config: PerceptionConfig) -> list[list[float]]:
    """Level-frame ground -> image -> calibrated top-down -> ground: the same for every frame of a config."""
    return (top_down_to_ground(config) @ calibrated_warp(config) @ ground_to_image(config)).tolist()


def to_polar(forward: np.ndarray, left: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rover-frame points [m] -> (distance [m], angle [rad], left positive)."""
    return np.hypot(forward, left), np.arctan2(left, forward)


def rover_to_world(forward: np.ndarray, left: np.ndarray, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Rotate rover-frame points [m] by the yaw and translate by the position: world (x, y) [m]."""
    yaw = math.radians(pose.yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    return pose.x + forward * c - left * s, pose.y + forward * s + left * c


def world_to_rover(x: np.ndarray, y: np.ndarray, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`rover_to_world`: world (x, y) [m] -> rover-frame (forward, left) [m]."""
    yaw = math.radians(pose.yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    dx, dy = x - pose.x, y - pose.y
    return dx * c + dy * s, -dx * s + dy * c


class Perceiver:
    """Applies the configured thresholds and the pose-aware ground warp to camera frames."""

    def __init__(self, config: PerceptionConfig, mapping: MappingConfig | None = None):
        self.config = config
        mapping = mapping or MappingConfig()
        self.world_size = mapping.world_size
        # The lattice points are placed in 0.5 m units: truncated they give the quarter-cells (used with
        # mapping.wall_part_share), and halved by a shift the cells (doubling a float is exact: the same cells).
        self._parts = mapping.wall_part_share > 0
        self._terrain = (np.array(config.terrain_low, np.uint8), np.array(config.terrain_high, np.uint8))
        self._shade = (np.array(config.shade_low, np.uint8), self._terrain[1])
        side = 2 * config.shade_reach + 1
        self._shade_kernel = np.ones((side, side), np.uint8) if config.shade_reach > 0 else None
        # With the same lower bound in every channel and no upper one (as shipped), both floor masks are
        # thresholds of each pixel's darkest channel: one pass instead of two three-channel inRange calls.
        self._darkest_bounds = None
        if (len(set(config.terrain_low)) == 1 and len(set(config.shade_low)) == 1
                and tuple(config.terrain_high) == (255, 255, 255)):
            self._darkest_bounds = (config.terrain_low[0] - 1, config.shade_low[0] - 1)  # threshold keeps > bound
        self._rock = (np.array(config.rock_low, np.uint8), np.array(config.rock_high, np.uint8))
        self._td_to_ground = top_down_to_ground(config)
        rows, cols = np.mgrid[0:TOP_DOWN_HEIGHT, 0:TOP_DOWN_WIDTH]
        forward = self._td_to_ground[0, 1] * rows + self._td_to_ground[0, 2]
        left = self._td_to_ground[1, 0] * cols + self._td_to_ground[1, 2]
        dists, angles = to_polar(forward, left)
        self.grid = PixelGrid(dists.astype(np.float32).ravel(), angles.astype(np.float32).ravel())
        # The mapping lattice: every map_stride-th top-down pixel within map_range, as flat
        # top-down indices and their rover-frame forward + 1j·left [m] (so that a complex
        # multiply by the heading rotates them into the world frame).
        stride = config.map_stride
        lattice = np.zeros((TOP_DOWN_HEIGHT, TOP_DOWN_WIDTH), bool)
        lattice[::stride, ::stride] = True
        self._lattice = np.flatnonzero(lattice & (dists <= config.map_range))
        self._lattice_points = (forward + 1j * left).ravel()[self._lattice].astype(np.complex64)
        self._lattice_points *= np.complex64(2.0)
        near = max(float(forward.min()), config.camera_forward + 0.05)
        # The top-down view's ground corners (forward, left) [m], in order around the quadrilateral.
        far, left_edge, right_edge = float(forward.max()), float(left.max()), float(left.min())
        self._footprint = ((far, left_edge), (far, right_edge), (near, right_edge), (near, left_edge))
        self._td_to_ground_rows = self._td_to_ground.tolist()
        self._cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray, int]] = {}

    def homographies(self, pose: Pose) -> tuple[np.ndarray, np.ndarray, int]:
        """(image -> ground [m], top-down -> image, first image row the top-down view samples)
        for the pose's pitch and roll, cached for pitch and roll quantised to tilt_quantum."""
        step = self.config.tilt_quantum
        pitch, roll = signed_angle(pose.pitch), signed_angle(pose.roll)
        if not self.config.pose_aware:
            pitch = roll = 0.0
        key = (round(pitch / step), round(roll / step)) if step > 0 else None
        cached = self._cache.get(key) if key is not None else None
        if cached is not None:
            return cached
        if key is not None:
            pitch, roll = key[0] * step, key[1] * step
        to_ground = _image_to_ground_rows(self.config, pitch, roll)
        to_image = _inverse3(to_ground)
        td_to_image = _product3(to_image, self._td_to_ground_rows)
        result = (np.array(to_ground), np.array(td_to_image), self._first_row(to_image))
        if key is not None:
            if len(self._cache) >= 4096:
                self._cache.clear()
            self._cache[key] = result
        return result

    def _first_row(self, to_image: list[list[float]]) -> int:
        """Topmost image row inside the top-down view's ground footprint (its quadrilateral clipped to the image).

        Plain floats (a cache miss runs on cold caches, where OpenCV's polygon calls cost 30 us)."""
        quad = []
        for forward, left in self._footprint:
            u, v, w = (row[0] * forward + row[1] * left + row[2] for row in to_image)
            quad.append((u / w, v / w))
        top = _clipped_top(quad, IMAGE_WIDTH - 1, IMAGE_HEIGHT - 1)
        return 0 if top is None else min(max(math.floor(top) - 1, 0), IMAGE_HEIGHT - 1)

    def terrain_mask(self, image: np.ndarray, first_row: int = 0) -> np.ndarray:
        """0/255 uint8 mask of the floor in an RGB image's rows from ``first_row`` down: within
        terrain_low..terrain_high, or in shade (within shade_low..terrain_high) with such a pixel
        within shade_reach px, rows above first_row included (the same mask as the whole image's).

        As shade_low <= terrain_low, the bright floor is in shade's range and in its own dilation,
        so the mask is shade's range within the bright floor's dilation."""
        if self._shade_kernel is None:
            return cv2.inRange(image[first_row:], *self._terrain)
        top = max(first_row - self.config.shade_reach, 0)
        rows = image[top:]
        if self._darkest_bounds is None:
            bright, shaded = cv2.inRange(rows, *self._terrain), cv2.inRange(rows, *self._shade)
        else:
            # Each row's bytes eroded by three, anchored at the first: at byte 3·u the darkest channel of pixel u.
            height = rows.shape[0]
            eroded = cv2.erode(rows.reshape(height, -1), _CHANNEL_RUN, anchor=(0, 0))
            darkest = cv2.extractChannel(eroded.reshape(rows.shape), 0)
            bright, shaded = (cv2.threshold(darkest, bound, 255, cv2.THRESH_BINARY)[1]
                              for bound in self._darkest_bounds)
        return cv2.bitwise_and(shaded, cv2.dilate(bright, self._shade_kernel))[first_row - top:]

    def warp(self, image: np.ndarray, pose: Pose) -> np.ndarray:
        """The camera image warped to the top-down view for this pose (for display)."""
        _, td_to_image, _ = self.homographies(pose)
        return cv2.warpPerspective(image, td_to_image, (TOP_DOWN_WIDTH, TOP_DOWN_HEIGHT),
                                   flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)

    def perceive(self, image: np.ndarray, pose: Pose) -> Perception:
        """Classify one (160, 320, 3) RGB uint8 frame taken at ``pose``."""
        cfg = self.config
        to_ground, td_to_image, first_row = self.homographies(pose)
        ground = image[first_row:]  # rows above never reach the top-down view
        terrain = self.terrain_mask(image, first_row)
        rock = cv2.inRange(ground, *self._rock)
        # Labels 1 + 2·terrain/255 + rock/255 (masks are 0/255): 1 obstacle, 2 rock, 3 navigable (4, both,
        # cannot happen with terrain's bright blue and rock's dark blue); 0 = outside the view. One
        # addWeighted, exact (its float error is some 1e-7 before rounding): a frame's every distinct
        # OpenCV call costs microseconds on the caches another program left, more than its arithmetic.
        labels_image = np.zeros((IMAGE_HEIGHT, IMAGE_WIDTH), np.uint8)
        cv2.addWeighted(terrain, 2.0 / 255.0, rock, 1.0 / 255.0, 1.0, dst=labels_image[first_row:])
        labels = cv2.warpPerspective(labels_image, td_to_image, (TOP_DOWN_WIDTH, TOP_DOWN_HEIGHT),
                                     flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP, borderValue=0)
        flat = labels.ravel()
        # Each channel of the labels against its class code: two calls instead of three compares and a merge.
        vision = cv2.compare(cv2.cvtColor(labels, cv2.COLOR_GRAY2RGB), _VISION_CODES, cv2.CMP_EQ)
        perception = Perception(vision_image=vision, labels=labels, grid=self.grid, viewpoint=(pose.x, pose.y))
        tilt = max(abs(signed_angle(pose.pitch)), abs(signed_angle(pose.roll)))
        if tilt <= cfg.max_tilt:
            perception.mapped = True
            perception.origin = (pose.x, pose.y)
            perception.lattice = MappedLattice(flat.take(self._lattice), *self._lattice_places(pose),
                                               self.world_size, self._parts)
        if cv2.countNonZero(rock) >= cfg.rock_min_pixels:
            self._locate_rocks(rock, terrain, first_row, to_ground, pose, perception)
        return perception

    def _lattice_places(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """(x2, y2) of every lattice point, as :class:`MappedLattice` takes them: 2·(world + 1 m) truncated.

        :func:`rover_to_world` as one complex multiply-add (in 0.5 m units), 1 m added so that
        truncation is floor() for anything above -1 m (and lands at most at -1 below: off-map either
        way). All lattice points, in view or not: selecting the ~60% in view first costs more than it saves.
        """
        yaw = math.radians(pose.yaw)
        world = self._lattice_points * np.complex64(complex(math.cos(yaw), math.sin(yaw)))
        world += np.complex64(complex(2.0 * (pose.x + 1.0), 2.0 * (pose.y + 1.0)))
        return world.real.astype(np.int64), world.imag.astype(np.int64)

    def _locate_rocks(self, rock: np.ndarray, terrain: np.ndarray, first_row: int, to_ground: np.ndarray,
                      pose: Pose, perception: Perception) -> None:
        """Each yellow blob ranged on the ground, or dropped.

        A sample lies on the floor, so where the floor is visible right under a blob (at least
        rock_ground_share of the rock_ground_rows image rows below it are terrain), its base (lowest
        row, centroid column) projects onto the ground where it lies. Where it is not (the blob sits
        on a wall, or something nearer hides its foot), the base would project past the rock, and
        the blob's width (``rock_size`` across that many pixels) ranges it instead; one narrower than
        rock_width_min_px is dropped, as a pixel's error there is a metre's. A blob above the horizon
        is dropped. One whose base lies beyond rock_range on the ground is not mapped (the rock can
        only be farther than where its lowest pixel meets the ground), but its width still ranges it
        as a target to drive towards (rock_dist / rock_angle), so the rover closes in until its foot
        is in range: a sample on a wall's slope far off is seen no other way. A base more than twice
        as far as the width says is a sample above the floor, ranged by its width. ``rock`` and
        ``terrain`` are masks of the image rows from ``first_row`` down."""
        cfg = self.config
        count, _, stats, centroids = cv2.connectedComponentsWithStats(rock, connectivity=8)
        # The homography's w changes sign at the horizon; the image's bottom centre is ground in front.
        front = to_ground[2] @ np.array([(IMAGE_WIDTH - 1) / 2, IMAGE_HEIGHT - 1, 1.0])
        rows = terrain.shape[0]
        best = None
        for label in range(1, count):
            left_px, top, width, height, area = stats[label]
            if area < cfg.rock_min_pixels:
                continue
            bottom = top + height  # first row below the blob, in the mask's rows
            u = centroids[label, 0]
            g = to_ground @ np.array([u, first_row + bottom - 0.5, 1.0])
            if g[2] * front <= 0:
                continue  # at or above the horizon
            forward, left = g[0] / g[2], g[1] / g[2]
            base_in_range = math.hypot(forward, left) <= cfg.rock_range
            under = terrain[bottom:bottom + cfg.rock_ground_rows, left_px:left_px + width]
            ground_seen = bottom >= rows or cv2.countNonZero(under) >= cfg.rock_ground_share * under.size
            by_size = cfg.focal_px * cfg.rock_size / width
            if not base_in_range or not ground_seen or math.hypot(forward - cfg.camera_forward, left) > 2.0 * by_size:
                if width < cfg.rock_width_min_px:
                    continue
                bearing = math.atan2((IMAGE_WIDTH - 1) / 2 - u, cfg.focal_px)
                forward = cfg.camera_forward + by_size * math.cos(bearing)
                left = by_size * math.sin(bearing)
            dist, angle = to_polar(np.float64(forward), np.float64(left))
            if dist > cfg.rock_range:
                continue
            if base_in_range:
                wx, wy = rover_to_world(forward, left, pose)
                perception.rocks_world.append((float(wx), float(wy)))
            if best is None or dist < best[0]:
                best = (float(dist), float(angle))
        if best is not None:
            perception.rock_dist, perception.rock_angle = best


@dataclass
class LocatedRock:
    """A rock seen one or more times; its position is the mean of its sightings.

    It counts as located (:meth:`WorldMap.rock_positions`) only once its sightings agree and were
    taken from more than one place: a mis-ranged blob lands somewhere else from each viewpoint,
    a rock on the floor lands on itself from all of them."""

    x: float  # [m] world x
    y: float  # [m] world y
    sightings: int = 1
    spread: float = 0.0  # [m] RMS distance of the sightings from their mean
    baseline: float = 0.0  # [m] farthest viewpoint of a sighting from the first one
    first_view: tuple[float, float] | None = None  # [m] world (x, y) of the rover at the first sighting
    _square_sum: float = field(default=0.0, repr=False)  # [m^2] the sightings' sum of x^2 + y^2, for the spread

    def __post_init__(self):
        self._square_sum = self.sightings * (self.x * self.x + self.y * self.y)

    def add(self, x: float, y: float, viewpoint: tuple[float, float] | None) -> None:
        """Merge one more sighting at world (x, y) [m], taken from ``viewpoint`` (None: unknown)."""
        n = self.sightings
        self.x = (self.x * n + x) / (n + 1)
        self.y = (self.y * n + y) / (n + 1)
        self.sightings = n + 1
        self._square_sum += x * x + y * y
        self.spread = math.sqrt(max(self._square_sum / self.sightings - self.x * self.x - self.y * self.y, 0.0))
        if viewpoint is not None:
            if self.first_view is None:
                self.first_view = viewpoint
            else:
                self.baseline = max(self.baseline, math.dist(viewpoint, self.first_view))


# [cells] the narrowest window WorldMap.add redraws (OpenCV reads an array of up to 4 values as a scalar)
_MIN_WINDOW = 8


class WorldMap:
    """Per-cell evidence of navigable ground, obstacles and rocks on the 1 m world grid.

    ``evidence[..., 0]`` obstacle, ``[..., 1]`` rock, ``[..., 2]`` navigable, row = world y,
    col = world x. Each mapped frame adds, for every cell it sees, the *share* of that cell's
    visible ground points that were navigable to the navigable channel and the rest to the
    obstacle channel: one frame is worth one vote per cell, so the two channels are in the
    same unit and compare directly. A vote is weighted by how near the cell is (``vote_range``):
    near ground is seen sharply, far ground smeared by the warp. A cell is navigable when its
    navigable evidence is positive and at least its obstacle evidence; obstacle when obstacle
    evidence is larger; unknown when neither channel has evidence.

    With mapping.wall_part_share > 0 the same votes are also gathered per 0.5 m quarter-cell
    (:attr:`part_evidence`, from every mapping.wall_part_every-th frame that brings quarters), and a
    cell with a quarter whose floor share is below wall_part_share is not navigable (map_bw counts a
    cell as floor only when the whole of it is).

    The decision plans on a second set of the same evidence, :attr:`drive_evidence`, weighed and
    faded by its own mapping.drive_* law.

    The map image is redrawn only in the band of rows a frame voted in, not whole every frame
    (it is drawn for every telemetry's inset); writing through :attr:`evidence` makes the next
    image a whole redraw.
    """

    def __init__(self, size: int = 200, mapping: MappingConfig | None = None):
        self.size = size
        self.mapping = mapping or MappingConfig(world_size=size)
        # Stored channel-first so each channel is contiguous; ``evidence`` is the (size, size, 3) view.
        # Both evidence sets (and the quarter-cells' obstacle and navigable evidence on the (2·size)²
        # grid, for wall_part_share only) in one buffer, so that a frame's votes land with one scatter.
        cells = size * size
        parts = self.mapping.wall_part_share > 0
        self._store = np.zeros(6 * cells + (8 * cells if parts else 0), np.float32)
        self._all_planes = self._store[:6 * cells].reshape(6, size, size)
        self._planes, self._drive_planes = self._all_planes[:3], self._all_planes[3:]
        self._part_planes = self._store[6 * cells:].reshape(2, 2 * size, 2 * size) if parts else None
        self._evidence = self._planes.transpose(1, 2, 0)
        # Flat offsets of the planes a vote lands in: navigable of both sets, then obstacle of both;
        # then a quarter's navigable and obstacle.
        self._vote_planes = np.array([[2 * cells], [5 * cells], [0], [3 * cells]], np.int64)
        self._part_offsets = np.array([[10 * cells], [6 * cells]], np.int64)
        self._law: tuple[MappingConfig, np.ndarray, np.ndarray] | None = None  # _vote_law()'s cache
        self._image = np.zeros((size, size, 3), np.uint8)
        self._navigable = np.zeros((size, size), np.uint8)
        # 0/255 per cell: a quarter of it walled (wall_part_share), updated where quarters get votes
        self._walled_cells = np.zeros((size, size), np.uint8) if parts else None
        self._part_frames = 0  # frames that brought quarters: every wall_part_every-th of them votes
        self._redraw_all = False
        self._changed_rows = (0, size)  # changed_rows(): rows redrawn since it was last asked for
        self._ground_cells: int | None = 0  # ground_cells(), kept up to date by add(); None: count anew
        self.rocks: list[LocatedRock] = []
        self._located: list[LocatedRock] | None = None  # located_rocks(), until the next sighting

    @property
    def evidence(self) -> np.ndarray:
        """(size, size, 3) float32 channels obstacle, rock, navigable, writable: the next
        :meth:`image` is redrawn whole, since the caller may have written. Readers that need no
        redraw use :attr:`votes`."""
        self._redraw_all = True
        self._ground_cells = None
        return self._evidence

    @property
    def votes(self) -> np.ndarray:
        """:attr:`evidence` read-only."""
        view = self._evidence.view()
        view.flags.writeable = False
        return view

    def add(self, perception: Perception) -> None:
        """Accumulate one frame's evidence and merge its rock sightings."""
        seen = perception.floor_shares(self.size)
        if seen is not None:
            cells, share = seen.flat, seen.share
            falloff, weights = self._vote_law()
            distance = self._distance(seen, perception.origin)
            # Per evidence set, vote = exp(-distance / scale) (1 without an origin): navigable gets
            # vote·share and obstacle weight·vote·(1 - share); all four planes in one scatter.
            votes = np.empty((4, cells.size))
            if distance is None:
                votes[:2] = 1.0
            else:
                np.exp(np.multiply(falloff, distance, out=votes[:2]), out=votes[:2])
            np.multiply(votes[:2], weights, out=votes[2:])
            votes[2:] *= 1.0 - share
            votes[:2] *= share
            # the window of cells the frame votes in, at least _MIN_WINDOW wide: the image is redrawn there only
            rows = slice(int(seen.rows[0]), int(seen.rows[-1]) + 1)
            left = max(min(int(seen.cols.min()), self.size - _MIN_WINDOW), 0)
            cols = slice(left, max(int(seen.cols.max()) + 1, left + _MIN_WINDOW))
            index, votes = (cells + self._vote_planes).reshape(-1), votes.reshape(-1)
            parts_voted = self._part_vote_due(perception)
            if parts_voted:  # the quarters' votes join the same scatter
                index, votes = self._with_part_votes(perception, falloff[0, 0], index, votes)
            window = self._planes[2, rows, cols]
            before = cv2.countNonZero(window) if self._ground_cells is not None else 0
            self._store[index] += votes
            if self._ground_cells is not None:
                self._ground_cells += cv2.countNonZero(window) - before
            if parts_voted:
                self._walled_cells[rows, cols] = self._walled(rows, cols)
            self._draw(rows, cols, rocks=False)
        for x, y in perception.rocks_world:
            self.add_rock(x, y, perception.viewpoint)

    def _part_vote_due(self, perception: Perception) -> bool:
        """Whether this frame's quarters vote: with wall_part_share on, every wall_part_every-th frame
        that brings any (counted per map, so a fresh map starts afresh)."""
        if self._part_planes is None or not perception.brings_quarters(self.size):
            return False
        self._part_frames += 1
        return (self._part_frames - 1) % self.mapping.wall_part_every == 0

    def _vote_law(self) -> tuple[np.ndarray, np.ndarray]:
        """(2, 1) columns for the reported and the drive evidence: -1 / vote scale (0 for no fading),
        obstacle weight; rebuilt when :attr:`mapping` is replaced."""
        if self._law is None or self._law[0] is not self.mapping:
            m = self.mapping
            falloff = [[-1.0 / scale if scale > 0 else 0.0] for scale in (m.vote_range, m.drive_vote_range)]
            self._law = (m, np.array(falloff), np.array([[m.obstacle_weight], [m.drive_obstacle_weight]]))
        return self._law[1], self._law[2]

    @staticmethod
    def _distance(seen: FloorShares, origin: tuple[float, float] | None) -> np.ndarray | None:
        """[m] from the rover to each seen cell's centre (None without an origin): a vote weighs
        exp(-distance / vote_range)."""
        if origin is None:
            return None
        return np.hypot(seen.cols + (0.5 - origin[0]), seen.rows + (0.5 - origin[1]))

    def _with_part_votes(self, perception: Perception, falloff: float, index: np.ndarray,
                         votes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The cells' flat store indices and votes followed by the quarters': a quarter's navigable
        evidence gets vote·share and its obstacle evidence vote·(1 - share), faded as the cells' votes
        (a point's quarter lies in its cell, so in the cells' rows)."""
        seen = perception.floor_shares(self.size, quarters=True)
        if seen is None:
            return index, votes
        parts, share = seen.flat, seen.share
        fade = np.empty((2, parts.size))
        if perception.origin is None:
            fade[0] = 1.0
        else:
            dx, dy = (lines * 0.5 for lines in (seen.cols, seen.rows))  # [m] the quarters' centres
            for centres, at in ((dx, perception.origin[0]), (dy, perception.origin[1])):
                centres += 0.25
                centres -= at
            dx *= dx
            dy *= dy
            dx += dy
            np.exp(np.sqrt(dx, out=dx) * falloff, out=fade[0])
        np.multiply(fade[0], 1.0 - share, out=fade[1])
        fade[0] *= share
        return (np.concatenate((index, (parts + self._part_offsets).reshape(-1))),
                np.concatenate((votes, fade.reshape(-1))))

    @property
    def part_evidence(self) -> np.ndarray | None:
        """(2·size, 2·size, 2) float32 obstacle and navigable evidence per 0.5 m quarter-cell (row = 2·y),
        read-only; None unless mapping.wall_part_share is set."""
        if self._part_planes is None:
            return None
        view = self._part_planes.transpose(1, 2, 0).view()
        view.flags.writeable = False
        return view

    def _walled(self, rows: slice, cols: slice) -> np.ndarray:
        """0/255 uint8 per cell of the window: a quarter of it has a floor share below wall_part_share
        (with that rule on)."""
        share = self.mapping.wall_part_share
        obs, nav = (plane[2 * rows.start:2 * rows.stop, 2 * cols.start:2 * cols.stop] for plane in self._part_planes)
        # floor share < s  <=>  nav·(1 - s) < s·obs; never true of an unseen quarter
        walled = cv2.compare(cv2.multiply(obs, share / (1.0 - share)), nav, cv2.CMP_GT)
        # Any of a cell's 2x2 quarters: the larger of its two rows, then a pair of bytes read as one.
        pairs = cv2.max(walled[0::2], walled[1::2])
        return cv2.compare(pairs.view(np.uint16), 0, cv2.CMP_NE)

    def add_rock(self, x: float, y: float, viewpoint: tuple[float, float] | None = None) -> None:
        """Merge a sighting [m], taken with the rover at ``viewpoint`` (world x, y [m]; None: unknown),
        into the nearest rock within rock_merge_radius of its mean, else add one."""
        xi, yi = int(math.floor(x)), int(math.floor(y))
        if 0 <= xi < self.size and 0 <= yi < self.size:
            self._planes[1, yi, xi] += 1.0
            self._draw(slice(yi, yi + 1))
        self._located = None
        radius = self.mapping.rock_merge_radius
        nearest = min(self.rocks, key=lambda r: (r.x - x) ** 2 + (r.y - y) ** 2, default=None)
        if nearest is not None and (nearest.x - x) ** 2 + (nearest.y - y) ** 2 <= radius * radius:
            nearest.add(x, y, viewpoint)
        else:
            self.rocks.append(LocatedRock(x, y, first_view=viewpoint))

    def located_rocks(self) -> list[LocatedRock]:
        """The rocks that count as located: seen rock_min_sightings times, from viewpoints at least
        rock_min_baseline apart, their sightings within rock_max_spread (RMS) of their mean; and of
        those within rock_exclusion_radius of each other only the most seen (samples lie farther
        apart: the others are the same rock mis-ranged from some viewpoints)."""
        if self._located is not None:
            return list(self._located)
        m = self.mapping
        candidates = [r for r in self.rocks if r.sightings >= m.rock_min_sightings
                      and r.baseline >= m.rock_min_baseline and r.spread <= m.rock_max_spread]
        located: list[LocatedRock] = []
        for rock in sorted(candidates, key=lambda r: -r.sightings):
            if all(math.hypot(rock.x - other.x, rock.y - other.y) >= m.rock_exclusion_radius for other in located):
                located.append(rock)
        self._located = located
        return list(located)

    def rock_positions(self) -> list[tuple[float, float]]:
        """World (x, y) [m] of the located rocks (:meth:`located_rocks`)."""
        return [(r.x, r.y) for r in self.located_rocks()]

    def ground_cells(self) -> int:
        """Cells with any navigable evidence (``votes[..., 2] > 0``), counted as :meth:`add` votes."""
        if self._ground_cells is None:
            self._ground_cells = cv2.countNonZero(self._planes[2])
        return self._ground_cells

    def navigable_mask(self) -> np.ndarray:
        """(size, size) bool, row = y: navigable evidence > 0 and >= obstacle evidence (and, with
        mapping.wall_part_share, no quarter of the cell walled)."""
        obs, _, nav = self._planes
        mask = (nav > 0) & (nav >= obs)
        return mask if self._walled_cells is None else mask & (self._walled_cells == 0)

    def obstacle_mask(self) -> np.ndarray:
        """(size, size) bool, row = y: obstacle evidence exceeds navigable evidence."""
        return self._planes[0] > self._planes[2]

    def known_mask(self) -> np.ndarray:
        """(size, size) bool, row = y: any navigable or obstacle evidence (the rest is unknown)."""
        return (self._planes[0] > 0) | (self._planes[2] > 0)

    def certainty(self) -> np.ndarray:
        """(size, size) float32 frames' worth of votes per cell, each weighted by nearness as the evidence is."""
        return self._planes[2] + self._planes[0] * (1.0 / self.mapping.obstacle_weight)

    @property
    def drive_evidence(self) -> np.ndarray:
        """(size, size, 3) float32, writable: the evidence the decision plans on, in the channels of
        :attr:`evidence` (rock unused), votes weighed by mapping.drive_obstacle_weight and faded
        by mapping.drive_vote_range. Not drawn: the map that is drawn and scored is :attr:`evidence`."""
        return self._drive_planes.transpose(1, 2, 0)

    def drive_certainty(self) -> np.ndarray:
        """:meth:`certainty` of :attr:`drive_evidence`."""
        return self._drive_planes[2] + self._drive_planes[0] * (1.0 / self.mapping.drive_obstacle_weight)

    def image(self) -> np.ndarray:
        """The map as uint8 (size, size, 3), row = world y, col = world x; channels obstacle, rock, navigable.

        Only the winning class of a cell is drawn, brightness 1..255 for evidence 0..MAP_FULL_VOTES
        (more is drawn at 255), so :func:`rover.supporting_functions.navigable_cells` on this
        image gives exactly :meth:`navigable_mask`.
        """
        return self.image_with_navigable()[0].copy()

    def image_with_navigable(self) -> tuple[np.ndarray, np.ndarray]:
        """(:meth:`image`, its navigable channel: nonzero exactly on the navigable cells), as
        read-only views of the map's own image: no copy, valid until the next :meth:`add`."""
        if self._redraw_all:
            self._redraw_all = False
            self._draw(slice(0, self.size))
        image, navigable = self._image.view(), self._navigable.view()
        image.flags.writeable = navigable.flags.writeable = False
        return image, navigable

    def changed_rows(self) -> tuple[int, int]:
        """Rows low..high of :meth:`image_with_navigable`'s image outside which it is the same as when
        this was last asked for (all of them the first time): the rows redrawn in between. For one
        reader (the controller's insets): asking starts the next interval."""
        if self._redraw_all:
            self._redraw_all = False
            self._draw(slice(0, self.size))
        rows, self._changed_rows = self._changed_rows, (self.size, 0)
        return rows

    def _draw(self, rows: slice, cols: slice = slice(None), *, rocks: bool = True) -> None:
        """Redraw a window of the image from its evidence (a frame votes within one; OpenCV on the
        window costs less than numpy's fancy indexing of the frame's few hundred cells).
        ``rocks=False`` leaves the rock channel, which only :meth:`add_rock` changes."""
        low, high = self._changed_rows
        self._changed_rows = (min(low, rows.start), max(high, rows.stop))
        obs, rock, nav = (plane[rows, cols] for plane in self._planes)
        image = self._image[rows, cols]
        nav_wins = cv2.compare(nav, obs, cv2.CMP_GE)  # evidence is never NaN: obstacle wins elsewhere
        if self._walled_cells is not None:
            nav_wins = cv2.subtract(nav_wins, self._walled_cells[rows, cols])  # 0/255 masks: nav_wins and not walled
        image[..., 0] = cv2.subtract(_scaled(obs, MAP_FULL_VOTES[0]), nav_wins)  # 0 where nav_wins is 255
        navigable = cv2.bitwise_and(_scaled(nav, MAP_FULL_VOTES[2]),
                                    cv2.bitwise_and(nav_wins, cv2.compare(nav, 0.0, cv2.CMP_GT)))
        image[..., 2] = navigable
        self._navigable[rows, cols] = navigable
        if rocks:
            image[..., 1] = cv2.bitwise_and(_scaled(rock, MAP_FULL_VOTES[1]), cv2.compare(rock, 0.0, cv2.CMP_GT))


def _scaled(votes: np.ndarray, full: float) -> np.ndarray:
    """uint8 brightness 1..255 for evidence 0..full (more saturates)."""
    return cv2.convertScaleAbs(votes, alpha=254.0 / full, beta=1.0)
