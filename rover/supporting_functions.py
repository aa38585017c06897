"""Mission metrics and the two inset images the simulator shows beside the camera."""

from __future__ import annotations

import base64
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class MapMetrics:
    mapped_pct: float  # share of ground-truth navigable cells the map calls navigable
    fidelity_pct: float  # share of the map's navigable cells that are truly navigable


def navigable_cells(worldmap_image: np.ndarray) -> np.ndarray:
    """Boolean map of the cells counted as navigable: navigable evidence present and >= obstacle's."""
    nav = worldmap_image[..., 2].astype(np.float32)
    obs = worldmap_image[..., 0].astype(np.float32)
    return (nav > 0) & (nav >= obs)


def map_metrics(worldmap_image: np.ndarray, ground_truth: np.ndarray) -> MapMetrics:
    """Mapped and fidelity percentages of a (row = y, col = x) map against a ground-truth mask."""
    found = navigable_cells(worldmap_image)
    truth = ground_truth > 0
    good = np.count_nonzero(found & truth)
    total = np.count_nonzero(found)
    return MapMetrics(
        mapped_pct=100.0 * good / max(np.count_nonzero(truth), 1),
        fidelity_pct=100.0 * good / total if total else 0.0,
    )


def encode_jpeg_b64(rgb: np.ndarray, quality: int = 75) -> str:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return base64.b64encode(buf.tobytes()).decode("ascii") if ok else ""


def create_output_images(worldmap_image: np.ndarray, vision_image: np.ndarray) -> tuple[str, str]:
    """The two insets, base64 JPEG: the world map north-up and the vision image."""
    return encode_jpeg_b64(np.flipud(worldmap_image)), encode_jpeg_b64(vision_image)
