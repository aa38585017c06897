"""Mission metrics and the two inset images the simulator shows beside the camera.

The metrics follow the Udacity starter's ``create_output_images``:

* a map cell is *navigable* when its navigable evidence is positive and at least its
  obstacle evidence (both channels count frames' worth of observation, so they compare
  directly; :meth:`rover.perception.WorldMap.image` draws only the winning class);
* **mapped %** = navigable cells that are ground-truth navigable / all ground-truth navigable cells;
* **fidelity %** = navigable cells that are ground-truth navigable / all navigable cells (0 when none);
* **rocks located** = known sample positions with a rock detection closer than 3 m;
* **rocks collected** = initial sample count minus the telemetry's ``sample_count``.

Images are uint8 RGB throughout (OpenCV 5's putText refuses float images).
"""

from __future__ import annotations

import base64
from dataclasses import dataclass
from typing import Iterable, Sequence

import cv2
import numpy as np

LOCATED_RADIUS = 3.0  # [m] a detection this close to a sample locates it (strictly closer, as the starter)
_FONT = cv2.FONT_HERSHEY_COMPLEX
_WHITE = (255, 255, 255)


@dataclass(frozen=True)
class MapMetrics:
    mapped_pct: float  # share of ground-truth navigable cells the map calls navigable
    fidelity_pct: float  # share of the map's navigable cells that are truly navigable


def truth_mask(ground_truth: np.ndarray) -> np.ndarray:
    """Boolean (row = y, col = x) ground truth from map_bw.png as loaded (2-D, or 3-D: any channel set)."""
    return ground_truth > 0 if ground_truth.ndim == 2 else ground_truth.max(axis=2) > 0


def navigable_cells(worldmap_image: np.ndarray) -> np.ndarray:
    """Boolean map of the cells counted as navigable: navigable evidence present and >= obstacle's."""
    nav = worldmap_image[..., 2]
    return (nav > 0) & (nav >= worldmap_image[..., 0])


def map_metrics(worldmap_image: np.ndarray, ground_truth: np.ndarray) -> MapMetrics:
    """Mapped and fidelity percentages of a (row = y, col = x) map against a ground-truth mask."""
    found = navigable_cells(worldmap_image)
    truth = truth_mask(ground_truth)
    good = np.count_nonzero(found & truth)
    total = np.count_nonzero(found)
    return MapMetrics(
        mapped_pct=100.0 * good / max(np.count_nonzero(truth), 1),
        fidelity_pct=100.0 * good / total if total else 0.0,
    )


def located_samples(detections: Iterable[tuple[float, float]], samples: Sequence[tuple[float, float]],
                    radius: float = LOCATED_RADIUS) -> np.ndarray:
    """Per sample position (x, y) [m]: is a rock detection (x, y) [m] closer than ``radius``? (bool array)"""
    points = np.array(list(detections), np.float64).reshape(-1, 2)
    targets = np.array(samples, np.float64).reshape(-1, 2)
    if not len(points):
        return np.zeros(len(targets), bool)
    dists = np.hypot(targets[:, None, 0] - points[None, :, 0], targets[:, None, 1] - points[None, :, 1])
    return dists.min(axis=1) < radius


def rocks_located(detections: Iterable[tuple[float, float]], samples: Sequence[tuple[float, float]],
                  radius: float = LOCATED_RADIUS) -> int:
    """Number of sample positions with a rock detection closer than ``radius`` [m]."""
    return int(np.count_nonzero(located_samples(detections, samples, radius)))


def encode_jpeg_b64(rgb: np.ndarray, quality: int = 75) -> str:
    """Base64 JPEG of an RGB uint8 image, as the simulator's inset fields expect."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return base64.b64encode(buf.tobytes()).decode("ascii") if ok else ""


def map_overlay(worldmap_image: np.ndarray, ground_truth: np.ndarray | None = None,
                truth_weight: float = 0.5) -> np.ndarray:
    """The world map north-up (uint8 RGB, row 0 = north), the ground truth added in green at ``truth_weight``."""
    plot = worldmap_image
    if ground_truth is not None:
        green = np.zeros_like(plot)
        green[..., 1] = truth_mask(ground_truth).astype(np.uint8) * 255
        plot = cv2.addWeighted(plot, 1.0, green, truth_weight, 0.0)
    return np.ascontiguousarray(plot[::-1])


def inset_image1(worldmap_image: np.ndarray, ground_truth: np.ndarray | None = None, *, mission_time: float = 0.0,
                 metrics: MapMetrics | None = None, located: int = 0, collected: int = 0,
                 samples: Sequence[tuple[float, float]] = (), located_mask: Sequence[bool] = ()) -> np.ndarray:
    """The world map north-up (uint8 RGB, (size, size, 3)), the ground truth blended in green at half
    strength, located samples as white squares, and the mission numbers written on it."""
    plot = map_overlay(worldmap_image, ground_truth)
    size = plot.shape[0]
    for (x, y), found in zip(samples, located_mask):
        if found:
            col, row = int(x), size - 1 - int(y)
            plot[max(row - 2, 0):row + 2, max(col - 2, 0):col + 2] = 255
    lines = [f"Time: {mission_time:.1f} s"]
    if metrics is not None:
        lines += [f"Mapped: {metrics.mapped_pct:.1f}%", f"Fidelity: {metrics.fidelity_pct:.1f}%"]
    lines += ["Rocks", f"  Located: {located}", f"  Collected: {collected}"]
    for i, text in enumerate(lines):
        cv2.putText(plot, text, (0, 10 + 15 * i), _FONT, 0.4, _WHITE, 1)
    return plot


def inset_image2(vision_image: np.ndarray) -> np.ndarray:
    """The vision image (obstacle, rock, navigable in red, green, blue) as uint8 RGB."""
    return vision_image if vision_image.dtype == np.uint8 else np.clip(vision_image, 0, 255).astype(np.uint8)


def create_output_images(worldmap_image: np.ndarray, vision_image: np.ndarray,
                         ground_truth: np.ndarray | None = None, *, mission_time: float = 0.0,
                         detections: Iterable[tuple[float, float]] = (),
                         samples: Sequence[tuple[float, float]] = (), collected: int = 0) -> tuple[str, str]:
    """The two insets as base64 JPEG: the annotated world map (:func:`inset_image1`) and the vision image.

    ``detections`` are located rock positions, ``samples`` the known sample positions (x, y) [m];
    fidelity and mapped are shown only when ``ground_truth`` is given.
    """
    located_mask = located_samples(detections, samples)
    metrics = map_metrics(worldmap_image, ground_truth) if ground_truth is not None else None
    inset1 = inset_image1(worldmap_image, ground_truth, mission_time=mission_time, metrics=metrics,
                          located=int(located_mask.sum()), collected=collected, samples=samples, located_mask=located_mask)
    return encode_jpeg_b64(inset1), encode_jpeg_b64(inset_image2(vision_image))
