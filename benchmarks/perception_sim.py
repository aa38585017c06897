"""Perception on the headless simulator's frames: render the Udacity recording's poses, map, score.

The shipped thresholds and camera model must classify the stand-in's frames as they do the
real ones. This renders every pose of ``test_dataset`` with ``rover.sim.camera.Renderer`` in the
Unity world, from the simulator's own camera mount (``SimParams``), and replays them like
``rover replay``, next to the real frames' score.

    python benchmarks/perception_sim.py [--data ../shared/udacity] [--unity ../shared/unity]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from rover.sim.camera import CameraPose, Renderer, camera_pose
from rover.config import Config
from rover.sim.dynamics import BodyState, SimParams
from rover.perception import Perceiver, Pose, WorldMap, signed_angle
from rover.recording import read_recording
from rover.replay import read_frame
from rover.supporting_functions import map_metrics
from rover.sim.world import unity_world

REPO = Path(__file__).resolve().parent.parent


def camera_at(frame, params: SimParams) -> CameraPose:
    """RecordCam's pose, as the simulator places it, for a recorded rover pose on the floor."""
    body = BodyState(x=frame.x, z=frame.y, yaw=frame.yaw, elevation=-params.origin_below_ground,
                     terrain_pitch=signed_angle(frame.pitch), roll=signed_angle(frame.roll))
    return camera_pose(body, params)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(REPO.parent / "shared" / "udacity"))
    parser.add_argument("--unity", default=str(REPO.parent / "shared" / "unity"))
    args = parser.parse_args()
    data, unity = Path(args.data), Path(args.unity)
    truth_path = data / "calibration_images" / "map_bw.png"
    world = unity_world(truth_path, unity / "terrain_height_zx_513.npy", unity / "sample_spawn_points_xz.csv")
    renderer = Renderer(world)
    config = Config()
    truth = cv2.imread(str(truth_path), cv2.IMREAD_GRAYSCALE)
    frames = read_recording(data / "test_dataset").frames
    for name, frame_image in (("real frames", lambda f: read_frame(f.image_path)),
                              ("simulated frames", lambda f: renderer.render(camera_at(f, SimParams())))):
        perceiver = Perceiver(config.perception, config.mapping)
        worldmap = WorldMap(config.mapping.world_size, config.mapping)
        terrain_share = []
        for f in frames:
            image = frame_image(f)
            perception = perceiver.perceive(image, Pose(f.x, f.y, f.yaw, f.pitch, f.roll))
            worldmap.add(perception)
            terrain_share.append(perception.nav_dists.size / max(perception.nav_dists.size + perception.obs_dists.size, 1))
        metrics = map_metrics(worldmap.image(), truth)
        print(f"{name}: mapped {metrics.mapped_pct:.2f}% at fidelity {metrics.fidelity_pct:.2f}%, "
              f"navigable share of the view median {100 * np.median(terrain_share):.1f}%, "
              f"rocks located {len(worldmap.rock_positions())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
