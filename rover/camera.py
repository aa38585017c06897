"""The rover camera: a 320x160 pinhole (sim-facts §1) rendered from the world's heightfield.

Rendering is done in two steps so that it stays under a couple of milliseconds:

1. A *level* view (yaw only, slightly larger than the output) is ray-marched per image column,
   voxel-space style: sample the terrain at increasing depth along each column's vertical
   plane, project each sample's height to an image row, and let the running minimum of those
   rows decide occlusion. Each pixel takes the colour of the first sample that reaches its row.
2. Pitch and roll rotate the camera about its centre, which for a pinhole is exactly the
   homography K·R·K⁻¹ (cv2.warpPerspective).

Attitude conventions are those of sim-facts §9: body X forward, Y left, Z up; the body is
rotated about +Y by +pitch (nose down) and about +X by -roll (right side up); image
u = cx - f·Y/X, v = cy - f·Z/X.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from rover.world import World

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
    nominal_height: float = 0.2144  # [m] camera above flat floor; spaces the near depth samples
    far: float = 150.0  # [m] farthest terrain sample
    far_ratio: float = 1.04  # depth growth per sample beyond the per-row near samples
    jpeg_quality: int = 75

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


class Renderer:
    """Renders camera frames of one world; everything independent of the pose is computed once."""

    def __init__(self, world: World, model: CameraModel = CameraModel()):
        self.world = world
        self.model = model
        m = model
        self.level_width = m.width + 2 * m.margin
        self.level_height = m.height + 2 * m.margin
        self.level_cx = m.cx + m.margin
        self.level_cy = m.cy + m.margin
        rows_below = np.arange(self.level_height - 1, math.floor(self.level_cy) + 1, -1, dtype=np.float64)
        near = m.focal * m.nominal_height / (rows_below - self.level_cy)
        far_count = int(math.ceil(math.log(m.far / near[-1]) / math.log(m.far_ratio)))
        far = near[-1] * m.far_ratio ** np.arange(1, far_count + 1)
        self.depths = np.concatenate([near, far]).astype(np.float32)  # [m] along the camera axis
        columns = np.arange(self.level_width, dtype=np.float32)
        self.lateral = ((self.level_cx - columns) / m.focal).astype(np.float32)  # left per metre ahead
        self.columns = np.broadcast_to(np.arange(self.level_width), (len(self.depths), self.level_width))
        self.sample_index = np.broadcast_to(np.arange(len(self.depths))[:, None], self.columns.shape)
        count, height = len(self.depths), self.level_height
        # Gather table: one row per depth sample (filled per frame), then one sky row per image row,
        # stored bottom-up so that the running minimum down the rows keeps each row's own sky.
        self.colours = np.zeros((count + height, self.level_width, 4), np.uint8)  # RGBA: 4 channels remap faster
        t = np.clip(np.arange(height, dtype=np.float32) / self.level_cy, 0, 1)[::-1, None]
        sky = np.asarray(SKY_TOP, np.float32) * (1 - t) + np.asarray(SKY_HORIZON, np.float32) * t
        self.colours[count:, :, :3] = sky[:, None, :].astype(np.uint8)
        self.first_template = np.empty((height + 1, self.level_width), np.int16)
        self.first_template[:height] = (count + height - 1 - np.arange(height))[:, None]
        self.first_template[height] = count
        self.albedo = np.ascontiguousarray(np.dstack([world.albedo, np.zeros(world.albedo.shape[:2], np.uint8)]))
        self.heights = np.ascontiguousarray(world.heights, np.float32)
        self.inverse_intrinsics = np.linalg.inv(m.intrinsics)
        self.level_intrinsics = np.array([[m.focal, 0, self.level_cx], [0, m.focal, self.level_cy], [0, 0, 1]])
        self.depth_grid = np.ascontiguousarray(np.broadcast_to(self.depths[:, None], self.columns.shape))
        self.depth_lateral = (self.depth_grid * self.lateral).astype(np.float32)
        self.row_scale = (m.focal / self.depth_grid).astype(np.float32)
        self.column_map = np.ascontiguousarray(
            np.broadcast_to(columns, (self.level_height, self.level_width)), np.float32)
        self.starts = np.ones(self.columns.shape, bool)
        self.depths_or_sky = np.append(self.depths, np.full(height, np.inf, np.float32))

    def _march(self, pose: CameraPose) -> tuple[np.ndarray, np.ndarray]:
        """Level view: (image RGBA uint8, per-pixel index into ``self.depths_or_sky``; >= len(depths) is sky)."""
        yaw = math.radians(pose.yaw)
        c, s = math.cos(yaw), math.sin(yaw)
        inv_res = 1.0 / self.world.resolution
        map_x = cv2.addWeighted(self.depth_grid, c * inv_res, self.depth_lateral, -s * inv_res,
                                pose.x * inv_res - 0.5)
        map_z = cv2.addWeighted(self.depth_grid, s * inv_res, self.depth_lateral, c * inv_res,
                                pose.z * inv_res - 0.5)
        heights = cv2.remap(self.heights, map_x, map_z, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        count = len(self.depths)
        cv2.remap(self.albedo, map_x, map_z, cv2.INTER_LINEAR, dst=self.colours[:count],
                  borderMode=cv2.BORDER_REPLICATE)
        rows = self.level_cy - self.row_scale * (heights - np.float32(pose.height))
        first_row = np.clip(np.ceil(rows), 0, self.level_height).astype(np.int16)
        first_row = np.minimum.accumulate(first_row, axis=0)
        starts = self.starts
        np.less(first_row[1:], first_row[:-1], out=starts[1:])
        first = self.first_template.copy()
        first[first_row[starts], self.columns[starts]] = self.sample_index[starts]
        index = np.minimum.accumulate(first[:-1], axis=0)
        image = cv2.remap(self.colours, self.column_map, index.astype(np.float32), cv2.INTER_NEAREST)
        return image, index

    def _draw_samples(self, image: np.ndarray, index: np.ndarray, pose: CameraPose,
                      samples: np.ndarray) -> None:
        """Depth-tested yellow ellipses for samples: rows (x, z, size [m]) in world coordinates."""
        if len(samples) == 0:
            return
        yaw = math.radians(pose.yaw)
        c, s = math.cos(yaw), math.sin(yaw)
        f = self.model.focal
        grounds = self.world.height_at(samples[:, 0], samples[:, 1])
        for (x, z, size), ground in zip(samples, grounds):
            dx, dz = x - pose.x, z - pose.z
            ahead = dx * c + dz * s
            if ahead < 0.15 or ahead > 40:
                continue
            left = -dx * s + dz * c
            radius = size / 2
            u = self.level_cx - f * left / ahead
            v = self.level_cy - f * (ground + 0.9 * radius - pose.height) / ahead
            rx, ry = f * radius / ahead, 0.9 * f * radius / ahead  # example_rock1: about as tall as wide
            x0, x1 = int(u - rx - 1), int(u + rx + 2)
            y0, y1 = int(v - ry - 1), int(v + ry + 2)
            if x1 <= 0 or y1 <= 0 or x0 >= self.level_width or y0 >= self.level_height:
                continue
            x0, y0 = max(x0, 0), max(y0, 0)
            x1, y1 = min(x1, self.level_width), min(y1, self.level_height)
            yy, xx = np.mgrid[y0:y1, x0:x1]
            inside = ((xx - u) / max(rx, 0.5)) ** 2 + ((yy - v) / max(ry, 0.5)) ** 2 <= 1.0
            inside &= self.depths_or_sky[index[y0:y1, x0:x1]] > ahead - radius
            shade = np.clip(1.05 - 0.35 * (yy - v) / max(ry, 0.5), 0.6, 1.1)[..., None]
            patch = image[y0:y1, x0:x1]
            lit = np.clip(np.asarray(SAMPLE_COLOUR, np.float32) * shade, 0, 255).astype(np.uint8)
            patch[..., :3][inside] = lit[inside]

    def render(self, pose: CameraPose, samples: np.ndarray | None = None) -> np.ndarray:
        """The (160, 320, 3) RGB uint8 frame for a camera pose; ``samples`` rows are (x, z, size)."""
        image, index = self._march(pose)
        if samples is not None:
            self._draw_samples(image, index, pose, samples)
        m = self.model
        if pose.pitch == 0.0 and pose.roll == 0.0:
            view = image[m.margin:m.margin + m.height, m.margin:m.margin + m.width]
        else:
            rotation = _TO_OPENCV @ body_rotation(pose.pitch, pose.roll) @ _TO_OPENCV.T
            homography = self.level_intrinsics @ rotation @ self.inverse_intrinsics
            view = cv2.warpPerspective(image, homography, (m.width, m.height),
                                       flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
        return cv2.cvtColor(view, cv2.COLOR_RGBA2RGB)


def camera_pose(body, params) -> CameraPose:
    """Where RecordCam is for a :class:`rover.dynamics.BodyState` under ``params`` (SimParams)."""
    offset = body_rotation(body.pitch, body.roll) @ np.array([params.camera_ahead, 0.0, params.camera_up])
    yaw = math.radians(body.yaw)
    c, s = math.cos(yaw), math.sin(yaw)
    return CameraPose(x=float(body.x + offset[0] * c - offset[1] * s),
                      z=float(body.z + offset[0] * s + offset[1] * c), height=float(body.elevation + offset[2]),
                      yaw=body.yaw, pitch=body.pitch, roll=body.roll)
