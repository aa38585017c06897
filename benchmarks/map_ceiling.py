"""How much of map_bw.png colour thresholds can map at all: the wall-foot ceiling behind issue 5's mapped %.

The ground truth's edge cells (navigable, touching a non-navigable cell) are a third of the
Unity map. Their floor lies in the walls' shadow, so much of it reads as obstacle, while the
cells just outside the edge are partly floor. This script measures both sides:

* the simulator's Unity world seen perfectly from above: for every cell the share of its
  surface colour inside the configured terrain thresholds, and the mapped / fidelity pairs a
  rover that knew those shares exactly would reach, for a range of share cut-offs;
* the recorded Udacity frames: the navigable share that perception measures per cell (mean
  over the frames that saw it), for edge cells and for the ring just outside the edge, next to
  the same figures on the simulator's rendering of the Unity world along a mission.

    python benchmarks/map_ceiling.py [--data ../shared/udacity] [--unity ../shared/unity] [--seed 1]
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import cv2
import numpy as np

from rover.config import Config
from rover.sim.mission import MissionOptions, build_world, run_in_process
from rover.perception import Perceiver, Pose
from rover.recording import read_recording
from rover.replay import read_frame
from rover.sim.simulator import RoverSim
from rover.sim.world import World

REPO = Path(__file__).resolve().parent.parent
QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)


class ShareCounter:
    """Per cell: the sum over frames of the navigable share of its points, and the frames that saw it."""

    def __init__(self, size: int = 200):
        self.size = size
        self.share = np.zeros(size * size)
        self.frames = np.zeros(size * size)

    def add(self, nav_cells: np.ndarray, obs_cells: np.ndarray) -> None:
        n = self.size * self.size
        nav = np.bincount(nav_cells, minlength=n)
        total = nav + np.bincount(obs_cells, minlength=n)
        seen = total > 0
        self.share[seen] += nav[seen] / total[seen]
        self.frames[seen] += 1

    def mean_share(self) -> np.ndarray:
        return (self.share / np.maximum(self.frames, 1)).reshape(self.size, self.size)

    def seen(self, min_frames: int = 3) -> np.ndarray:
        return (self.frames >= min_frames).reshape(self.size, self.size)


def edge_rings(truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(edge cells: navigable within 1 cell of non-navigable, ring: non-navigable within 1 cell of navigable)."""
    inside = cv2.distanceTransform(truth.astype(np.uint8), cv2.DIST_L2, 3)
    outside = cv2.distanceTransform((~truth).astype(np.uint8), cv2.DIST_L2, 3)
    return truth & (inside <= 1.01), ~truth & (outside <= 1.01)


def ideal_curve(world: World, config: Config) -> None:
    low, high = (np.array(v, np.uint8) for v in (config.perception.terrain_low, config.perception.terrain_high))
    floor = cv2.inRange(world.albedo, low, high) > 0
    per_cell = int(round(1.0 / world.resolution))
    share = floor.reshape(200, per_cell, 200, per_cell).mean(axis=(1, 3))
    truth = world.ground_truth > 0
    near = cv2.dilate(truth.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
    edge, ring = edge_rings(truth)
    print(f"Unity world, surface colour seen perfectly from above ({truth.sum()} navigable cells, "
          f"{edge.sum()} of them edge cells)")
    print("  edge cells' floor share, quantiles", _q(share[edge]), "| ring outside", _q(share[ring]))
    for cut in (0.5, 0.3, 0.2, 0.1, 0.05):
        ours = near & (share >= cut)
        good = np.count_nonzero(ours & truth)
        print(f"  navigable when share >= {cut:<4}: mapped {100 * good / truth.sum():5.1f}%  "
              f"fidelity {100 * good / max(ours.sum(), 1):5.1f}%")


def _q(values: np.ndarray) -> str:
    return "[" + " ".join(f"{v:.2f}" for v in np.quantile(values, QUANTILES)) + "]"


def counted(perceiver: Perceiver, counter: ShareCounter):
    """Wrap perceiver.perceive so every mapped frame's cells are counted as well."""
    perceive = perceiver.perceive

    def perceive_and_count(image, pose):
        perception = perceive(image, pose)
        if perception.mapped:
            counter.add(perception.nav_cells, perception.obs_cells)
        return perception
    return perceive_and_count


def recorded_shares(data: Path, config: Config) -> ShareCounter:
    perceiver = Perceiver(config.perception, config.mapping)
    counter = ShareCounter(config.mapping.world_size)
    perceive = counted(perceiver, counter)
    for frame in read_recording(data / "test_dataset").frames:
        image = read_frame(frame.image_path)
        if image is not None:
            perceive(image, Pose(frame.x, frame.y, frame.yaw, frame.pitch, frame.roll))
    return counter


def simulated_shares(world_options: MissionOptions, config: Config, max_time: float) -> ShareCounter:
    from rover.controller import Controller

    world = build_world(world_options)
    sim = RoverSim(world, frame_dt=world_options.frame_dt)
    sim.reset(seed=world_options.seed)
    controller = Controller(config)
    counter = ShareCounter(config.mapping.world_size)
    controller.perceiver.perceive = counted(controller.perceiver, counter)
    run_in_process(sim, controller, lambda _payload, info: info["time"] >= max_time)
    return counter


def report_shares(label: str, counter: ShareCounter, truth: np.ndarray) -> None:
    share, seen = counter.mean_share(), counter.seen()
    edge, ring = edge_rings(truth)
    print(f"{label}: navigable share measured per cell (cells seen by >= 3 frames)")
    print(f"  edge cells ({np.count_nonzero(edge & seen)}) quantiles {_q(share[edge & seen])} | "
          f"ring outside ({np.count_nonzero(ring & seen)}) {_q(share[ring & seen])}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    udacity = Path(os.environ.get("ROVER_UDACITY_DATA", REPO.parent / "shared" / "udacity"))
    parser.add_argument("--data", default=str(udacity))
    parser.add_argument("--unity", default=os.environ.get("ROVER_UNITY_DATA", str(udacity.parent / "unity")))
    parser.add_argument("--seed", type=int, default=1, help="mission seed for the simulated shares")
    parser.add_argument("--max-time", type=float, default=300.0, help="[s] simulated time of that mission")
    args = parser.parse_args()
    data, unity = Path(args.data), Path(args.unity)
    config = Config()
    options = MissionOptions(seed=args.seed, map_path=str(data / "calibration_images" / "map_bw.png"),
                             heights_path=str(unity / "terrain_height_zx_513.npy"),
                             spawns_path=str(unity / "sample_spawn_points_xz.csv"))
    world = build_world(options)
    truth = world.ground_truth > 0
    ideal_curve(world, config)
    report_shares("recorded Udacity frames", recorded_shares(data, config), truth)
    report_shares(f"simulator, Unity world, seed {args.seed}, {args.max_time:.0f} s",
                  simulated_shares(options, config, args.max_time), truth)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
