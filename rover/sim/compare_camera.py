"""How close the rendered camera is to Unity's: real recorded frames against frames rendered at their logged poses.

Both frames are classified with the controller's own floor mask under the shipped config
(rover/config.py; Perceiver.terrain_mask: floor at terrain_low, and shaded floor at shade_low
within shade_reach px of it), the way the controller sees them: the rendered frame goes through
the simulator's JPEG (quality 75) and both are decoded by the controller's decoder. Pixels that either frame shows
as a rock sample are left out (samples in a recording are not where the renderer would put
them). Per frame that gives the navigable IoU and the pixel agreement; over the frames, the
navigable share of *open floor* (ground more than 1.5 m from a wall, in plain view) in each,
and the whole-pixel image shift that would make the two agree best.

The functions are pure over plain data; ``benchmarks/sim_vs_real.py`` is the command.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from rover.config import PerceptionConfig
from rover.perception import Perceiver, color_thresh, signed_angle
from rover.protocol import decode_jpeg
from rover.recording import RecordedFrame, read_recording
from rover.sim.camera import _TO_OPENCV, CameraPose, Renderer, body_rotation, camera_pose
from rover.sim.dynamics import BodyState, SimParams, settle
from rover.sim.world import World
from rover.supporting_functions import encode_jpeg_b64

OPEN_FLOOR_CLEARANCE = 1.5  # [m] issue 10: open floor is more than this from a wall
OPEN_FLOOR_RANGE = 16.0  # [m] farthest ground counted as open floor (the controller maps out to 16 m)
ROCK_MARGIN = 2  # [px] rock masks are grown by this much: a sample's JPEG fringe is neither floor nor wall
MAX_SHIFT = 3  # [px] best_shift_px searches shifts up to this in each direction
MIN_FRAMES = 300  # issue 10: an even subsample of at least this many frames
NEAR_WALL = 2.0  # [m] frames with the rover origin closer than this to a wall are reported apart too


@dataclass(frozen=True)
class FramePair:
    """One real frame, the frame rendered at its logged pose, and what the metrics need of them."""

    real: np.ndarray  # (160, 320, 3) uint8 RGB
    sim: np.ndarray  # (160, 320, 3) uint8 RGB, after the simulator's JPEG
    open_floor: np.ndarray  # (160, 320) bool: pixels showing ground > 1.5 m from a wall in plain view


@dataclass(frozen=True)
class FrameScore:
    """The per-frame figures of one :class:`FramePair` (navigable = the controller's floor mask)."""

    nav_iou: float  # |real nav & sim nav| / |real nav | sim nav| over the pixels left in
    agreement: float  # share of the pixels left in that both frames classify alike (navigable or not)
    open_real: int  # open-floor pixels navigable in the real frame
    open_sim: int  # ... in the rendered one
    open_total: int  # open-floor pixels left in
    rover_clearance: float = math.inf  # [m] the rover origin's distance from the nearest wall


def even_subsample(count: int, wanted: int) -> np.ndarray:
    """Indices of ``wanted`` frames spread evenly over ``count`` (all of them when there are fewer)."""
    if count <= wanted:
        return np.arange(count)
    return np.unique(np.linspace(0, count - 1, wanted).round().astype(int))


def logged_body(frame: RecordedFrame, world: World, params: SimParams) -> BodyState:
    """The rover body at a logged pose: elevation from the terrain, attitude as logged (sim-facts §9)."""
    body = settle(BodyState(x=frame.x, z=frame.y, yaw=frame.yaw % 360.0), params, world)
    return replace(body, terrain_pitch=signed_angle(frame.pitch % 360.0), roll=signed_angle(frame.roll % 360.0))


def through_simulator_jpeg(image: np.ndarray, quality: int) -> np.ndarray:
    """What a controller decodes from the simulator's telemetry JPEG of a rendered frame."""
    import pybase64

    return decode_jpeg(pybase64.b64decode(encode_jpeg_b64(image, quality)))


def wall_clearance(world: World) -> np.ndarray:
    """(n, n) float32 [m]: distance of each fine cell from the nearest blocked one (walls and boulders)."""
    return cv2.distanceTransform((~world.blocked).astype(np.uint8), cv2.DIST_L2, 5) * np.float32(world.resolution)


class OpenFloor:
    """Which pixels of a pose's frame show open floor: the ground point the pixel's ray meets is more than
    1.5 m from a wall, within 16 m, and nothing blocked lies between it and the camera."""

    def __init__(self, world: World, width: int, height: int, focal: float, cx: float, cy: float,
                 steps: int = 48):
        self.world = world
        self.clearance = wall_clearance(world)
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        rays = np.stack([(u - cx) / focal, (v - cy) / focal, np.ones_like(u)], axis=-1)  # OpenCV camera axes
        self.body_rays = rays.reshape(-1, 3) @ _TO_OPENCV  # body axes (X forward, Y left, Z up)
        self.shape = (height, width)
        self.fractions = ((np.arange(steps) + 0.5) / steps)[:, None]  # points along each sight line

    def ground(self, pose: CameraPose, max_range: float = OPEN_FLOOR_RANGE) -> tuple[np.ndarray, ...]:
        """Pixels (flat indices) whose ray meets the floor plane within ``max_range`` in plain view (nothing
        blocked between it and the camera), with that point's distance ahead of the camera [m], world x, z [m]
        and distance from the nearest wall [m]."""
        level = self.body_rays @ body_rotation(pose.pitch, pose.roll).T
        down = -level[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            scale = np.where(down > 1e-6, pose.height / down, np.inf)  # the floor lies at height 0
        ahead, left = level[:, 0] * scale, level[:, 1] * scale
        pixels = np.flatnonzero(np.isfinite(scale) & (np.hypot(ahead, left) <= max_range))
        ahead, left = ahead[pixels], left[pixels]
        yaw = math.radians(pose.yaw)
        c, s = math.cos(yaw), math.sin(yaw)
        gx, gz = pose.x + ahead * c - left * s, pose.z + ahead * s + left * c
        inside = (gx >= 0) & (gz >= 0) & (gx < self.world.size) & (gz < self.world.size)
        pixels, ahead, gx, gz = pixels[inside], ahead[inside], gx[inside], gz[inside]
        line_x = pose.x + (gx - pose.x)[None, :] * self.fractions
        line_z = pose.z + (gz - pose.z)[None, :] * self.fractions
        in_view = ~self.world.is_blocked(line_x, line_z).any(axis=0)
        pixels, ahead, gx, gz = pixels[in_view], ahead[in_view], gx[in_view], gz[in_view]
        return pixels, ahead, gx, gz, self.clearance[self.world.cell(gx, gz)]

    def mask(self, pose: CameraPose) -> np.ndarray:
        pixels, _, _, _, clearance = self.ground(pose)
        result = np.zeros(self.shape[0] * self.shape[1], bool)
        result[pixels[clearance > OPEN_FLOOR_CLEARANCE]] = True
        return result.reshape(self.shape)


@functools.lru_cache(maxsize=4)
def _perceiver(perception: PerceptionConfig) -> Perceiver:
    return Perceiver(perception)


def score_pair(pair: FramePair, perception: PerceptionConfig) -> tuple[FrameScore, np.ndarray, np.ndarray,
                                                                       np.ndarray]:
    """The frame's figures, plus its real and rendered navigable masks and the pixels left in (all bool).

    Navigable is what the controller's perception calls floor under ``perception``
    (:meth:`rover.perception.Perceiver.terrain_mask`, its shaded-floor rule included)."""
    floor_mask = _perceiver(perception).terrain_mask
    real_nav, sim_nav = floor_mask(pair.real) > 0, floor_mask(pair.sim) > 0
    rock = (color_thresh(pair.real, perception.rock_low, perception.rock_high)
            | color_thresh(pair.sim, perception.rock_low, perception.rock_high))
    if ROCK_MARGIN and rock.any():
        rock = cv2.dilate(rock, np.ones((2 * ROCK_MARGIN + 1,) * 2, np.uint8))
    keep = rock == 0
    union = np.count_nonzero((real_nav | sim_nav) & keep)
    both = np.count_nonzero(real_nav & sim_nav & keep)
    kept = max(np.count_nonzero(keep), 1)
    agree = np.count_nonzero((real_nav == sim_nav) & keep)
    open_floor = pair.open_floor & keep
    score = FrameScore(nav_iou=both / union if union else 1.0, agreement=agree / kept,
                       open_real=int(np.count_nonzero(real_nav & open_floor)),
                       open_sim=int(np.count_nonzero(sim_nav & open_floor)),
                       open_total=int(np.count_nonzero(open_floor)))
    return score, real_nav, sim_nav, keep


def shift_iou_sums(real_nav: np.ndarray, sim_nav: np.ndarray, keep: np.ndarray,
                   max_shift: int = MAX_SHIFT) -> np.ndarray:
    """(2k+1, 2k+1, 2) navigable intersection and union counts with the rendered mask moved by (dy, dx)
    (index [dy + k, dx + k]), over the interior that every shift covers."""
    k = max_shift
    height, width = real_nav.shape
    real, kept = real_nav[k:height - k, k:width - k], keep[k:height - k, k:width - k]
    sums = np.zeros((2 * k + 1, 2 * k + 1, 2), np.int64)
    for dy in range(-k, k + 1):
        for dx in range(-k, k + 1):
            moved = sim_nav[k - dy:height - k - dy, k - dx:width - k - dx]
            sums[dy + k, dx + k, 0] = np.count_nonzero(real & moved & kept)
            sums[dy + k, dx + k, 1] = np.count_nonzero((real | moved) & kept)
    return sums


def best_shift(sums: np.ndarray) -> list[int]:
    """[dx, dy] [px] of the shift with the largest pooled navigable IoU (the rendered frame moved right, down)."""
    k = sums.shape[0] // 2
    iou = sums[..., 0] / np.maximum(sums[..., 1], 1)
    dy, dx = np.unravel_index(int(np.argmax(iou)), iou.shape)
    return [int(dx - k), int(dy - k)]


def summarise(scores: list[FrameScore], shift_sums: np.ndarray) -> dict:
    """The issue's camera figures over some frames' scores (one recording's, or all of them pooled)."""
    iou = np.array([s.nav_iou for s in scores])
    clear = np.array([s.rover_clearance for s in scores])
    open_total = sum(s.open_total for s in scores)
    return {
        "frames_compared": len(scores),
        "nav_iou_median": round(float(np.median(iou)), 4),
        "nav_iou_p10": round(float(np.percentile(iou, 10)), 4),
        "agreement_pct": round(100.0 * float(np.mean([s.agreement for s in scores])), 2),
        "open_floor_nav_share_real": round(100.0 * sum(s.open_real for s in scores) / max(open_total, 1), 2),
        "open_floor_nav_share_sim": round(100.0 * sum(s.open_sim for s in scores) / max(open_total, 1), 2),
        "best_shift_px": best_shift(shift_sums),
        # Not in issue 10's schema: where the misses come from (README, "How close the simulator is to Unity").
        "near_wall_frames_pct": round(100.0 * float(np.mean(clear < NEAR_WALL)), 1),
        "nav_iou_median_away_from_walls": round(float(np.median(iou[clear >= NEAR_WALL])), 4) if any(
            clear >= NEAR_WALL) else None,
    }


class CameraComparison:
    """Renders and scores frames of real recordings against one world; the world's tables are built once."""

    def __init__(self, world: World, perception: PerceptionConfig = PerceptionConfig(),
                 params: SimParams = SimParams(), renderer: Renderer | None = None):
        self.world = world
        self.perception = perception
        self.params = params
        self.renderer = renderer or Renderer(world)
        m = self.renderer.model
        self.open_floor = OpenFloor(world, m.width, m.height, m.focal, m.cx, m.cy)

    def pair(self, frame: RecordedFrame) -> FramePair:
        """The real frame and our render at its logged pose."""
        real = decode_jpeg(frame.image_path.read_bytes())
        pose = camera_pose(logged_body(frame, self.world, self.params), self.params)
        sim = through_simulator_jpeg(self.renderer.render(pose), self.renderer.model.jpeg_quality)
        return FramePair(real=real, sim=sim, open_floor=self.open_floor.mask(pose))

    def compare(self, frames: Iterable[RecordedFrame]) -> tuple[list[FrameScore], np.ndarray]:
        """Per-frame scores and the pooled shift sums over ``frames``."""
        scores, sums = [], np.zeros((2 * MAX_SHIFT + 1,) * 2 + (2,), np.int64)
        for frame in frames:
            score, real_nav, sim_nav, keep = score_pair(self.pair(frame), self.perception)
            row, col = self.world.cell(frame.x, frame.y)
            scores.append(replace(score, rover_clearance=float(self.open_floor.clearance[row, col])))
            sums += shift_iou_sums(real_nav, sim_nav, keep)
        return scores, sums

    def score_recording(self, recording_dir: Path, frames: int = MIN_FRAMES) -> tuple[int, list[FrameScore],
                                                                                  np.ndarray]:
        """(usable frames in the recording, per-frame scores, pooled shift sums) over an even subsample."""
        recording = read_recording(recording_dir)
        if not recording.frames:
            raise ValueError(f"{recording_dir}: no usable frames")
        chosen = [recording.frames[i] for i in even_subsample(len(recording.frames), frames)]
        scores, sums = self.compare(chosen)
        return len(recording.frames), scores, sums
