"""Camera frame -> navigable / obstacle / rock evidence, in rover and world coordinates.

Pure array functions plus :class:`Perceiver`, which holds what is computed once per
configuration (the perspective transform). Nothing here knows about the rover's state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from rover.config import MappingConfig, PerceptionConfig

IMAGE_HEIGHT, IMAGE_WIDTH = 160, 320


@dataclass(frozen=True)
class Pose:
    """The rover's pose as telemetry reports it."""

    x: float  # [m] world x
    y: float  # [m] world z
    yaw: float  # [deg] CCW from +x
    pitch: float = 0.0  # [deg] 0..360
    roll: float = 0.0  # [deg] 0..360


@dataclass
class Perception:
    """What one frame shows. Rover-centric polar coordinates: distance [m], angle [rad], left positive."""

    vision_image: np.ndarray  # (160, 320, 3) uint8: obstacle, rock, navigable at 255
    nav_dists: np.ndarray
    nav_angles: np.ndarray
    obs_dists: np.ndarray
    obs_angles: np.ndarray
    rock_dist: float | None = None  # [m] nearest visible rock
    rock_angle: float | None = None  # [rad]
    rocks_world: list[tuple[float, float]] = field(default_factory=list)  # this frame's rock positions
    nav_world: tuple[np.ndarray, np.ndarray] = (np.empty(0, int), np.empty(0, int))  # (x, y) cells
    obs_world: tuple[np.ndarray, np.ndarray] = (np.empty(0, int), np.empty(0, int))


def color_thresh(image: np.ndarray, low, high) -> np.ndarray:
    """Binary (0/1 uint8) mask of the pixels within [low, high] in every channel."""
    return (cv2.inRange(image, np.array(low, np.uint8), np.array(high, np.uint8)) > 0).astype(np.uint8)


class WorldMap:
    """Per-cell evidence of navigable ground, obstacles and rocks on the 1 m world grid."""

    def __init__(self, size: int = 200):
        self.size = size
        self.evidence = np.zeros((size, size, 3), np.float32)  # obstacle, rock, navigable

    def add(self, perception: Perception) -> None:
        x, y = perception.nav_world
        np.add.at(self.evidence[..., 2], (y, x), 1.0)
        x, y = perception.obs_world
        np.add.at(self.evidence[..., 0], (y, x), 1.0)
        for rx, ry in perception.rocks_world:
            if 0 <= int(ry) < self.size and 0 <= int(rx) < self.size:
                self.evidence[int(ry), int(rx), 1] += 1.0

    def image(self) -> np.ndarray:
        """The map as uint8 (row = world y, col = world x): each channel's evidence scaled to 0..255."""
        out = np.zeros(self.evidence.shape, np.uint8)
        for c in range(3):
            top = self.evidence[..., c].max()
            if top > 0:
                out[..., c] = np.clip(self.evidence[..., c] * (255.0 / top), 0, 255).astype(np.uint8)
        return out


class Perceiver:
    """Applies the configured thresholds and ground warp to camera frames."""

    def __init__(self, config: PerceptionConfig, mapping: MappingConfig | None = None):
        self.config = config
        self.world_size = (mapping or MappingConfig()).world_size
        half = config.grid_square_px / 2
        bottom = IMAGE_HEIGHT - config.bottom_offset_px
        destination = np.float32([
            [IMAGE_WIDTH / 2 - half, bottom], [IMAGE_WIDTH / 2 + half, bottom],
            [IMAGE_WIDTH / 2 + half, bottom - 2 * half], [IMAGE_WIDTH / 2 - half, bottom - 2 * half],
        ])
        self.warp = cv2.getPerspectiveTransform(np.float32(config.source_points), destination)
        self.view_mask = cv2.warpPerspective(np.ones((IMAGE_HEIGHT, IMAGE_WIDTH), np.uint8), self.warp,
                                             (IMAGE_WIDTH, IMAGE_HEIGHT))

    def _rover_coords(self, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ys, xs = mask.nonzero()
        scale = self.config.grid_square_px
        return (IMAGE_HEIGHT - ys).astype(np.float32) / scale, (IMAGE_WIDTH / 2 - xs).astype(np.float32) / scale

    def _to_world(self, fwd: np.ndarray, left: np.ndarray, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        yaw = np.radians(pose.yaw)
        wx = pose.x + fwd * np.cos(yaw) - left * np.sin(yaw)
        wy = pose.y + fwd * np.sin(yaw) + left * np.cos(yaw)
        xi, yi = wx.astype(int), wy.astype(int)
        keep = (xi >= 0) & (xi < self.world_size) & (yi >= 0) & (yi < self.world_size)
        return xi[keep], yi[keep]

    def perceive(self, image: np.ndarray, pose: Pose) -> Perception:
        cfg = self.config
        warped = cv2.warpPerspective(image, self.warp, (IMAGE_WIDTH, IMAGE_HEIGHT))
        nav = color_thresh(warped, cfg.terrain_low, cfg.terrain_high)
        rock = color_thresh(warped, cfg.rock_low, cfg.rock_high)
        obs = (1 - nav) * self.view_mask
        vision = np.dstack([obs, rock, nav]) * np.uint8(255)
        nav_fwd, nav_left = self._rover_coords(nav)
        obs_fwd, obs_left = self._rover_coords(obs)
        perception = Perception(
            vision_image=vision,
            nav_dists=np.hypot(nav_fwd, nav_left), nav_angles=np.arctan2(nav_left, nav_fwd),
            obs_dists=np.hypot(obs_fwd, obs_left), obs_angles=np.arctan2(obs_left, obs_fwd),
            nav_world=self._to_world(nav_fwd, nav_left, pose), obs_world=self._to_world(obs_fwd, obs_left, pose),
        )
        if rock.any():
            r_fwd, r_left = self._rover_coords(rock)
            dists = np.hypot(r_fwd, r_left)
            i = int(np.argmin(dists))
            perception.rock_dist = float(dists[i])
            perception.rock_angle = float(np.arctan2(r_left[i], r_fwd[i]))
            rx, ry = self._to_world(r_fwd[i:i + 1], r_left[i:i + 1], pose)
            perception.rocks_world = [(float(a), float(b)) for a, b in zip(rx, ry)]
        return perception
