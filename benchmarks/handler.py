"""Whole telemetry handler against a baseline written the way the Udacity starter does it.

Both handlers get the same payloads (the Udacity test dataset's frames as simulator-style
telemetry) and run interleaved, alternating which goes first, so that load from other
processes on the machine hits both alike. Reported: medians and their ratio, by the wall
clock (the target) and by this thread's CPU time (steadier when other processes share the
cores; OpenCV's worker threads, which only the baseline's warps keep busy, are not in it).

* baseline: PIL decode, the perspective transform rebuilt every frame, numpy thresholds,
  float world map (+= per pixel), the starter's mean-angle decision, ``create_output_images``
  with float maps and ``cv2.addWeighted`` on floats, PIL JPEG insets. (OpenCV 5's putText
  refuses float images, so the baseline converts to uint8 just before writing text.)
* ours: ``Controller.handle`` - parse (simplejpeg decode), perception, world map, decision, two insets.

Each runs with OpenCV's threads set as its own program sets them: ours single-threaded, as
``rover drive`` runs it (one frame at a time, a woken worker thread only adds latency), the
baseline with OpenCV's default pool, as the starter runs. ``--same-threads`` runs both with
the default pool instead.

    python benchmarks/handler.py [--passes 3] [--data ../shared/udacity] [--config FILE]
"""

from __future__ import annotations

import argparse
import base64
import statistics
import time
from io import BytesIO
from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from rover import decision
from rover.config import Config, load_config
from rover.controller import Controller
from rover.perception import Perceiver, Pose
from rover.protocol import parse_telemetry
from rover.recording import frame_telemetry, read_recording
from rover.state import RoverState
from rover.supporting_functions import InsetRenderer

REPO = Path(__file__).resolve().parent.parent
SAMPLES = ((102.95, 96.36), (61.86, 105.154), (76.47, 78.364), (109.78, 89.84), (21.724, 102.178), (113.27, 12.97))


def payload(frame, jpeg: bytes) -> dict:
    """A telemetry message as the simulator sends it (N4 strings, base64 JPEG)."""
    return frame_telemetry(frame, jpeg, SAMPLES)


class StarterBaseline:
    """The starter's drive_rover.telemetry -> perception_step -> decision_step -> create_output_images."""

    def __init__(self, ground_truth: np.ndarray):
        self.worldmap = np.zeros((200, 200, 3), np.float64)
        self.ground_truth = np.dstack((ground_truth * 0, ground_truth * 255, ground_truth * 0)).astype(np.float64)
        self.vision_image = np.zeros((160, 320, 3), np.float64)
        self.samples_pos = None
        self.start = time.monotonic()

    def handle(self, data: dict) -> dict:
        steer = float(data["steering_angle"].replace(",", ""))
        speed = float(data["speed"].replace(",", ""))
        x, y = (float(v.replace(",", "")) for v in data["position"].split(";"))
        yaw = float(data["yaw"].replace(",", ""))
        if self.samples_pos is None:
            self.samples_pos = (np.array([float(v) for v in data["samples_x"].split(";")]),
                                np.array([float(v) for v in data["samples_y"].split(";")]))
        image = np.asarray(Image.open(BytesIO(base64.b64decode(data["image"]))))
        angles = self.perception_step(image, x, y, yaw)
        throttle, brake, steer = self.decision_step(angles, speed)
        inset1, inset2 = self.create_output_images()
        return {"steering_angle": str(steer), "throttle": str(throttle), "brake": str(brake),
                "inset_image1": inset1, "inset_image2": inset2}

    def perception_step(self, image, x, y, yaw):
        source = np.float32([[14, 140], [301, 140], [200, 96], [118, 96]])
        dst, bottom = 5, 6
        destination = np.float32([[160 - dst, 160 - bottom], [160 + dst, 160 - bottom],
                                  [160 + dst, 160 - 2 * dst - bottom], [160 - dst, 160 - 2 * dst - bottom]])
        transform = cv2.getPerspectiveTransform(source, destination)
        warped = cv2.warpPerspective(image, transform, (320, 160))
        mask = cv2.warpPerspective(np.ones_like(image[:, :, 0]), transform, (320, 160))
        threshed = ((warped[:, :, 0] > 160) & (warped[:, :, 1] > 160) & (warped[:, :, 2] > 160)).astype(np.float64)
        obstacle = np.absolute(threshed - 1) * mask
        rock = ((warped[:, :, 0] > 110) & (warped[:, :, 1] > 110) & (warped[:, :, 2] < 50)).astype(np.float64)
        self.vision_image[:, :, 2] = threshed * 255
        self.vision_image[:, :, 0] = obstacle * 255
        self.vision_image[:, :, 1] = rock * 255
        nav_x, nav_y = self.rover_coords(threshed)
        world_x, world_y = self.pix_to_world(nav_x, nav_y, x, y, yaw)
        obs_x, obs_y = self.rover_coords(obstacle)
        obs_world_x, obs_world_y = self.pix_to_world(obs_x, obs_y, x, y, yaw)
        self.worldmap[world_y, world_x, 2] += 10
        self.worldmap[obs_world_y, obs_world_x, 0] += 1
        if rock.any():
            rock_x, rock_y = self.rover_coords(rock)
            rock_world_x, rock_world_y = self.pix_to_world(rock_x, rock_y, x, y, yaw)
            dists = np.sqrt(rock_x ** 2 + rock_y ** 2)
            i = np.argmin(dists)
            self.worldmap[rock_world_y[i], rock_world_x[i], 1] = 255
        return np.arctan2(nav_y, nav_x)

    @staticmethod
    def rover_coords(binary):
        ypos, xpos = binary.nonzero()
        return -(ypos - binary.shape[0]).astype(np.float64), -(xpos - binary.shape[1] / 2).astype(np.float64)

    @staticmethod
    def pix_to_world(xpix, ypix, x, y, yaw, size=200, scale=10):
        yaw_rad = yaw * np.pi / 180
        x_rot = xpix * np.cos(yaw_rad) - ypix * np.sin(yaw_rad)
        y_rot = xpix * np.sin(yaw_rad) + ypix * np.cos(yaw_rad)
        x_world = np.clip(np.int_(x_rot / scale + x), 0, size - 1)
        y_world = np.clip(np.int_(y_rot / scale + y), 0, size - 1)
        return x_world, y_world

    @staticmethod
    def decision_step(angles, speed):
        if len(angles) >= 50:
            return (0.2 if speed < 2 else 0.0), 0.0, float(np.clip(np.mean(angles * 180 / np.pi), -15, 15))
        return 0.0, 10.0, 0.0

    def create_output_images(self):
        nav = self.worldmap[:, :, 2]
        navigable = nav * (255 / np.mean(nav[nav > 0])) if nav.max() > 0 else nav
        obs = self.worldmap[:, :, 0]
        obstacle = obs * (255 / np.mean(obs[obs > 0])) if obs.max() > 0 else obs.copy()
        obstacle[navigable >= obstacle] = 0
        plotmap = np.zeros_like(self.worldmap)
        plotmap[:, :, 0] = obstacle
        plotmap[:, :, 2] = navigable
        plotmap = plotmap.clip(0, 255)
        map_add = cv2.addWeighted(plotmap, 1, self.ground_truth, 0.5, 0)
        rock_world = self.worldmap[:, :, 1].nonzero()
        located = 0
        if rock_world[0].any():
            for sx, sy in zip(*self.samples_pos):
                if np.min(np.sqrt((sx - rock_world[1]) ** 2 + (sy - rock_world[0]) ** 2)) < 3:
                    located += 1
        total = float(len(plotmap[:, :, 2].nonzero()[0]))
        good = float(len(((plotmap[:, :, 2] > 0) & (self.ground_truth[:, :, 1] > 0)).nonzero()[0]))
        truth = float(len(self.ground_truth[:, :, 1].nonzero()[0]))
        mapped = round(100 * good / truth, 1)
        fidelity = round(100 * good / total, 1) if total > 0 else 0
        map_add = np.flipud(map_add).astype(np.float32)
        text = np.ascontiguousarray(map_add.clip(0, 255).astype(np.uint8))
        for i, line in enumerate([f"Time: {time.monotonic() - self.start:.1f} s", f"Mapped: {mapped}%",
                                  f"Fidelity: {fidelity}%", "Rocks", f"  Located: {located}", "  Collected: 0"]):
            cv2.putText(text, line, (0, 10 + 15 * i), cv2.FONT_HERSHEY_COMPLEX, 0.4, (255, 255, 255), 1)
        return self.encode(text), self.encode(self.vision_image.astype(np.uint8))

    @staticmethod
    def encode(array):
        buffer = BytesIO()
        Image.fromarray(array).save(buffer, format="JPEG")
        return base64.b64encode(buffer.getvalue()).decode("utf-8")


def timed(function, *args) -> float:
    start = time.perf_counter()
    function(*args)
    return time.perf_counter() - start


def timed_both(function, *args) -> tuple[float, float]:
    """(wall, this thread's CPU) seconds of one call."""
    wall, cpu = time.perf_counter(), time.thread_time()
    function(*args)
    return time.perf_counter() - wall, time.thread_time() - cpu


def stage_breakdown(config: Config, payloads: list[dict], truth: np.ndarray) -> dict[str, float]:
    """Median [ms] of each step of our handler, run the way Controller._drive runs them."""
    perceiver = Perceiver(config.perception, config.mapping)
    insets = InsetRenderer(truth, prerender_metrics=True)
    state = RoverState.fresh(config.mapping.world_size, config.mapping)
    steps: dict[str, list[float]] = {name: [] for name in
                                     ("parse + decode", "perception", "map add", "decision", "map image", "insets")}
    for message in payloads:
        marks = [time.perf_counter()]
        telemetry = parse_telemetry(message)
        marks.append(time.perf_counter())
        perception = perceiver.perceive(telemetry.image, Pose(telemetry.x, telemetry.y, telemetry.yaw,
                                                              telemetry.pitch, telemetry.roll))
        marks.append(time.perf_counter())
        state.worldmap.add(perception)
        state.rocks_located = state.worldmap.rock_positions()
        marks.append(time.perf_counter())
        decision.decide(state, telemetry, perception, config.decision, 0.0)
        marks.append(time.perf_counter())
        image, navigable = state.worldmap.image_with_navigable()
        marks.append(time.perf_counter())
        insets.render(image, perception.vision_image, mission_time=1.0, detections=state.rocks_located,
                      samples=SAMPLES, navigable=navigable)
        marks.append(time.perf_counter())
        for (name, times), start, end in zip(steps.items(), marks, marks[1:]):
            times.append(end - start)
    return {name: statistics.median(times) * 1e3 for name, times in steps.items()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--passes", type=int, default=3, help="passes over the dataset")
    parser.add_argument("--data", default=str(REPO.parent / "shared" / "udacity"))
    parser.add_argument("--same-threads", action="store_true", help="ours with OpenCV's default threads too")
    parser.add_argument("--config", metavar="FILE", help="TOML file overlaid on the shipped defaults (ours only)")
    args = parser.parse_args()
    default_threads = cv2.getNumThreads()
    ours_threads = default_threads if args.same_threads else 1
    data = Path(args.data)
    recording = read_recording(data / "test_dataset")
    payloads = [payload(f, f.image_path.read_bytes()) for f in recording.frames]
    truth = cv2.imread(str(data / "calibration_images" / "map_bw.png"), cv2.IMREAD_GRAYSCALE)
    truth01 = (truth > 0).astype(np.uint8)
    config = load_config(args.config)
    images = [cv2.cvtColor(cv2.imread(str(f.image_path)), cv2.COLOR_BGR2RGB) for f in recording.frames]
    poses = [Pose(f.x, f.y, f.yaw, f.pitch, f.roll) for f in recording.frames]
    ours_times, base_times, perceive_times, base_perceive_times = [], [], [], []
    cpu_times: dict[str, list[float]] = {"ours": [], "baseline": []}
    for n in range(args.passes):
        ours, base = Controller(config, ground_truth=truth), StarterBaseline(truth01)
        perceiver = Perceiver(config.perception, config.mapping)
        for i, message in enumerate(payloads):
            pair = [(ours_times, cpu_times["ours"], ours.handle, ours_threads),
                    (base_times, cpu_times["baseline"], base.handle, default_threads)]
            for times, cpus, handle, threads in (pair if (i + n) % 2 == 0 else pair[::-1]):
                cv2.setNumThreads(threads)
                wall, cpu = timed_both(handle, message)
                times.append(wall)
                cpus.append(cpu)
            cv2.setNumThreads(ours_threads)
            perceive_times.append(timed(perceiver.perceive, images[i], poses[i]))
            f = recording.frames[i]
            cv2.setNumThreads(default_threads)
            base_perceive_times.append(timed(base.perception_step, images[i], f.x, f.y, f.yaw))
    ours_ms, base_ms = statistics.median(ours_times) * 1e3, statistics.median(base_times) * 1e3
    perceive_ms = statistics.median(perceive_times) * 1e3
    base_perceive_ms = statistics.median(base_perceive_times) * 1e3
    print(f"frames timed: {len(ours_times)} per handler ({args.passes} passes x {len(payloads)}); OpenCV threads: "
          f"ours {ours_threads}, baseline {default_threads}")
    print(f"handler  baseline median {base_ms:.3f} ms | ours median {ours_ms:.3f} ms | ratio ours/baseline "
          f"{ours_ms / base_ms:.3f} (target <= 0.24)")
    print(f"perception  baseline median {base_perceive_ms:.3f} ms | ours median {perceive_ms:.3f} ms "
          f"(target <= 1 ms) | ratio {perceive_ms / base_perceive_ms:.3f}")
    print(f"ours p90 {np.percentile(ours_times, 90) * 1e3:.3f} ms, baseline p90 {np.percentile(base_times, 90) * 1e3:.3f} ms")
    ours_cpu, base_cpu = (statistics.median(cpu_times[k]) * 1e3 for k in ("ours", "baseline"))
    print(f"handler CPU time (this thread)  baseline median {base_cpu:.3f} ms | ours median {ours_cpu:.3f} ms | "
          f"ratio {ours_cpu / base_cpu:.3f}")
    cv2.setNumThreads(ours_threads)
    breakdown = stage_breakdown(config, payloads, truth)
    print("ours by step (median ms): " + ", ".join(f"{name} {ms:.3f}" for name, ms in breakdown.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
