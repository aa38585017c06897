"""The rover camera: a 320x160 pinhole (sim-facts §1) rendered from the world's heightfield.

Rendering takes two steps, kept well under 2 ms a frame:

1. A *level* view (yaw only, slightly larger than the output) is ray-marched per image column,
   voxel-space style: sample the terrain at increasing depth along each column's vertical
   plane, project each sample's height to an image row, and let the running minimum of those
   rows decide occlusion. Each pixel takes the colour of the nearest sample that reaches its
   row. The costs are paid once where possible: colour and height sit in one 16-bit texture
   (one remap fetches both), mip-mapped so that far samples read small cached levels; the
   running minimum takes log2(samples) whole-array passes; and the sample a pixel shows comes
   from counting, per column, the samples that reach each row (a histogram and its cumulative
   sum) instead of a loop over rows. Only the part of the level view the output needs is marched.
2. Pitch and roll rotate the camera about its centre, which for a pinhole is exactly the
   homography K·R·K⁻¹ (cv2.warpPerspective).

Attitude conventions are those of sim-facts §9: body X forward, Y left, Z up; the body is
rotated about +Y by +pitch (nose down) and about +X by -roll (right side up); image
u = cx - f·Y/X, v = cy - f·Z/X.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import cv2
import numpy as np

from rover.sim.world import FLAT_TOLERANCE, World

SKY_TOP = (112, 106, 104)  # RGB at the top of the level view
SKY_HORIZON = (138, 131, 127)  # RGB at the horizon
SAMPLE_COLOUR = (168, 142, 14)  # RGB lit side of a sample (real frames: (151-174, 126-147, 10-18))


@dataclass(frozen=True)
class CameraModel:
    """Intrinsics of RecordCam and the render's sampling choices."""

    width: int = 320  # [px]
    height: int = 160  # [px]
    focal: float = 114.25  # [px] 80 / tan(35 deg), vertical FOV 70 deg
    cx: float = 159.5  # [px] principal point, 0-based pixel centres
    cy: float = 79.5  # [px]
    margin: int = 24  # [px] extra level-view border that pitch/roll can rotate into view
    nominal_height: float = 0.2095  # [m] camera above flat floor, SimParams.camera_up - origin_below_ground:
    # the near depth samples then fall one per image row on flat floor, as a pinhole sees it
    near_row_offset: float = 0.0625  # [px] near samples sit this far above their row's centre (float rounding
    # then cannot push one a row down, which would show every floor row one row's depth too far)
    far: float = 150.0  # [m] farthest terrain sample
    far_ratio: float = 1.04  # depth growth per sample beyond the per-row near samples
    jpeg_quality: int = 75
    # Colours darken with depth d as 1 - k (1 - exp(-d / L)): on open floor (> 2 m from walls, the real
    # recordings and the Udacity test_dataset together) real red runs 239 / 232 / 231 / 229 / 227 / 226 / 218
    # at 0-1 / 1-2 / 2-3 / 3-4 / 4-6 / 6-8 / 8-12 m ahead, the baked floor alone 239 / 235 / 236 / 235 / 235 /
    # 233 / 226: 0-3.5 % more darkening, levelling off past 5 m (`python benchmarks/sim_vs_real.py`). Not the
    # scene's fog (RenderSettings: exponential squared, density 0.005 [A]: 0.6 % at 16 m), and not the terrain
    # shader's view terms (built-in Standard, every splat's smoothness and metallic 0 [A]: its Disney diffuse would
    # brighten grazing floor over +-90 deg of the sun's back, which the real frames do not show; README).
    depth_darkening: float = 0.035  # k
    depth_darkening_range: float = 2.5  # [m] L

    @property
    def intrinsics(self) -> np.ndarray:
        return np.array([[self.focal, 0, self.cx], [0, self.focal, self.cy], [0, 0, 1]], np.float64)


@dataclass(frozen=True)
class CameraPose:
    """Camera centre in the world and the body attitude (telemetry angles, signed degrees)."""

    x: float  # [m] world x
    z: float  # [m] world z
    height: float  # [m] world up
    yaw: float  # [deg] CCW from +x
    pitch: float = 0.0  # [deg] + nose down
    roll: float = 0.0  # [deg] + right side up


def body_rotation(pitch_deg: float, roll_deg: float) -> np.ndarray:
    """Body -> level frame rotation (X forward, Y left, Z up): R_Y(+pitch) · R_X(-roll)."""
    p, r = math.radians(pitch_deg), math.radians(-roll_deg)
    rot_y = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rot_x = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    return rot_y @ rot_x


# Body axes (X forward, Y left, Z up) -> OpenCV camera axes (x right, y down, z forward).
_TO_OPENCV = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], np.float64)


def _running_min(values: np.ndarray) -> np.ndarray:
    """np.minimum.accumulate down axis 0 in log2(rows) whole-array passes (accumulate walks row by row)."""
    current, scratch = values, np.empty_like(values)
    step = 1
    while step < len(current):
        scratch[:step] = current[:step]
        np.minimum(current[step:], current[:-step], out=scratch[step:])
        current, scratch = scratch, current
        step *= 2
    return current


class MipLevel(NamedTuple):
    """One level of the renderer's texture pyramid and the depth samples that read it."""

    first: int  # first depth sample index
    end: int  # one past the last
    cell: float  # [m] texel size
    texture: np.ndarray  # (n, n, 4) uint16: R, G, B (0..255), height code
    reach: float  # [m] farthest its samples get from the camera horizontally


class Renderer:
    """Renders camera frames of one world; everything independent of the pose is computed once."""

    def __init__(self, world: World, model: CameraModel = CameraModel()):
        self.world = world
        self.model = model
        m = model
        self.level_width = width = m.width + 2 * m.margin
        self.level_height = height = m.height + 2 * m.margin
        self.level_cx = m.cx + m.margin
        self.level_cy = m.cy + m.margin
        rows_below = np.arange(height - 1, math.floor(self.level_cy) + 1, -1, dtype=np.float64)
        near = m.focal * m.nominal_height / (rows_below - self.level_cy - m.near_row_offset)
        far_count = int(math.ceil(math.log(m.far / near[-1]) / math.log(m.far_ratio)))
        far = near[-1] * m.far_ratio ** np.arange(1, far_count + 1)
        self.depths = np.concatenate([near, far]).astype(np.float32)  # [m] along the camera axis, ascending
        self.near_count = len(near)  # the per-row samples
        self.lateral_reach = math.hypot(1.0, self.level_cx / m.focal)  # horizontal distance per metre of depth
        count = len(self.depths)
        if count > 255 or height > 255:
            raise ValueError(f"{count} depth samples, {height} level rows: rows and counts are kept in uint8 (<= 255)")
        columns = np.arange(width, dtype=np.float32)
        lateral = (self.level_cx - columns) / m.focal  # [m] left per metre ahead
        self.depth_grid = np.ascontiguousarray(np.broadcast_to(self.depths[:, None], (count, width)))
        self.depth_lateral = (self.depth_grid * lateral).astype(np.float32)
        self.row_scale = (m.focal / self.depth_grid).astype(np.float32)  # [px/m] image rows per metre of height
        self.height_base = float(world.heights.min())  # [m] height code 0
        self.height_step = max(float(world.heights.max()) - self.height_base, 1e-3) / 65535.0  # [m] per code
        self.textures = self._texture_levels(world)
        self.code_scale = self.row_scale * np.float32(self.height_step)  # [px] image rows per height code
        self.sample_columns = np.ascontiguousarray(np.broadcast_to(np.arange(width, dtype=np.intp), (count, width)))
        self.column_map = np.ascontiguousarray(np.broadcast_to(columns, (height, width)))
        t = np.clip(np.arange(height, dtype=np.float32) / self.level_cy, 0, 1)[:, None]
        sky = np.asarray(SKY_TOP, np.float32) * (1 - t) + np.asarray(SKY_HORIZON, np.float32) * t
        self.sky = np.zeros((height, width, 4), np.uint8)
        self.sky[..., :3] = sky[:, None, :].astype(np.uint8)
        self.inverse_intrinsics = np.linalg.inv(m.intrinsics)
        self.level_intrinsics = np.array([[m.focal, 0, self.level_cx], [0, m.focal, self.level_cy], [0, 0, 1]])
        self.depths_or_sky = np.append(self.depths, np.float32(np.inf))
        shade = 1.0 - m.depth_darkening * (1.0 - np.exp(-self.depths / m.depth_darkening_range))
        # In 1/256 steps: a uint16 x uint16 multiply into uint8 is the cheapest pass OpenCV has for it.
        shade = np.rint(256 * shade).astype(np.uint16)
        self.depth_shade = np.ascontiguousarray(np.broadcast_to(shade[:, None, None], (count, width, 4)))
        self._grounds: dict[tuple[float, float], float] = {}

    def _texture_levels(self, world: World) -> list[MipLevel]:
        """The world's colour and height as one mip-mapped 16-bit texture.

        One 4-channel remap then fetches colour and height together. A sample reads the coarsest
        level whose cells are no wider than its column spacing (depth / focal), as a mip-mapped
        terrain would: far samples read a small texture that stays in cache.
        """
        heights = world.heights.astype(np.float64)
        texture = np.empty(heights.shape + (4,), np.uint16)
        texture[..., :3] = world.albedo
        texture[..., 3] = np.rint((heights - self.height_base) / self.height_step)
        spacing = self.depths / self.model.focal / world.resolution  # [fine cells] between columns
        wanted = np.floor(np.log2(np.maximum(spacing, 1.0))).astype(int)
        levels = []
        for level in range(int(wanted.max()) + 1):
            if level > 0:
                texture = cv2.resize(texture, (max(texture.shape[1] // 2, 1), max(texture.shape[0] // 2, 1)),
                                     interpolation=cv2.INTER_AREA)
            samples = np.flatnonzero(wanted == level)
            if samples.size:
                cell = world.resolution * world.heights.shape[1] / texture.shape[1]
                reach = float(self.depths[samples[-1]]) * self.lateral_reach
                levels.append(MipLevel(int(samples[0]), int(samples[-1]) + 1, cell, texture, reach + cell))
        return levels

    def _window(self, homography: np.ndarray | None) -> tuple[int, int, int, int]:
        """Level-view rows and columns (r0, r1, c0, c1) that the output image samples."""
        m = self.model
        if homography is None:
            return m.margin, m.margin + m.height, m.margin, m.margin + m.width
        corners = np.array([[-0.5, -0.5, 1], [m.width - 0.5, -0.5, 1], [-0.5, m.height - 0.5, 1],
                            [m.width - 0.5, m.height - 0.5, 1]]) @ homography.T
        u, v = corners[:, 0] / corners[:, 2], corners[:, 1] / corners[:, 2]
        c0 = min(max(math.floor(u.min()) - 1, 0), self.level_width - 1)
        r0 = min(max(math.floor(v.min()) - 1, 0), self.level_height - 1)
        c1 = max(min(math.ceil(u.max()) + 2, self.level_width), c0 + 1)
        r1 = max(min(math.ceil(v.max()) + 2, self.level_height), r0 + 1)
        return r0, r1, c0, c1

    def _hidden_near_samples(self, pose: CameraPose, last_row: int) -> int:
        """How many of the nearest depth samples cannot show in a window ending above level row
        ``last_row``: where the floor around the camera is flat out to their reach, they land below it."""
        lift = self.model.focal * (pose.height - FLAT_TOLERANCE)
        highest_floor = self.level_cy + lift / self.depths[:self.near_count]  # level rows of the floor's top
        hidden = int(np.count_nonzero(highest_floor >= last_row))  # the leading ones: rows rise with depth
        if hidden == 0:
            return 0
        reach = float(self.depths[hidden - 1]) * self.lateral_reach + self.world.resolution * math.sqrt(2)
        return hidden if self.world.clearance_at(pose.x, pose.z) > reach else 0

    def _march(self, pose: CameraPose, window: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The level view inside ``window``: (RGBA uint8 image, per-pixel index into the returned depths [m],
        whose last entry, inf, is the sky)."""
        r0, r1, c0, c1 = window
        rows_out, cols_out = r1 - r0, c1 - c0
        first = self._hidden_near_samples(pose, r1)
        count = len(self.depths) - first
        yaw = math.radians(pose.yaw)
        c, s = math.cos(yaw), math.sin(yaw)
        fetched = np.empty((count, cols_out, 4), np.uint16)
        world_size = self.world.size
        for start, end, cell, texture, reach in self.textures:
            start = max(start, first)
            if start >= end:
                continue
            g = 1.0 / cell
            depth, lateral = self.depth_grid[start:end, c0:c1], self.depth_lateral[start:end, c0:c1]
            map_x = cv2.addWeighted(depth, c * g, lateral, -s * g, pose.x * g - 0.5)
            map_z = cv2.addWeighted(depth, s * g, lateral, c * g, pose.z * g - 0.5)
            if not (reach <= pose.x <= world_size - reach and reach <= pose.z <= world_size - reach):
                # Samples past the edge: clamped here they read the edge texel exactly as
                # BORDER_REPLICATE would, without its per-pixel slow path.
                map_x = cv2.max(cv2.min(map_x, float(texture.shape[1] - 1)), 0.0)
                map_z = cv2.max(cv2.min(map_z, float(texture.shape[0] - 1)), 0.0)
            cv2.remap(texture, map_x, map_z, cv2.INTER_LINEAR, dst=fetched[start - first:end - first],
                      borderMode=cv2.BORDER_REPLICATE)
        # First window row each sample's terrain top covers: ceil(cy - f * (terrain - camera height) / depth),
        # saturated to 0..255 (every row past the window counts as below it).
        terrain = cv2.multiply(cv2.extractChannel(fetched, 3), self.code_scale[first:, c0:c1], dtype=cv2.CV_32F)
        rows = cv2.addWeighted(self.row_scale[first:, c0:c1], pose.height - self.height_base, terrain, -1.0,
                               self.level_cy - r0)
        first_row = _running_min(cv2.add(np.ceil(rows, out=rows), 0.0, dtype=cv2.CV_8U))  # nearer terrain occludes
        # Pixel row r shows the nearest sample whose first row is <= r: count minus how many are.
        cells = np.multiply(first_row, cols_out, dtype=np.intp)  # what bincount counts in: no copy
        cells += self.sample_columns[first:, :cols_out]
        per_row = np.bincount(cells.ravel(), minlength=rows_out * cols_out)[:rows_out * cols_out]
        reached = cv2.integral(per_row.reshape(rows_out, cols_out).astype(np.uint8))
        visible = cv2.subtract(reached[1:, 1:], reached[1:, :-1])  # samples reaching the pixel's row or above
        index = np.subtract(count, visible, dtype=np.float32)  # count, past the table's end, where none does: sky
        shaded = cv2.multiply(fetched, self.depth_shade[first:, c0:c1], scale=1 / 256, dtype=cv2.CV_8U)  # with depth
        image = cv2.remap(shaded, self.column_map[:rows_out, :cols_out], index, cv2.INTER_NEAREST)
        cv2.copyTo(self.sky[r0:r1, c0:c1], (visible == 0).view(np.uint8), image)
        return image, index, self.depths_or_sky[first:]

    def _ground(self, x: float, z: float) -> float:
        """Terrain height [m] under a sample, remembered: samples stay put for hundreds of frames."""
        key = (x, z)
        if key not in self._grounds:
            if len(self._grounds) >= 256:
                self._grounds.clear()
            self._grounds[key] = float(self.world.height_at(x, z))
        return self._grounds[key]

    def _draw_samples(self, image: np.ndarray, index: np.ndarray, depths: np.ndarray, pose: CameraPose,
                      samples: np.ndarray, origin: tuple[int, int]) -> None:
        """Depth-tested yellow ellipses for samples (rows x, z, size [m]) on :meth:`_march`'s level view
        ``image``, ``index`` and ``depths``; ``origin`` is the image's (row, col) in the whole level view."""
        yaw = math.radians(pose.yaw)
        c, s = math.cos(yaw), math.sin(yaw)
        dx, dz = samples[:, 0] - pose.x, samples[:, 1] - pose.z
        ahead = dx * c + dz * s
        near = (ahead >= 0.15) & (ahead <= 40)
        if not near.any():
            return
        f = self.model.focal
        grounds = [self._ground(x, z) for x, z in samples[near, :2].tolist()]
        rows_out, cols_out = image.shape[:2]
        lit_colour = np.asarray(SAMPLE_COLOUR, np.float32)
        for ahead_m, left, radius, ground in zip(ahead[near].tolist(), (-dx * s + dz * c)[near].tolist(),
                                                (samples[near, 2] / 2).tolist(), grounds):
            u = self.level_cx - origin[1] - f * left / ahead_m
            v = self.level_cy - origin[0] - f * (ground + 0.9 * radius - pose.height) / ahead_m
            # example_rock1: about as tall as wide
            rx, ry = max(f * radius / ahead_m, 0.5), max(0.9 * f * radius / ahead_m, 0.5)
            x0, x1 = max(int(u - rx - 1), 0), min(int(u + rx + 2), cols_out)
            y0, y1 = max(int(v - ry - 1), 0), min(int(v + ry + 2), rows_out)
            if x1 <= x0 or y1 <= y0:
                continue
            down = (np.arange(y0, y1) - v) / ry  # [radii] below the centre
            across = (np.arange(x0, x1) - u) / rx
            inside = np.add.outer(down * down, across * across) <= 1.0
            # Depths ascend with the index, so "scene farther than the rock's front" is an index bound.
            inside &= index[y0:y1, x0:x1] >= np.searchsorted(depths, ahead_m - radius, side="right")
            lit = (lit_colour * np.clip(1.05 - 0.35 * down, 0.6, 1.1)[:, None]).astype(np.uint8)  # lit from above
            np.copyto(image[y0:y1, x0:x1, :3], lit[:, None, :], where=inside[..., None])

    def render(self, pose: CameraPose, samples: np.ndarray | None = None) -> np.ndarray:
        """The (160, 320, 3) RGB uint8 frame for a camera pose; ``samples`` rows are (x, z, size)."""
        m = self.model
        homography = None
        if pose.pitch != 0.0 or pose.roll != 0.0:
            rotation = _TO_OPENCV @ body_rotation(pose.pitch, pose.roll) @ _TO_OPENCV.T
            homography = self.level_intrinsics @ rotation @ self.inverse_intrinsics
        window = self._window(homography)
        image, index, depths = self._march(pose, window)
        if samples is not None and len(samples):
            self._draw_samples(image, index, depths, pose, samples, (window[0], window[2]))
        if homography is not None:
            shift = np.array([[1.0, 0, -window[2]], [0, 1.0, -window[0]], [0, 0, 1]])
            image = cv2.warpPerspective(image, shift @ homography, (m.width, m.height),
                                        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
        return cv2.cvtColor(image, cv2.COLOR_RGBA2RGB)


def camera_pose(body, params) -> CameraPose:
    """Where RecordCam is for a :class:`rover.sim.dynamics.BodyState` under ``params`` (SimParams)."""
    offset = body_rotation(body.pitch, body.roll) @ np.array([params.camera_ahead, 0.0, params.camera_up])
    yaw = math.radians(body.yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    return CameraPose(x=float(body.x + offset[0] * c - offset[1] * s),
                      z=float(body.z + offset[0] * s + offset[1] * c), height=float(body.elevation + offset[2]),
                      yaw=body.yaw, pitch=body.pitch, roll=body.roll)
