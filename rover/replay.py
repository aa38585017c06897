"""``rover replay DATASET_DIR``: run perception over a training-mode recording and score the map.

Each usable csv row's image is classified with the row's logged pose and added to a fresh
world map, exactly as the controller does while driving. Bad rows (corrupt fields, missing
or unreadable images) are skipped and counted, never fatal. Writes ``OUT/metrics.json``,
``OUT/worldmap.png`` and, unless ``--no-video``, ``OUT/mosaic.mp4`` or ``OUT/mosaic.webm`` (see
:class:`ReplayVideo`).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from rover.config import Config, ConfigError, load_config
from rover.perception import IMAGE_HEIGHT, IMAGE_WIDTH, Perceiver, Pose, WorldMap
from rover.protocol import decode_jpeg
from rover.recording import Recording, RecordingError, SkippedRow, read_recording
from rover.supporting_functions import load_ground_truth, load_spawn_points, map_metrics, map_overlay
from rover.video import FRAME_INTERVAL, SPEEDUP, VideoWriter, crop_view, draw_map_layers, label, map_view, text_panel

log = logging.getLogger(__name__)

RECORDER_FPS = 25  # the recorder's rate (sim-facts §7): a row's recording time is its index / this
SPAWN_RADIUS = 1.0  # [m] a located rock this close to a spawn point is where a sample can be (sim-facts §3)
ON_SPAWN_COLOUR, OFF_SPAWN_COLOUR = (255, 255, 0), (255, 0, 255)  # worldmap.png's rock marks (RGB)


@dataclass
class ReplayResult:
    """What a replay produced: the map and the bookkeeping for metrics.json."""

    worldmap: WorldMap
    rows: int  # data rows in the csv
    frames_used: int
    frames_mapped: int = 0  # used frames within perception.max_tilt, so added to the map
    skipped: list[SkippedRow] = field(default_factory=list)  # csv rows and unreadable images, by row

    def metrics(self, ground_truth: np.ndarray | None, spawns: np.ndarray | None = None) -> dict:
        """The metrics.json document; fidelity/mapped are null without a ground truth, rocks_near_spawn
        and each rock's spawn_distance without spawn points."""
        scores = map_metrics(self.worldmap.image(), ground_truth) if ground_truth is not None else None
        rocks = self.worldmap.located_rocks()
        distances = [None if spawns is None else spawn_distance(r.x, r.y, spawns) for r in rocks]
        return {
            "frames": self.rows,
            "frames_used": self.frames_used,
            "frames_skipped": len(self.skipped),
            "frames_mapped": self.frames_mapped,
            "mapped_pct": None if scores is None else round(scores.mapped_pct, 2),
            "fidelity_pct": None if scores is None else round(scores.fidelity_pct, 2),
            "rocks_located": len(rocks),
            "rocks_near_spawn": None if spawns is None else sum(d <= SPAWN_RADIUS for d in distances),
            "rocks": [{"x": round(r.x, 2), "y": round(r.y, 2), "sightings": r.sightings,
                       "spawn_distance": None if d is None else round(d, 2)} for r, d in zip(rocks, distances)],
            "skipped": [{"row": s.row, "reason": s.reason} for s in sorted(self.skipped, key=lambda s: s.row)],
        }


def spawn_distance(x: float, y: float, spawns: np.ndarray) -> float:
    """[m] from world (x, y) to the nearest spawn point."""
    return float(np.min(np.hypot(spawns[:, 0] - x, spawns[:, 1] - y)))


def read_frame(path: Path) -> np.ndarray:
    """The recorded JPEG as RGB uint8 (160, 320, 3); ValueError saying why it cannot be used."""
    try:
        return decode_jpeg(path.read_bytes())
    except OSError as exc:
        raise ValueError(f"unreadable image: {path.name} ({exc.strerror or exc})") from None
    except ValueError as exc:
        raise ValueError(f"unreadable image: {path.name} ({exc})") from None


def _load(frame) -> tuple[np.ndarray | None, str]:
    try:
        return read_frame(frame.image_path), ""
    except ValueError as exc:
        return None, str(exc)


def prefetch_frames(frames, depth: int = 8):
    """(image or None, reason) per frame, in order, read and decoded ``depth`` frames ahead in a
    worker thread (JPEG decoding releases the GIL, so it overlaps with perception)."""
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = deque()
        for frame in frames:
            pending.append(pool.submit(_load, frame))
            if len(pending) > depth:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()


def replay(recording: Recording, config: Config, ground_truth: np.ndarray | None = None,
           video: ReplayVideo | None = None, progress: bool = True) -> ReplayResult:
    """Perceive every usable frame of ``recording`` with its logged pose into a fresh world map."""
    perceiver = Perceiver(config.perception, config.mapping)
    worldmap = WorldMap(config.mapping.world_size, config.mapping)
    result = ReplayResult(worldmap=worldmap, rows=recording.rows, frames_used=0, skipped=list(recording.skipped))
    frames = tqdm(recording.frames, desc="replay", unit="frame", disable=not progress, file=sys.stderr)
    for frame, (image, problem) in zip(frames, prefetch_frames(recording.frames)):
        if image is None:
            result.skipped.append(SkippedRow(frame.row, problem))
            continue
        pose = Pose(frame.x, frame.y, frame.yaw, frame.pitch, frame.roll)
        perception = perceiver.perceive(image, pose)
        worldmap.add(perception)
        result.frames_used += 1
        result.frames_mapped += perception.mapped
        if video is not None:
            video.add(frame, image, perceiver, perception, result)
    return result


class ReplayVideo:
    """mosaic.mp4 or mosaic.webm: camera | warped | thresholded above; the map (trail, rocks, rover) and a
    text panel below. Codec and pace as :mod:`rover.video`: a frame every FRAME_INTERVAL s of recording time.
    """

    SIZE = (3 * IMAGE_WIDTH, IMAGE_HEIGHT + 2 * IMAGE_HEIGHT)  # 960 x 480; the map quarter is 320 x 320

    def __init__(self, stem: Path, ground_truth: np.ndarray | None, world_size: int):
        self.writer = VideoWriter(stem, self.SIZE)
        self.ground_truth = ground_truth
        self.view = map_view(ground_truth) if ground_truth is not None else (0, 0, world_size)
        self.trail: list[tuple[float, float]] = []
        self.next_time = 0.0

    def add(self, frame, image: np.ndarray, perceiver: Perceiver, perception, result: ReplayResult) -> None:
        """Note the frame's pose for the trail; draw it when its recording time is due."""
        self.trail.append((frame.x, frame.y))
        elapsed = (frame.row - 2) / RECORDER_FPS
        if elapsed < self.next_time:
            return
        self.next_time = (int(elapsed / FRAME_INTERVAL) + 1) * FRAME_INTERVAL
        pose = Pose(frame.x, frame.y, frame.yaw, frame.pitch, frame.roll)
        map_image, rocks = result.worldmap.image(), result.worldmap.rock_positions()
        picture = crop_view(map_overlay(map_image, self.ground_truth), self.view)
        picture = cv2.resize(picture, (2 * IMAGE_HEIGHT, 2 * IMAGE_HEIGHT), interpolation=cv2.INTER_NEAREST)
        draw_map_layers(picture, self.view, trail=self.trail, rocks=rocks, rover=(frame.x, frame.y, frame.yaw))
        lines = [(f"{elapsed:6.1f} s of recording   video {SPEEDUP:g}x", (255, 255, 255)),
                 f"row {frame.row}   frames used {result.frames_used}, on the map {result.frames_mapped}",
                 f"x {frame.x:.1f}  y {frame.y:.1f}  yaw {frame.yaw:.0f}  pitch {frame.pitch:.1f}  "
                 f"roll {frame.roll:.1f}",
                 f"speed {frame.speed:.2f} m/s   throttle {frame.throttle:.2f}   brake {frame.brake:.2f}",
                 f"steer {frame.steering_angle:+.1f} deg",
                 f"rocks located {len(rocks)}"]
        if self.ground_truth is not None:
            metrics = map_metrics(map_image, self.ground_truth)
            lines.append(f"mapped {metrics.mapped_pct:.1f} %   fidelity {metrics.fidelity_pct:.1f} %")
        lines += ["", ("map: navigable blue, obstacle red, ground truth green", (170, 170, 170)),
                  ("trail grey, rocks yellow, rover white", (170, 170, 170))]
        top = np.hstack([label(image.copy(), "camera"), label(perceiver.warp(image, pose), "warped"),
                         label(perception.vision_image.copy(), "thresholded")])
        bottom = np.hstack([label(picture, "map"), text_panel(lines, (2 * IMAGE_WIDTH, 2 * IMAGE_HEIGHT))])
        self.writer.add(np.vstack([top, bottom]))

    def close(self) -> None:
        self.writer.close()


def write_outputs(result: ReplayResult, ground_truth: np.ndarray | None, out: Path,
                  spawns: np.ndarray | None = None) -> dict:
    """metrics.json and worldmap.png (north-up, ground truth faint) into ``out``; returns the metrics.

    worldmap.png marks each located rock with a dot, and with spawn points given, one lying off
    every spawn point with a ring in OFF_SPAWN_COLOUR instead."""
    metrics = result.metrics(ground_truth, spawns)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    picture = map_overlay(result.worldmap.image(), ground_truth, truth_weight=0.3)
    size = picture.shape[0]
    for rock in metrics["rocks"]:
        centre = (int(rock["x"]), size - 1 - int(rock["y"]))
        if rock["spawn_distance"] is not None and rock["spawn_distance"] > SPAWN_RADIUS:
            cv2.circle(picture, centre, 3, OFF_SPAWN_COLOUR, 1)
        else:
            cv2.circle(picture, centre, 2, ON_SPAWN_COLOUR, -1)
    cv2.imwrite(str(out / "worldmap.png"), cv2.cvtColor(picture, cv2.COLOR_RGB2BGR))
    return metrics


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", metavar="DATASET_DIR", help="folder with robot_log.csv and IMG/")
    parser.add_argument("--ground-truth", metavar="PNG", help="ground-truth map (map_bw.png) to score against")
    parser.add_argument("--config", metavar="FILE", help="TOML file overlaid on the shipped defaults")
    parser.add_argument("--out", metavar="DIR", default="replay-out", help="output folder (default: replay-out/)")
    parser.add_argument("--no-video", action="store_true", help="skip OUT/mosaic.mp4 (or .webm)")
    parser.add_argument("--spawns", metavar="CSV", help="sample spawn points (sample_spawn_points_xz.csv): score "
                        "each located rock by its distance to the nearest")


def run(args: argparse.Namespace) -> int:
    config = load_config(args.config)
    try:
        recording = read_recording(args.dataset)
    except RecordingError as exc:
        log.error("%s", exc)
        return 2
    truth = load_ground_truth(args.ground_truth, config.mapping.world_size, option="--ground-truth") if args.ground_truth else None
    spawns = load_spawn_points(args.spawns) if args.spawns else None
    out = Path(args.out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigError(f"{out}: cannot create the output folder: {exc}") from None
    video = None if args.no_video else ReplayVideo(out / "mosaic", truth, config.mapping.world_size)
    try:
        result = replay(recording, config, truth, video)
    finally:
        if video is not None:
            video.close()
    metrics = write_outputs(result, truth, out, spawns)
    if result.frames_used == 0:
        first = f"; row {result.skipped[0].row}: {result.skipped[0].reason}" if result.skipped else ""
        log.error("%s: no usable frame in %d rows (%d skipped%s)", args.dataset, result.rows, len(result.skipped), first)
        return 2
    score = "" if truth is None else f", mapped {metrics['mapped_pct']}% at fidelity {metrics['fidelity_pct']}%"
    near = "" if spawns is None else f" ({metrics['rocks_near_spawn']} within {SPAWN_RADIUS:g} m of a spawn point)"
    sys.stdout.write(f"{metrics['frames_used']} of {metrics['frames']} frames used ({metrics['frames_skipped']} "
                     f"skipped){score}, {metrics['rocks_located']} rocks located{near}; wrote {out}/\n")
    return 0
