"""``rover calibrate GRID_IMAGE [--rock ROCK_IMAGE]``: perspective source points without clicking.

The calibration image shows the simulator's 1 m floor grid as thin dark lines on the bright
floor. A morphological black-hat picks out thin dark lines; rows where it is strong across the
floor are the transverse grid lines (sub-pixel by the centroid of the response); on every other
floor row the strongest response left and right of the image centre belongs to the two
longitudinal lines bounding the square straight ahead, fitted as u = a·v + b with outliers
dropped. The corners of that square are the source points. With the horizon at the image
centre (zero pitch), the lines also give the camera height above the floor (h = 1 / slope
difference, the lines being 1 m apart) and, with the 1 m spacing of the transverse lines, f·h.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from rover.config import ConfigError, PerceptionConfig

LINE_KERNEL = 7  # [px] black-hat element: wider than a grid line, narrower than a grid cell
FLOOR_MIN_GREY = 150  # grey level of the sandy floor (walls and sky are darker)
LINE_EXCLUSION = 3  # [px] rows this close to a transverse line are not used for the longitudinal fit


@dataclass(frozen=True)
class GridCalibration:
    """What the grid image gives: the square's corners and the camera geometry they imply."""

    source_points: tuple[tuple[float, float], ...]  # [px] near-left, near-right, far-right, far-left
    near_row: float  # [px] image row of the near transverse line
    far_row: float  # [px]
    left_line: tuple[float, float]  # u = a·v + b
    right_line: tuple[float, float]
    camera_height: float  # [m] above the floor, from the longitudinal slopes
    focal_px: float  # [px] from the transverse spacing and camera_height
    near_distance: float  # [m] near line ahead of the camera


class CalibrationError(ConfigError):
    """The image does not show a usable grid; the message says what is missing."""


def read_rgb(path: str | Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise CalibrationError(f"{path}: not a readable image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def _line_response(grey: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(black-hat response, floor mask): how much darker than its surroundings each floor pixel is."""
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (LINE_KERNEL, LINE_KERNEL))
    response = cv2.morphologyEx(grey, cv2.MORPH_BLACKHAT, kernel).astype(np.float64)
    floor = cv2.morphologyEx((grey > FLOOR_MIN_GREY).astype(np.uint8), cv2.MORPH_CLOSE, kernel) > 0
    return response * floor, floor


def _transverse_rows(response: np.ndarray, floor: np.ndarray) -> list[float]:
    """Sub-pixel rows of the transverse lines, nearest (largest row) first."""
    width = floor.sum(axis=1)
    profile = np.where(width > floor.shape[1] // 4, response.sum(axis=1) / np.maximum(width, 1), 0.0)
    baseline = np.median(profile[profile > 0]) if np.any(profile > 0) else 0.0
    strong = profile > max(4 * baseline, 10.0)
    rows = []
    v = 0
    while v < len(profile):
        if strong[v]:
            end = v
            while end + 1 < len(profile) and strong[end + 1]:
                end += 1
            window = np.arange(max(v - 1, 0), min(end + 2, len(profile)))
            weights = np.maximum(profile[window] - baseline, 0)
            rows.append(float((window * weights).sum() / weights.sum()))
            v = end + 1
        else:
            v += 1
    return sorted(rows, reverse=True)


def _fit_line(rows: np.ndarray, cols: np.ndarray) -> tuple[float, float]:
    """u = a·v + b by least squares, twice, dropping points more than 1.5 px off the first fit."""
    if len(rows) < 5:
        raise CalibrationError("too few points on a longitudinal grid line")
    a, b = np.polyfit(rows, cols, 1)
    keep = np.abs(cols - (a * rows + b)) < 1.5
    if keep.sum() >= 5:
        a, b = np.polyfit(rows[keep], cols[keep], 1)
    return float(a), float(b)


def _longitudinal_lines(response: np.ndarray, floor: np.ndarray, transverse: list[float], far_row: float):
    """The two lines bounding the centre square: (left, right), each (a, b) with u = a·v + b."""
    height, width = response.shape
    centre = (width - 1) / 2
    points = {"left": ([], []), "right": ([], [])}
    for v in range(int(np.ceil(far_row)) + LINE_EXCLUSION, height):
        if any(abs(v - t) <= LINE_EXCLUSION for t in transverse) or floor[v].sum() < width // 4:
            continue
        for side, cols in (("left", np.arange(0, int(centre))), ("right", np.arange(int(centre) + 1, width))):
            values = response[v, cols]
            peak = int(np.argmax(values))
            if values[peak] < 20:
                continue
            window = slice(max(peak - 2, 0), peak + 3)
            weights = values[window]
            points[side][0].append(v)
            points[side][1].append(float((cols[window] * weights).sum() / weights.sum()))
    return tuple(_fit_line(np.array(points[s][0], float), np.array(points[s][1])) for s in ("left", "right"))


def calibrate_grid(image: np.ndarray, config: PerceptionConfig = PerceptionConfig()) -> GridCalibration:
    """Find the 1 m grid square straight ahead in an RGB calibration image."""
    grey = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    response, floor = _line_response(grey)
    transverse = _transverse_rows(response, floor)
    if len(transverse) < 2:
        raise CalibrationError(f"found {len(transverse)} transverse grid line(s), need 2")
    near_row, far_row = transverse[0], transverse[1]
    left, right = _longitudinal_lines(response, floor, transverse, far_row)
    corners = ((left, near_row), (right, near_row), (right, far_row), (left, far_row))
    source = tuple((round(a * v + b, 1), round(v, 1)) for (a, b), v in corners)
    cy = (image.shape[0] - 1) / 2
    camera_height = 1.0 / (right[0] - left[0])  # the lines are 1 m apart: width(v) = (v - cy) / h
    focal_height = 1.0 / (1.0 / (far_row - cy) - 1.0 / (near_row - cy))  # the rows are 1 m apart
    return GridCalibration(
        source_points=source, near_row=near_row, far_row=far_row, left_line=left, right_line=right,
        camera_height=camera_height, focal_px=focal_height / camera_height,
        near_distance=focal_height / (near_row - cy),
    )


def propose_rock_thresholds(image: np.ndarray, margin: int = 10) -> tuple[tuple[int, int, int], tuple[int, int, int], int]:
    """(rock_low, rock_high, blob pixels) from the largest yellow blob (hue 15..40 of 180, saturated).

    Red and green must reach the blob's 5th percentile less ``margin``, blue stay below its 95th
    percentile plus ``margin``: shaded edge pixels are given up rather than letting in dark walls.
    """
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV)
    yellow = cv2.inRange(hsv, np.array([15, 120, 60], np.uint8), np.array([40, 255, 255], np.uint8))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(yellow, connectivity=8)
    if count < 2:
        raise CalibrationError("no yellow blob in the rock image")
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    pixels = image[labels == biggest].astype(int)
    low_r, low_g = (np.percentile(pixels[:, :2], 5, axis=0) - margin).clip(0, 255).astype(int)
    high_b = int(np.clip(np.percentile(pixels[:, 2], 95) + margin, 0, 255))
    return (int(low_r), int(low_g), 0), (255, 255, high_b), len(pixels)


def format_snippet(grid: GridCalibration, config: PerceptionConfig, rock=None) -> str:
    """The TOML snippet for ``[perception]``."""
    points = ", ".join(f"[{u}, {v}]" for u, v in grid.source_points)
    lines = [
        "# rover calibrate: 1 m grid square straight ahead (near-left, near-right, far-right, far-left)",
        f"# transverse lines at rows {grid.near_row:.2f} and {grid.far_row:.2f}; longitudinal lines "
        f"u = {grid.left_line[0]:.3f}·v {grid.left_line[1]:+.1f} and u = {grid.right_line[0]:.3f}·v "
        f"{grid.right_line[1]:+.1f}",
        f"# implied (horizon at the image centre): camera {grid.camera_height:.4f} m above the floor, "
        f"focal length {grid.focal_px:.1f} px, near line {grid.near_distance:.3f} m ahead of the camera",
        "[perception]",
        f"source_points = [{points}]",
        f"grid_near_edge = {grid.near_distance + config.camera_forward:.3f}",
        "# camera model values the grid implies; the shipped ones come from the simulator's assets:",
        f"# camera_mount_height = {grid.camera_height + config.origin_below_ground:.4f}",
        f"# focal_px = {grid.focal_px:.2f}",
    ]
    if rock is not None:
        low, high, pixels = rock
        lines += [f"# rock thresholds from a {pixels} px yellow blob (RGB)",
                  f"rock_low = [{low[0]}, {low[1]}, {low[2]}]",
                  f"rock_high = [{high[0]}, {high[1]}, {high[2]}]"]
    return "\n".join(lines) + "\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("grid_image", metavar="GRID_IMAGE", help="camera image of the 1 m floor grid")
    parser.add_argument("--rock", metavar="ROCK_IMAGE", help="camera image with a sample rock: propose thresholds")


def run(args: argparse.Namespace) -> int:
    config = PerceptionConfig()
    grid = calibrate_grid(read_rgb(args.grid_image), config)
    rock = propose_rock_thresholds(read_rgb(args.rock)) if args.rock else None
    sys.stdout.write(format_snippet(grid, config, rock))
    return 0
