"""The perception choices, measured on the Udacity test dataset against map_bw.png.

Each row replays all frames with the logged poses and scores the final map (mapped %,
fidelity %, as rover.supporting_functions defines them); the first row is the reference
pipeline (threshold 160, the starter's fixed warp and pixel coordinates, +1 per cell and frame).
Then the timing of what ships: perception alone (median per frame) and replay without video.

    python benchmarks/perception_choices.py [--data ../shared/udacity]
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from rover.config import Config
from rover.perception import Perception, Perceiver, Pose, WorldMap
from rover.recording import read_recording
from rover.replay import replay
from rover.supporting_functions import map_metrics

REPO = Path(__file__).resolve().parent.parent


class VotesPerFrame(WorldMap):
    """Alternative accumulation: +1 to every cell a frame saw as navigable / as obstacle (the starter's)."""

    def add(self, perception: Perception) -> None:
        self.evidence[..., 2].reshape(-1)[np.unique(perception.nav_cells)] += 1
        self.evidence[..., 0].reshape(-1)[np.unique(perception.obs_cells)] += 1


class PointCounts(WorldMap):
    """Alternative accumulation: every ground point is one vote (near cells get many per frame)."""

    def add(self, perception: Perception) -> None:
        cells = self.size * self.size
        self.evidence[..., 2] += np.bincount(perception.nav_cells, minlength=cells).reshape(self.size, self.size)
        self.evidence[..., 0] += np.bincount(perception.obs_cells, minlength=cells).reshape(self.size, self.size)


def reference_map(images, frames) -> np.ndarray:
    """The reference: the starter's perspect_transform / color_thresh / rover_coords / pix_to_world."""
    source = np.float32([[14, 140], [301, 140], [200, 96], [118, 96]])
    destination = np.float32([[155, 154], [165, 154], [165, 144], [155, 144]])
    transform = cv2.getPerspectiveTransform(source, destination)
    world = np.zeros((200, 200, 3), np.float32)
    view = cv2.warpPerspective(np.ones((160, 320), np.uint8), transform, (320, 160))
    for image, f in zip(images, frames):
        warped = cv2.warpPerspective(image, transform, (320, 160))
        nav = np.all(warped > 160, axis=2)
        for channel, mask in ((2, nav), (0, (~nav) & (view > 0))):
            rows, cols = mask.nonzero()
            forward, left = (160 - rows).astype(float), (160 - cols).astype(float)
            yaw = np.radians(f.yaw)
            x = np.clip(np.int_((forward * np.cos(yaw) - left * np.sin(yaw)) / 10 + f.x), 0, 199)
            y = np.clip(np.int_((forward * np.sin(yaw) + left * np.cos(yaw)) / 10 + f.y), 0, 199)
            world[y, x, channel] += 1
    image = np.zeros((200, 200, 3), np.uint8)
    image[..., 2] = ((world[..., 2] > 0) & (world[..., 2] >= world[..., 0])) * np.uint8(255)
    image[..., 0] = (world[..., 0] > world[..., 2]) * np.uint8(255)
    return image


def image_space_navigable(perceiver: Perceiver):
    """The lookup-table alternative to warping: threshold, then project each navigable pixel with the
    frame's homography and take its distance and angle (what the decision step needs)."""
    rows, cols = np.mgrid[0:160, 0:320]
    u, v = cols.ravel().astype(np.float32), rows.ravel().astype(np.float32)

    def run(image, pose):
        to_ground, _, first_row = perceiver.homographies(pose)
        terrain = cv2.inRange(image, *perceiver._terrain).ravel()
        idx = np.flatnonzero(terrain[first_row * 320:]) + first_row * 320
        pu, pv = u.take(idx), v.take(idx)
        h = to_ground
        w = h[2, 0] * pu + h[2, 1] * pv + h[2, 2]
        forward = (h[0, 0] * pu + h[0, 1] * pv + h[0, 2]) / w
        left = (h[1, 0] * pu + h[1, 1] * pv + h[1, 2]) / w
        return np.hypot(forward, left), np.arctan2(left, forward)

    return run


def score(config: Config, images, frames, truth, world_class=WorldMap) -> tuple[float, float]:
    perceiver = Perceiver(config.perception, config.mapping)
    world = world_class(config.mapping.world_size, config.mapping)
    for image, f in zip(images, frames):
        world.add(perceiver.perceive(image, Pose(f.x, f.y, f.yaw, f.pitch, f.roll)))
    metrics = map_metrics(world.image(), truth)
    return metrics.mapped_pct, metrics.fidelity_pct


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(REPO.parent / "shared" / "udacity"))
    args = parser.parse_args()
    data = Path(args.data)
    recording = read_recording(data / "test_dataset")
    frames = recording.frames
    images = [cv2.cvtColor(cv2.imread(str(f.image_path)), cv2.COLOR_BGR2RGB) for f in frames]
    truth = cv2.imread(str(data / "calibration_images" / "map_bw.png"), cv2.IMREAD_GRAYSCALE)
    shipped = Config()

    def variant(**changes) -> Config:
        return dataclasses.replace(shipped, perception=dataclasses.replace(shipped.perception, **changes))

    rows = [
        ("shipped: model geometry, pose-aware, share per cell, range 16 m, tilt gate 3 deg, lattice 2 px", shipped),
        ("fixed warp (pose_aware = false)", variant(pose_aware=False)),
        ("calibrated geometry + model tilt correction", variant(geometry="calibrated")),
        ("calibrated geometry, range 8 m", variant(geometry="calibrated", map_range=8.0)),
        ("map_range 8 m", variant(map_range=8.0)),
        ("map_range 12 m", variant(map_range=12.0)),
        ("no tilt gate (max_tilt 360)", variant(max_tilt=360.0)),
        ("lattice 1 px (every top-down pixel)", variant(map_stride=1)),
        ("terrain threshold 150", variant(terrain_low=(150, 150, 150))),
        ("terrain threshold 170", variant(terrain_low=(170, 170, 170))),
        ("exact homography per frame (tilt_quantum 0)", variant(tilt_quantum=0.0)),
    ]
    reference = map_metrics(reference_map(images, frames), truth)
    print(f"{'choice':<96} mapped  fidelity")
    print(f"{'reference: threshold 160, starter warp and coordinates, +1 per cell and frame':<96} "
          f"{reference.mapped_pct:6.2f}  {reference.fidelity_pct:6.2f}")
    for name, config in rows:
        mapped, fidelity = score(config, images, frames, truth)
        print(f"{name:<96} {mapped:6.2f}  {fidelity:6.2f}")
    for name, world_class in (("accumulate +1 per cell and frame (starter)", VotesPerFrame),
                              ("accumulate one vote per ground point", PointCounts)):
        mapped, fidelity = score(shipped, images, frames, truth, world_class)
        print(f"{name:<96} {mapped:6.2f}  {fidelity:6.2f}")

    perceiver = Perceiver(shipped.perception, shipped.mapping)
    poses = [Pose(f.x, f.y, f.yaw, f.pitch, f.roll) for f in frames]

    def uncached(image, pose):
        perceiver._cache.clear()
        return perceiver.perceive(image, pose)

    for name, function in (("perception alone (shipped)", perceiver.perceive),
                           ("perception without the homography cache", uncached),
                           ("alternative: project each navigable image pixel (navigable only)",
                            image_space_navigable(perceiver))):
        times = []
        for _ in range(5):
            for image, pose in zip(images, poses):
                start = time.perf_counter()
                function(image, pose)
                times.append(time.perf_counter() - start)
        print(f"{name}: median {statistics.median(times) * 1e3:.3f} ms, "
              f"p90 {np.percentile(times, 90) * 1e3:.3f} ms over {len(times)} frames")
    rates = []
    for _ in range(3):
        start = time.perf_counter()
        replay(recording, shipped, progress=False)
        rates.append(len(frames) / (time.perf_counter() - start))
    print(f"replay without video (JPEG read + perception + map): median {statistics.median(rates):.0f} frames/s "
          f"(target >= 500)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
